"""In-process trajectory node and the loop's safe stops (issue 9, ``safe_stop`` topic): while a
node reports a latched safe stop the start gate stays closed, goals and plan parameters are
refused with the reason; realtime, after the gate opened, the reference follows the measured
state and, once released, holds the measured end point (a reset never starts a motion). The
callbacks are called directly (no spinning, no wall-clock dependence); the stage and the
controller publishing their latch are in test_dds_safety.py."""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest

rclpy = pytest.importorskip("rclpy")

from conftest import rclpy_context  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402

from dualstage_ros.conversions import (  # noqa: E402
    fill_joint_states,
    make_joint_states,
    make_safe_stop,
)
from dualstage_ros.drivers.base import StageSample  # noqa: E402
from dualstage_ros.nodes.trajectory_generator import TrajectoryGenerator  # noqa: E402

pytestmark = pytest.mark.ros

STAGE = "/stage_simulator"
CTRL = "/pcsmc_controller"


@pytest.fixture
def ctx() -> Iterator[object]:
    with rclpy_context(69) as context:
        yield context


def _node(ctx: object, **kw: object) -> TrajectoryGenerator:
    params = [Parameter(k, value=v) for k, v in kw.items()]
    return TrajectoryGenerator(context=ctx, parameter_overrides=params)


def _state(y1: float, y2: float, v1: float = 0.0, stamp_ns: int = 1) -> object:
    msg = make_joint_states(True)
    fill_joint_states(msg, StageSample(stamp_ns, (y1, y2), (v1, 0.0), (0.0, 0.0)))
    return msg


def test_lockstep_gate_and_goals_wait_for_the_reset(ctx: object) -> None:
    node = _node(ctx, mode="lockstep", targets_m=[0.0], wait_for_start=True)
    try:
        node._on_safe_stop(make_safe_stop(STAGE, "emergency_stop service"))
        node._gate.signal()  # the start signal came: the latch still holds the gate
        node._poll_gate()
        assert not node.started
        why = node._gate.waiting_for({}, True, node._stops.summary())
        assert why == [f"the safe stop to be reset ({STAGE}: emergency_stop service)"]
        node._on_goal(Float64(data=0.01))
        assert (node.goals_refused_latched, node.goals_accepted) == (1, 0)
        assert node.gen is not None and node.gen.final_target == 0.0  # nothing planned
        res = node.set_parameters([Parameter("targets_m", value=[0.01])])[0]
        assert not res.successful
        assert "targets_m refused: safe stop latched" in res.reason and STAGE in res.reason
        # a parameter that does not plan is still accepted
        assert node.set_parameters([Parameter("outage_periods", value=60)])[0].successful
        node._on_safe_stop(make_safe_stop(STAGE, ""))
        node._poll_gate()
        assert node.started
        node._on_goal(Float64(data=0.01))
        assert node.goals_accepted == 1 and node.gen.final_target == 0.01
    finally:
        node.destroy_node()


def test_realtime_follows_the_stage_while_latched_then_holds(ctx: object) -> None:
    # no arming (arm_periods 0), no conditions: the gate opens at the first state
    node = _node(ctx, mode="realtime", targets_m=[0.005], arm_periods=0)
    try:
        node._on_state(_state(0.0, 0.0, stamp_ns=time.time_ns()))
        node._poll_gate()
        assert node.started and node.gen is not None
        node._on_safe_stop(make_safe_stop(STAGE, "measured coarse speed 25 m/s"))
        assert node._latch_follow
        node._on_state_outage(_state(0.0021, 3e-7, v1=0.001))
        node._on_timer()  # the reference is the measured state, not the plan
        assert list(node._msg.position) == [pytest.approx(0.0021003, abs=1e-12)]
        assert list(node._msg.velocity) == [pytest.approx(0.001, abs=1e-12)]
        node._on_goal(Float64(data=0.003))
        assert node.goals_refused_latched == 1 and node.gen.final_target == 0.005
        # a second stop (the controller) keeps the follow when the first is released
        node._on_safe_stop(make_safe_stop(CTRL, "following error 1 mm"))
        node._on_safe_stop(make_safe_stop(STAGE, ""))
        assert node._latch_follow and node._stops.active
        node._on_state_outage(_state(0.0022, 0.0))
        node._on_safe_stop(make_safe_stop(CTRL, ""))
        # released: hold the measured end point, the 5 mm move is not resumed
        assert not node._latch_follow and node._outage_sub is None
        assert node.gen.final_target == pytest.approx(0.0022, abs=1e-15)
        assert node.gen.sample(node.now_s() + 10.0).position == pytest.approx(0.0022, abs=1e-15)
        node._on_goal(Float64(data=0.004))
        assert node.goals_accepted == 1 and node.gen.final_target == 0.004
    finally:
        node.destroy_node()


def test_a_stop_seen_before_the_gate_opens_does_not_hold_a_later_resume(ctx: object) -> None:
    node = _node(ctx, mode="realtime", targets_m=[0.005], wait_for_start=True, arm_periods=0)
    try:
        node._on_safe_stop(make_safe_stop(STAGE, "emergency_stop service"))
        assert not node._latch_follow  # before the first move: the reference rests at start
        node._on_safe_stop(make_safe_stop(STAGE, ""))
        assert not node._hold_on_resume
        node._gate.signal()
        node._on_state(_state(0.0, 0.0, stamp_ns=time.time_ns()))
        node._poll_gate()
        assert node.started and node.gen is not None and node.gen.final_target == 0.005
    finally:
        node.destroy_node()
