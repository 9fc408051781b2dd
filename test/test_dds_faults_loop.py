"""Closed-loop faults over real DDS with the three real nodes in realtime mode (500 Hz).

- The controller is SIGKILLed mid-move: the stage's command watchdog zeroes the input within 3
  control periods; a controller started again resumes from where the stage is, without a jump
  (it resets at the measured state; the trajectory node follows the stage while no commands
  come and re-plans from there when they resume) and completes the move.
- The fine stage at its stroke limit (a small stroke, a disturbance pushing it into the stop):
  the host clips the inputs that push further into the stop, the observer does not wind up and
  the null motion brings the fine stage back off the stop.
- Every node publishes /diagnostics.
"""

from __future__ import annotations

import os
import signal
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from conftest import ros_env
from fixtures.faults import CONTROLLER_500HZ, Probe, node_argv

from dualstage_ros.launcher import Supervisor

pytestmark = [pytest.mark.dds, pytest.mark.timeout(180)]

DOMAIN = 74
RATE = 500.0
PERIOD_NS = 2_000_000
TARGET = 0.02


#: SCHED_FIFO where permitted (as the realtime tests of the nodes do): the timing checks must
#: not depend on what else the shared machine runs
RT = "rt_priority:=20"


def _ctrl_argv(work: Path) -> list[str]:
    return node_argv("pcsmc_controller", *CONTROLLER_500HZ, RT, rate=RATE, workdir=work)


def _start_loop(
    sup: Supervisor, work: Path, stage_params: tuple[str, ...], traj_params: tuple[str, ...]
) -> None:
    sup.start(
        "pcsmc_controller",
        _ctrl_argv(work),
    )
    sup.start(
        "trajectory_generator",
        node_argv("trajectory_generator", *traj_params, RT, rate=RATE, workdir=work),
    )
    sup.start(
        "stage_simulator", node_argv("stage_simulator", *stage_params, RT, rate=RATE, workdir=work)
    )


@pytest.fixture
def loop_env(tmp_path: Path) -> Iterator[tuple[Supervisor, Probe, Path]]:
    with Supervisor(tmp_path / "logs", env=ros_env(DOMAIN)) as sup, Probe(DOMAIN) as probe:
        try:
            yield sup, probe, tmp_path
        finally:
            for child in sup:
                print(f"--- {child.name} ---\n{child.log_tail(15)}")


def _send_goal(probe: Probe, goal: object, target: float) -> None:
    """Publish ``goal`` until the reference starts moving toward it (a goal published before
    the trajectory node matched the probe's writer is lost: volatile QoS)."""
    from std_msgs.msg import Float64

    n0 = len(probe.references)
    end = time.monotonic() + 30.0
    while not any(abs(r[1]) > 1e-7 for r in probe.references[n0:]):
        assert time.monotonic() < end, "the trajectory node never took the goal"
        goal.publish(Float64(data=target))  # type: ignore[attr-defined]
        probe.spin_for(0.1)


def _end(state: tuple[int, tuple[float, ...], tuple[float, ...], float]) -> float:
    return state[1][0] + state[1][1]


def test_controller_sigkill_safe_stop_and_bumpless_restart(
    loop_env: tuple[Supervisor, Probe, Path],
) -> None:
    sup, probe, work = loop_env
    bag, ready = work / "bag", work / "recorder.ready"
    sup.start(
        "bag_recorder",
        [
            sys.executable,
            "-m",
            "dualstage_ros.nodes.bag_recorder",
            "--ros-args",
            "-p",
            f"output:={bag}",
            "-p",
            f"ready_file:={ready}",
        ],
    )
    probe.spin_until(ready.exists, 60.0, "the bag recorder")
    _start_loop(
        sup,
        work,
        ("perturbation.enabled:=false", "watchdog_periods:=3"),
        # a slow move (reference derated to 2 % of the input: ~0.6 s) so that the kill, which the
        # probe triggers from what it sees (5 % of the move, ~0.1 s in), lands mid-move even when
        # the probe lags by 0.5 s (seen at alpha 0.1, 0.3 s: on a machine whose vCPUs stall)
        ("targets_m:=[0.0]", "outage_periods:=10", "alpha:=0.02"),
    )
    from std_msgs.msg import Float64

    goal = probe.publisher(Float64, "goal")
    probe.spin_until(lambda: len(probe.states) > 50, 60.0, "the running loop")
    probe.spin_until(lambda: goal.get_subscription_count() >= 1, 10.0, "goal subscriber")  # type: ignore[attr-defined]
    # the probe must see the controller's commands before the kill (discovery between the
    # probe and the controller can take longer than the loop's own)
    probe.spin_until(lambda: len(probe.commands) > 10, 30.0, "the controller's commands")
    _send_goal(probe, goal, TARGET)
    # mid-move: kill the controller once the end point has covered a twentieth of the move
    probe.spin_until(
        lambda: bool(probe.states) and _end(probe.states[-1]) > TARGET / 20, 60.0, "the move"
    )
    sup.check()
    os.kill(sup["pcsmc_controller"].pid, signal.SIGKILL)
    t_kill_ns = time.time_ns()
    n_kill = len(probe.states)
    assert sup["pcsmc_controller"].wait(5.0) == -signal.SIGKILL
    probe.spin_for(1.0)
    assert sup["stage_simulator"].alive() and sup["trajectory_generator"].alive()
    assert _end(probe.states[n_kill]) < TARGET, "killed too late: the move was over"

    # zero input within 3 control periods of the last command: the command echoes the stamp
    # of the state it answers; the stage applies it over the next period, may hold it while its
    # watchdog runs (3 periods), then applies zero. Two samples of slack: commands in flight
    # at the kill may reach the stage and not the probe (a killed writer resends nothing).
    index = {st[0]: i for i, st in enumerate(probe.states)}
    answered = [index[s] for _d, s, _t in probe.commands if s in index]
    assert answered, "the probe saw no command of the controller"
    n_last = max(answered)
    zero_at = next(
        i for i in range(n_last + 1, len(probe.efforts)) if probe.efforts[i] == (0.0, 0.0)
    )
    assert zero_at - n_last <= 6, (n_last, zero_at, probe.efforts[n_last : zero_at + 1])
    moving = [(i, e) for i, e in enumerate(probe.efforts[zero_at:], zero_at) if e != (0.0, 0.0)]
    assert not moving, f"the stage did not stay stopped: {moving[:5]}"
    probe.spin_until(
        lambda: int(probe.diag_values("/stage_simulator").get("watchdog_trips", "0")) >= 1,
        5.0,
        "the stage's watchdog trip on /diagnostics",
    )
    # the trajectory node saw the outage and follows the stage
    probe.spin_until(
        lambda: (
            "follows the measured state"
            in getattr(
                (probe.diagnostics.get("/trajectory_generator") or [None])[-1], "message", ""
            )
        ),
        5.0,
        "the trajectory's outage report",
    )

    # restart: resumes from the current state without a jump and completes the move
    n_restart = len(probe.states)
    n_cmd = len(probe.commands)
    n_int = len(probe.internals)
    sup.start(
        "pcsmc_controller",
        _ctrl_argv(work),
    )
    probe.spin_until(
        lambda: any(d != (0.0, 0.0) for d, _s, _t in probe.commands[n_cmd:]), 60.0, "restart"
    )
    # its controller_state too (each writer of a new participant is discovered on its own)
    probe.spin_until(lambda: len(probe.internals) > n_int + 3, 30.0, "the new controller_state")
    end = time.monotonic() + 15.0  # the re-planned move from where the stage coasted
    while abs(_end(probe.states[-1]) - TARGET) > 2e-5 and time.monotonic() < end:
        probe.spin_for(0.1)
    probe.spin_for(0.5)
    # the error does not jump at the restart: the new controller's first steps see the
    # reference where the stage is (what follows is the re-planned move from where it coasted)
    e_new = probe.internal("e")[n_int:]
    assert len(e_new) >= 3, "no controller_state from the restarted controller"
    assert max(abs(e) for e in e_new[:3]) < 1e-4, (
        e_new[:3],
        _end(probe.states[n_restart]),
        _end(probe.states[-1]),
        sup["trajectory_generator"].log_tail(8),
    )
    # the stage had coasted far from the old reference: a restart against it would have jumped
    y_coast = _end(probe.states[n_restart])
    assert abs(y_coast - TARGET) > 1e-3, y_coast
    final = _end(probe.states[-1])
    assert abs(final - TARGET) < 5e-5, f"move not completed after restart: at {final} m"
    # /diagnostics come at 1 Hz: the restarted controller may have completed the move before
    # its first one (a short re-planned move)
    for node in ("/stage_simulator", "/pcsmc_controller", "/trajectory_generator"):
        probe.spin_until(lambda n=node: bool(probe.diagnostics.get(n)), 3.0, f"{node} diagnostics")
    for child in ("stage_simulator", "trajectory_generator", "pcsmc_controller", "bag_recorder"):
        assert sup[child].alive(), sup[child].log_tail()
    # the recorder kept recording through the kill and the restart (the restarted controller
    # is a new DDS participant: give the recorder's discovery of it the seconds it takes on a
    # slow machine; the controller keeps publishing every period meanwhile)
    probe.spin_for(3.0)
    assert sup.stop("bag_recorder") == 0, sup["bag_recorder"].log_tail()
    from dualstage_ros.bag import iter_messages

    after = [m for m in iter_messages(bag, ["/joint_states"]) if m.log_time_ns > t_kill_ns]
    assert len(after) >= 0.5 * RATE, f"only {len(after)} joint_states recorded after the kill"
    cmds = [m for m in iter_messages(bag, ["/command"]) if m.log_time_ns > t_kill_ns + 10**9]
    assert cmds, "the restarted controller's commands were not recorded"


def test_fine_stage_at_its_stroke_limit_is_clipped_and_recovers(
    loop_env: tuple[Supervisor, Probe, Path],
) -> None:
    """A 5 mm move with a fine stroke of 1 um: the fine stage runs into its stop during the move
    (the end-point loop wants more fine motion than the stroke allows). The host removes the
    fine input that pushes further into the stop, the observer estimate stays bounded (no wind-up:
    it sees the applied, clipped input) and after the move the null motion brings the fine stage
    back off the stop while the end point settles at the target."""
    sup, probe, work = loop_env
    stroke = 1e-6
    _start_loop(
        sup,
        work,
        ("perturbation.enabled:=false", f"fine_stroke_m:={stroke}"),
        ("targets_m:=[0.0]",),
    )
    from std_msgs.msg import Float64

    goal = probe.publisher(Float64, "goal")
    probe.spin_until(lambda: len(probe.states) > 50, 60.0, "the running loop")
    probe.spin_until(lambda: goal.get_subscription_count() >= 1, 10.0, "goal subscriber")  # type: ignore[attr-defined]
    n0 = len(probe.states)
    _send_goal(probe, goal, 0.005)
    probe.spin_for(2.0)
    sup.check()
    y2 = np.array([s[1][1] for s in probe.states[n0:]])
    assert np.max(np.abs(y2)) >= stroke * (1 - 1e-9), "the fine stage never reached its stop"
    at_stop = np.abs(y2) >= stroke * (1 - 1e-9)
    assert np.count_nonzero(at_stop) >= 3
    # the host clipped the inputs into the stop: while at the stop, u2 never pushes further in
    eff = np.array(probe.efforts[n0:])
    into = at_stop[1:] & (eff[1:, 1] * y2[:-1] > 0.0) & (np.abs(y2[:-1]) >= stroke * (1 - 1e-9))
    assert not np.any(into), "a fine input into the stop reached the driver"
    probe.spin_until(
        lambda: int(probe.diag_values("/stage_simulator").get("clipped_into_stop", "0")) > 0,
        5.0,
        "clipped inputs on /diagnostics",
    )
    assert float(probe.diag_values("/stage_simulator")["stroke_use"]) >= 0.999
    # the observer did not wind up: its fine estimate is bounded and back near the truth (0)
    probe.spin_until(lambda: len(probe.internals) > 50, 10.0, "controller_state samples")
    psi2 = np.array(probe.internal("psi_hat2"))
    assert np.max(np.abs(psi2)) < 2.0, f"observer wound up: max |psi_hat2| {np.max(np.abs(psi2))}"
    assert abs(psi2[-1]) < 0.02, psi2[-1]
    # recovery: the null motion brought the fine stage off the stop; the end point is there
    final = probe.states[-1][1]
    assert abs(final[1]) < 0.5 * stroke, f"fine stage still at {final[1]} m"
    assert abs(final[0] + final[1] - 0.005) < 2e-6, final
