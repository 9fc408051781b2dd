"""conversions: messages <-> core types round trip; malformed messages refused with reasons."""

from __future__ import annotations

import math

import pytest
from std_msgs.msg import Float64, Float64MultiArray

from dualstage_ros import conversions as cv
from dualstage_ros.core.controller import INTERNAL_LABELS
from dualstage_ros.core.errors import InputError
from dualstage_ros.core.trajectory import RefSample
from dualstage_ros.drivers.base import StageSample

pytestmark = pytest.mark.ros

STAMP = 1_797_209_016_907_423_548  # a wall-clock stamp (sec beyond 2**30, nanosec < 1e9)


@pytest.mark.parametrize("vel", [(0.25, -1.5e-3), None])
def test_joint_states_round_trip(vel: tuple[float, float] | None) -> None:
    sample = StageSample(STAMP, (0.0049, -1.25e-4), vel, (0.5, -1.0))
    msg = cv.make_joint_states(with_velocity=True)
    cv.fill_joint_states(msg, sample)
    assert list(msg.name) == ["coarse", "fine"]
    assert msg.header.stamp.sec == STAMP // 10**9 and msg.header.stamp.nanosec == STAMP % 10**9
    assert len(msg.velocity) == (0 if vel is None else 2)
    back = cv.joint_states_to_sample(msg)
    assert back == sample
    # refilled in place: the same message object serves the next sample
    nxt = StageSample(STAMP + 200_000, (1.0, 2.0), (3.0, 4.0), (0.0, 0.0))
    cv.fill_joint_states(msg, nxt)
    assert cv.joint_states_to_sample(msg) == nxt


def test_joint_states_stamp_override_for_realtime() -> None:
    msg = cv.make_joint_states()
    cv.fill_joint_states(msg, StageSample(0, (1.0, 2.0), None, (0.0, 0.0)), stamp_ns=STAMP)
    assert cv.time_to_ns(msg.header.stamp) == STAMP


@pytest.mark.parametrize(
    ("names", "pos", "vel", "expect"),
    [
        (["fine", "coarse"], [0.0, 0.0], [], "joint_states.name"),
        (["coarse", "fine"], [0.0], [], "joint_states.position has 1 values: expected 2"),
        (["coarse", "fine"], [0.0, math.nan], [], "joint_states.position = [0.0, nan]"),
        (["coarse", "fine"], [0.0, 0.0], [1.0], "joint_states.velocity has 1 values"),
        (["coarse", "fine"], [0.0, 0.0], [math.inf, 0.0], "joint_states.velocity = [inf"),
    ],
)
def test_malformed_joint_states_refused(
    names: list[str], pos: list[float], vel: list[float], expect: str
) -> None:
    msg = cv.make_joint_states()
    msg.name = names
    msg.position = pos
    msg.velocity = vel
    with pytest.raises(InputError, match=None) as exc:
        cv.joint_states_to_sample(msg)
    assert expect in str(exc.value)


def test_reference_round_trip_and_refusal() -> None:
    msg = cv.make_reference()
    ref = RefSample(0.0025, 0.21, -9.837)
    cv.fill_reference(msg, STAMP, ref)
    assert list(msg.name) == ["endpoint"]
    assert cv.reference_from_msg(msg) == (STAMP, ref)
    msg.velocity = [math.nan]
    with pytest.raises(InputError, match="reference"):
        cv.reference_from_msg(msg)


def test_command_round_trip_with_stamp_and_without() -> None:
    msg = cv.make_command()
    cv.fill_command(msg, 0.75, -1.0, STAMP)
    assert msg.layout.dim[0].label == "u1,u2" and msg.layout.dim[0].size == 2
    assert list(cv.command_data(msg)) == [0.75, -1.0]
    assert cv.command_stamp_ns(msg) == STAMP
    plain = Float64MultiArray(data=[0.1, 0.2])  # a third-party controller without the stamp
    assert cv.command_stamp_ns(plain) is None


def test_internals_and_clock_and_goal() -> None:
    msg = cv.make_internals(INTERNAL_LABELS)
    assert msg.layout.dim[0].label == ",".join(INTERNAL_LABELS)
    values = [float(i) / 7.0 for i in range(len(INTERNAL_LABELS))]
    cv.fill_internals(msg, values)
    assert list(msg.data) == values
    clk = cv.fill_clock(cv.make_clock(), STAMP)
    assert cv.time_to_ns(clk.clock) == STAMP
    assert cv.time_to_ns(cv.ns_to_time(STAMP)) == STAMP
    assert cv.goal_value(cv.make_goal(0.002)) == 0.002
    with pytest.raises(InputError, match="goal = nan"):
        cv.goal_value(Float64(data=math.nan))


def test_run_summary_round_trip_is_exact() -> None:
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

    values = {
        "steps": 7500.0,
        "deadline_miss_fraction": 1.0 / 3.0,
        "latency_p50_ms": math.nan,
        "latency_max_ms": math.inf,
        "refused.not finite": 3.0,
    }
    msg = cv.make_run_summary("/stage_simulator", "run done (lockstep)", values, "sim")
    assert msg.level == DiagnosticStatus.OK and msg.name == "/stage_simulator"
    assert msg.hardware_id == "sim"
    back = cv.run_summary_values(msg)
    assert list(back) == list(values)
    for k, v in values.items():
        assert back[k] == v or (math.isnan(v) and math.isnan(back[k])), k
    msg.values.append(KeyValue(key="note", value="not a number"))
    assert cv.run_summary_values(msg).keys() == values.keys()
