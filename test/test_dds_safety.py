"""The motion safety envelope over real DDS: the three real nodes in realtime mode (500 Hz).

- A hostile goal publisher (1e9, -1e9, beyond the travel by 0.1 um, NaN): every goal refused
  before planning, counted on /diagnostics; nothing moves; a target set as a parameter is
  refused too; a valid goal afterwards is reached.
- A driver whose reported coarse position drifts away: the stage latches a safe stop within 3
  control periods of the first sample outside the travel; ~/reset is refused while outside.
- A plant whose coarse gain is a tenth of the nominal one (the loop cannot follow): the
  controller's following-error trip latches zero commands before the fine stage reaches its stop.
- An overloaded loop (the driver's read takes 3.5 periods): the stage's loop-health trip holds a
  safe stop and says so; ~/reset is refused until a healthy window has passed, then accepted.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from fixtures.faults import Probe, start_loop_500hz, supervised_probe

from dualstage_ros.launcher import Supervisor

pytestmark = [pytest.mark.dds, pytest.mark.timeout(180)]

DOMAIN = 83
STROKE = 0.0005
TRAVEL = 0.1


@pytest.fixture
def env(tmp_path: Path) -> Iterator[tuple[Supervisor, Probe, Path]]:
    with supervised_probe(DOMAIN, tmp_path) as out:
        yield out


def _start(
    sup: Supervisor,
    work: Path,
    stage: tuple[str, ...] = (),
    traj: tuple[str, ...] = (),
    ctrl: tuple[str, ...] = (),
    mode: str = "realtime",
) -> None:
    start_loop_500hz(sup, work, mode, stage, ("targets_m:=[0.0]", *traj), ctrl)


def _running(probe: Probe) -> object:
    from std_msgs.msg import Float64

    goal = probe.publisher(Float64, "goal")
    probe.spin_until(lambda: len(probe.states) > 50, 60.0, "the running loop")
    probe.spin_until(lambda: goal.get_subscription_count() >= 1, 10.0, "goal subscriber")  # type: ignore[attr-defined]
    probe.spin_for(0.3)
    return goal


def _diag(probe: Probe, node: str, key: str) -> str:
    return probe.diag_values(node).get(key, "")


def _level(probe: Probe, node: str) -> int:
    got = probe.diagnostics.get(node)
    return int.from_bytes(got[-1].level, "little") if got else -1  # type: ignore[attr-defined]


def _set_param(probe: Probe, node: str, name: str, value: object) -> object:
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    client = AsyncParameterClient(probe.node, node)
    assert client.wait_for_services(timeout_sec=10.0)
    fut = client.set_parameters([Parameter(name, value=value)])
    probe.spin_until(fut.done, 10.0, f"set_parameters on {node}")
    return fut.result().results[0]  # type: ignore[union-attr]


def _fine_stop(probe: Probe, upto: int | None = None) -> float:
    """max |y2| / stroke over the states seen (up to index ``upto``)."""
    states = probe.states[:upto]
    return max(abs(s[1][1]) for s in states) / STROKE


def test_hostile_goals_refused_before_planning(env: tuple[Supervisor, Probe, Path]) -> None:
    sup, probe, work = env
    # lockstep: the refusals do not depend on the loop's timing (the trajectory node refuses
    # before planning in either mode), and the valid goal at the end is then reached whatever
    # this machine's wall-clock timing (its vCPUs stall for 2-12 ms several times a second,
    # BENCHMARKS.md "Machine floor": a realtime loop here may rightly trip on its loop health)
    # paced at wall-clock speed and endless, so the nodes are there for the parameter call
    _start(sup, work, mode="lockstep", stage=("real_time_factor:=1.0", "duration_s:=0.0"))
    goal = _running(probe)
    from std_msgs.msg import Float64

    n0 = len(probe.references)
    hostile = (1e9, -1e9, TRAVEL + 1e-7, -TRAVEL - 1e-7, 0.5)
    for g in (*hostile, math.nan):
        goal.publish(Float64(data=g))  # type: ignore[attr-defined]
    probe.spin_until(
        lambda: _diag(probe, "/trajectory_generator", "goals_refused_travel") == str(len(hostile)),
        10.0,
        "the refusals counted on /diagnostics",
    )
    probe.spin_for(0.3)
    assert _diag(probe, "/trajectory_generator", "goals_refused") == str(len(hostile) + 1)
    assert _diag(probe, "/trajectory_generator", "goals_accepted") == "0"
    # nothing was planned: the reference rests at 0 and the stage did not move
    assert all(r[1] == 0.0 and r[2] == 0.0 for r in probe.references[n0:])
    assert max(abs(s[1][0]) for s in probe.states) < 1e-6
    log = sup["trajectory_generator"].log_tail(40)
    assert "goal refused before planning: goal 1e+09 m above the upper travel limit" in log
    assert "travel.max_m = 0.1 m" in log and "travel.min_m = -0.1 m" in log
    # a target set as a parameter is refused with the reason, the plan unchanged
    res = _set_param(probe, "trajectory_generator", "targets_m", [0.0, 0.5])
    assert not res.successful and "0.5 m above the upper travel limit" in res.reason  # type: ignore[attr-defined]
    # a valid goal is still accepted and reached (the loop is not stopped by refusals)
    goal.publish(Float64(data=0.02))  # type: ignore[attr-defined]
    end = time.monotonic() + 10.0
    while abs(sum(probe.states[-1][1]) - 0.02) > 5e-5 and time.monotonic() < end:
        probe.spin_for(0.1)
    assert abs(sum(probe.states[-1][1]) - 0.02) < 5e-5
    assert max(abs(s[1][0]) for s in probe.states) <= TRAVEL
    assert _fine_stop(probe) < 1.0
    assert _diag(probe, "/stage_simulator", "estop") == ""


def test_drifting_driver_latches_a_safe_stop_at_once(
    env: tuple[Supervisor, Probe, Path],
) -> None:
    sup, probe, work = env
    _start(sup, work, stage=("driver:=safety_drivers:DriftingStage",))
    probe.spin_until(
        lambda: any(s[1][0] > TRAVEL for s in probe.states), 60.0, "the drift out of the travel"
    )
    probe.spin_for(0.5)
    sup.check()
    # the first drifted sample (a 50 mm step in one period: 25 m/s) latches the safe stop: from
    # the next period on the stage applies its quick stop (the stage was at rest: |u| stays
    # small), never the controller's reaction to the jump (saturated), and holds it
    n_jump = next(i for i, s in enumerate(probe.states) if s[1][0] > 0.01)
    after = probe.efforts[n_jump + 1 :]
    assert len(after) > 100
    assert max(max(abs(u1), abs(u2)) for u1, u2 in after) < 0.05, after[:5]
    probe.spin_until(lambda: _diag(probe, "/stage_simulator", "estop") != "", 5.0, "diagnostics")
    reason = _diag(probe, "/stage_simulator", "estop")
    assert "measured coarse speed" in reason and "travel.max_speed_mps = 10 m/s" in reason, reason
    assert _level(probe, "/stage_simulator") == 2  # ERROR
    assert _diag(probe, "/stage_simulator", "travel_trips") == "1"
    # the reported position is outside the travel now: reset refused, naming why
    res = probe.call_trigger("/stage_simulator/reset")
    assert not res.success and "cause persists" in res.message, res.message  # type: ignore[attr-defined]
    assert "above the upper travel limit travel.max_m = 0.1 m" in res.message  # type: ignore[attr-defined]
    # the fine stage (its own sensor, not drifted) never reached its stop and is held at neutral
    assert _fine_stop(probe) < 0.1
    assert abs(probe.states[-1][1][1]) < 1e-6


def test_plant_that_cannot_follow_trips_the_following_error(
    env: tuple[Supervisor, Probe, Path],
) -> None:
    sup, probe, work = env
    # half the stroke: the fine stage, which follows the coarse error, keeps a quarter of its
    # stroke for the overshoot of a late tick before the trip (0.8 x left too little: seen at
    # its stop once on a machine whose vCPUs stall)
    coarse_window = 0.5 * STROKE
    # the loop-health trips off and a short arming: the following error is under test, and a
    # loop on this machine may miss half its periods for seconds (BENCHMARKS.md "Machine
    # floor"): the stage's loop-health latch would then stop the stage first (the reference
    # follows it: no following error), and a 200-period arming may never complete
    no_lh = "limits.loop_health.enabled:=false"
    _start(
        sup,
        work,
        stage=("coarse.b:=1.093", no_lh),  # a tenth of the nominal 10.93 m/s^2
        traj=("outage_periods:=10", "arm_periods:=20"),
        ctrl=(f"limits.following_error.coarse_m:={coarse_window}", no_lh),
    )
    goal = _running(probe)
    from std_msgs.msg import Float64

    goal.publish(Float64(data=0.02))  # type: ignore[attr-defined]
    probe.spin_until(
        lambda: _diag(probe, "/pcsmc_controller", "estop") != "", 10.0, "the following-error trip"
    )
    probe.spin_for(0.5)
    sup.check()
    reason = _diag(probe, "/pcsmc_controller", "estop")
    # the coarse window starts the trip; a late sample (this machine's vCPU stalls) may carry
    # the end-point error beyond its own window too by the time the trip latches: the reason
    # then names that one (the larger breach), with the time since the coarse window was left
    coarse = "coarse following error |r - y1|" in reason
    assert coarse or "following error |e|" in reason, reason
    if coarse:
        assert "following_error.coarse_m = 0.00025 m" in reason, reason
    else:
        assert "following_error.moving_m = 0.002 m" in reason, reason
    assert _level(probe, "/pcsmc_controller") == 2
    # the quick stop: the coarse stage braked to rest, the fine stage never reached its stop and
    # is held at neutral, nothing beyond the travel
    probe.spin_for(0.5)
    last = probe.states[-1]
    assert abs(last[2][0]) < 1e-3, last  # coarse velocity [m/s]
    assert abs(last[1][1]) < 1e-5, last  # fine position [m]
    assert _fine_stop(probe) < 1.0
    assert all(abs(s[1][0]) <= TRAVEL for s in probe.states)
    # the reference follows the measured state while no controller steps come (outage): the
    # cause is gone and ~/reset releases the stop; it says why when it refuses
    res = probe.call_trigger("/pcsmc_controller/reset")
    if not res.success:  # type: ignore[attr-defined]
        assert "cause persists" in res.message, res.message  # type: ignore[attr-defined]
        probe.spin_for(1.0)
        res = probe.call_trigger("/pcsmc_controller/reset")
    assert res.success, res.message  # type: ignore[attr-defined]


def test_overloaded_loop_trips_loop_health(env: tuple[Supervisor, Probe, Path]) -> None:
    sup, probe, work = env
    _start(sup, work, stage=("driver:=safety_drivers:SlowStage",))
    probe.spin_until(
        lambda: "loop health" in _diag(probe, "/stage_simulator", "estop"),
        60.0,
        "the loop-health trip",
    )
    sup.check()
    reason = _diag(probe, "/stage_simulator", "estop")
    assert "loop_health.max_fraction = 0.5" in reason and "missed or overrun" in reason, reason
    assert _level(probe, "/stage_simulator") == 2
    n_diag = len(probe.states)
    probe.spin_for(0.3)
    assert all(e == (0.0, 0.0) for e in probe.efforts[n_diag:])  # safe stop held
    res = probe.call_trigger("/stage_simulator/reset")
    assert not res.success and "cause persists: loop health" in res.message, res.message  # type: ignore[attr-defined]
    # the overload ends (SlowStage.SLOW_UNTIL); after a full healthy window reset is accepted
    end = time.monotonic() + 30.0
    while time.monotonic() < end:
        probe.spin_for(0.5)
        res = probe.call_trigger("/stage_simulator/reset")
        if res.success:  # type: ignore[attr-defined]
            break
    assert res.success, res.message  # type: ignore[attr-defined]
    assert _fine_stop(probe) < 1.0
