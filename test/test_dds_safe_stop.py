"""The loop's safe stops over real DDS (issue 9): the stage and the controller report their latch
on ``safe_stop``; the trajectory node holds its start gate and refuses goals while one is latched,
follows the measured state while the stage is stopped mid-move (so the controller is not
tripped as well), and holds the measured end point after the reset (a reset never starts a
motion).

- lockstep, paced and endless: the e-stop at step 0 holds the gate through the start signal and
  refuses a goal; after ``~/reset`` the gate opens and the planned move is reached.
- realtime 500 Hz, three processes: an e-stop mid-move; the stage coasts to rest, the reference
  follows it, the controller's following error stays inside its window; after the reset the
  stage stays where it stopped, and a new goal moves it. The loop-health trips are off here: this
  machine's vCPU stalls (BENCHMARKS.md "Machine floor") may rightly trip them, and the loop's
  timing is not what is under test (test_dds_safety.py tests those trips).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from fixtures.faults import Probe, supervised_probe
from fixtures.faults import start_loop_500hz as _start

from dualstage_ros.launcher import Supervisor

pytestmark = [pytest.mark.dds, pytest.mark.timeout(180)]

DOMAIN = 77
STAGE = "/stage_simulator"
CTRL = "/pcsmc_controller"
NO_LOOP_HEALTH = "limits.loop_health.enabled:=false"


@pytest.fixture
def env(tmp_path: Path) -> Iterator[tuple[Supervisor, Probe, Path]]:
    with supervised_probe(DOMAIN, tmp_path) as out:
        yield out


def _diag(probe: Probe, node: str, key: str) -> str:
    return probe.diag_values(node).get(key, "")


def _end(probe: Probe) -> float:
    return float(sum(probe.states[-1][1]))


def _wait_end(probe: Probe, target: float, tol: float, timeout: float) -> None:
    probe.spin_until(
        lambda: bool(probe.states) and abs(_end(probe) - target) < tol,
        timeout,
        f"the end point within {tol} m of {target} m",
    )


def test_lockstep_gate_and_goals_wait_for_the_stage_reset(
    env: tuple[Supervisor, Probe, Path],
) -> None:
    sup, probe, work = env
    _start(
        sup,
        work,
        "lockstep",
        stage=("real_time_factor:=1.0", "duration_s:=0.0"),
        traj=("targets_m:=[0.002]", "wait_for_start:=true"),
    )
    # every node reports its (released) latch at start-up: transient-local, so the probe gets it
    probe.spin_until(
        lambda: {(STAGE, ""), (CTRL, "")} <= set(probe.safe_stops), 60.0, "both safe_stop states"
    )
    res = probe.call_trigger(f"{STAGE}/emergency_stop")
    assert res.success, res.message  # type: ignore[attr-defined]
    probe.spin_until(
        lambda: (STAGE, "emergency_stop service") in probe.safe_stops, 5.0, "the latch reported"
    )
    res = probe.call_trigger("/trajectory_generator/start")
    assert res.success, res.message  # type: ignore[attr-defined]
    from std_msgs.msg import Float64

    goal = probe.publisher(Float64, "goal")
    probe.spin_until(lambda: goal.get_subscription_count() >= 1, 10.0, "goal subscriber")  # type: ignore[attr-defined]
    goal.publish(Float64(data=0.004))  # type: ignore[attr-defined]
    probe.spin_until(
        lambda: _diag(probe, "/trajectory_generator", "goals_refused_latched") == "1",
        10.0,
        "the goal refused (on /diagnostics)",
    )
    probe.spin_for(2.5)  # the gate log repeats every 2 s
    sup.check()
    assert _diag(probe, "/trajectory_generator", "started") == "False"
    assert "emergency_stop service" in _diag(probe, "/trajectory_generator", "safe_stops")
    log = sup["trajectory_generator"].log_tail(60)
    assert f"the safe stop to be reset ({STAGE}: emergency_stop service)" in log, log
    assert "goal 0.004 m refused: safe stop latched" in log, log
    assert all(abs(sum(s[1])) < 1e-9 for s in probe.states)  # nothing moved
    res = probe.call_trigger(f"{STAGE}/reset")
    assert res.success, res.message  # type: ignore[attr-defined]
    # released: the gate opens and the planned move (not the refused goal) is reached
    _wait_end(probe, 0.002, 5e-6, 30.0)
    assert "start gate open" in sup["trajectory_generator"].log_tail(60)
    assert _diag(probe, CTRL, "estop") == ""


def test_realtime_estop_mid_move_follows_then_holds_after_the_reset(
    env: tuple[Supervisor, Probe, Path],
) -> None:
    sup, probe, work = env
    _start(
        sup,
        work,
        "realtime",
        stage=(NO_LOOP_HEALTH,),
        traj=("targets_m:=[0.0]", "alpha:=0.02", "arm_periods:=20"),
        ctrl=(NO_LOOP_HEALTH,),
    )
    from std_msgs.msg import Float64

    goal = probe.publisher(Float64, "goal")
    probe.spin_until(lambda: len(probe.states) > 50, 60.0, "the running loop")
    probe.spin_until(lambda: goal.get_subscription_count() >= 1, 10.0, "goal subscriber")  # type: ignore[attr-defined]
    probe.spin_until(
        lambda: _diag(probe, "/trajectory_generator", "started") == "True", 60.0, "the start gate"
    )
    target = 0.02
    goal.publish(Float64(data=target))  # type: ignore[attr-defined]
    probe.spin_until(lambda: _end(probe) > 0.1 * target, 30.0, "the move under way")
    res = probe.call_trigger(f"{STAGE}/emergency_stop")
    assert res.success, res.message  # type: ignore[attr-defined]
    n_stop = len(probe.states)
    # zero input (the e-stop is STO): the stage coasts to rest on its damping (tau = 1 / a1 =
    # 0.47 s; from 0.03 m/s about 14 mm further; a probe that lags stops it later and faster,
    # and it may coast past the target); 4 s = 8.6 tau
    probe.spin_for(4.0)
    sup.check()
    stopped = _end(probe)
    # away from the target, so that a resumed move would show (> 1 mm) against the hold
    assert stopped > 0.1 * target and abs(stopped - target) > 1e-3, stopped
    assert abs(probe.states[-1][2][0]) < 1e-4, probe.states[-1]  # coarse at rest [m/s]
    assert all(e == (0.0, 0.0) for e in probe.efforts[n_stop + 5 :])  # the latch holds zero
    # the reference followed the measured end point: the controller saw no following error
    assert abs(probe.references[-1][1] - stopped) < 1e-6, (probe.references[-1], stopped)
    assert _diag(probe, CTRL, "estop") == ""
    assert [s for s in probe.safe_stops if s[0] == CTRL][-1] == (CTRL, "")
    res = probe.call_trigger(f"{STAGE}/reset")
    assert res.success, res.message  # type: ignore[attr-defined]
    n_reset = len(probe.states)
    probe.spin_for(1.5)
    sup.check()
    # a reset never starts a motion: the stage stays where it stopped (the controller takes
    # over at zero error; the fine stage's null motion moves the carriage, not the end point;
    # measured on a quiet machine: < 5 um)
    # within 100 um: twice the worst error at rest of the 500 Hz realtime runs here
    # (docs/hardware.md "Sizing the windows": 51 um); resuming the move would travel > 1 mm
    drift = max(abs(sum(s[1]) - stopped) for s in probe.states[n_reset:])
    assert drift < 1e-4, drift
    assert "holding the measured end point" in sup["trajectory_generator"].log_tail(60)
    assert _diag(probe, CTRL, "estop") == ""
    # a new goal moves it again
    goal.publish(Float64(data=0.01))  # type: ignore[attr-defined]
    _wait_end(probe, 0.01, 5e-5, 30.0)
