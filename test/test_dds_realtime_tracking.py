"""Realtime tracking over real DDS against its deterministic prediction (issue 8).

``dualstage run --mode realtime`` with the package's realtime configurations and layouts (1 kHz:
``realtime_1khz.yaml``, controller and stage composed, the trajectory apart; 500 Hz:
``realtime_500hz.yaml``, three processes), recorded. The prediction is the offline loop of the
same configuration with the run's own timing replayed (``core.replay``) from the move start:
the sample grid the stage really ticked (late ticks = gaps) and, for every answer, the tick it
really reached the stage at (from the bag's publish times), the plant starting where the run's
was at the move start. Timing and that start are then the only differences from the lockstep
twin, so the run must track as its replay does, within what the replay cannot know:

``max |y_run - y_replay| <= |v(0)| / lambda + b |dpsi_hat(0)| tau (tau + 1 / lambda)
                            + n_ambiguous * e_T + 1 nm``

- ``|v(0)|``: the measured velocity at the move start (the replay starts at rest), removed by
  the sliding loop within ``1 / lambda_end``;
- ``dpsi_hat(0)``: the replay's controller first steps open loop through the run's recorded
  clean periods at rest (``core.replay.Warmup``: measurements, inputs), so its observer holds
  what the run's had learned; the difference of the two estimates at the move start (the run's
  recorded in ``controller_state``) is an input error of at most that size per stage, forgotten
  within ``tau = q_order / (2 pi q_cutoff_hz)``;
- ``n_ambiguous``: answers published within ``AMBIGUOUS_S`` of the stage's next tick (the
  publish times cannot tell which side of the tick they reached the stage), each at most
  ``e_T = 2 b1 T (T / 2 + 1 / lambda_end)`` (a full-swing input error over one period).

A realtime loop that applies a command to the wrong period, loses the horizon, runs the
reference off its grid or starts the move before it is armed fails it by orders of magnitude.
The run must also keep the fine stage off its stops, cover the whole move (the run's duration
counts from the move start) and start after an arming phase at rest. The figures
(max |e| run / replay / lockstep) are printed; the targets per layout are the bench's
(bench/bench_tracking.py).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
DUALSTAGE = Path(sys.executable).parent / "dualstage"
#: an answer published this close to the stage's next tick may be on either side of it [s]
AMBIGUOUS_S = 2e-4
#: the clean periods the start gate requires (the trajectory node's default arm_periods)
ARM_PERIODS = 200

pytestmark = pytest.mark.timeout(180)


def _clean_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("ROS_", "AMENT_", "RMW_"))}
    env.pop("PYTHONPATH", None)
    return env


def _run(tmp_path: Path, domain_id: int, *extra: str) -> tuple[dict[str, float] | None, Path]:
    """The run's metrics, or None when the loop never armed (the machine could not hold the
    rate while it waited): the run then ends on its timeout with the stage held at rest, which
    :func:`_check_held_at_rest` asserts instead (tracking cannot be judged without a move)."""
    out = tmp_path / "run"
    proc = subprocess.run(
        [str(DUALSTAGE), "run", "--mode", "realtime", "--json", "--quiet", "--out", str(out),
         "--domain-id", str(domain_id), "--timeout", "120", *extra],
        capture_output=True, text=True, timeout=170, env=_clean_env(), cwd=tmp_path,
    )  # fmt: skip
    if proc.returncode != 0 and "exceeded --timeout" in proc.stderr:
        log = (out / "logs" / "trajectory_generator.log").read_text()
        if "start gate open" not in log and "first move held at rest until it arms" in log:
            print(f"the loop never armed on this machine (tracking not judged): {log[-600:]}")
            return None, out
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return dict(json.loads(proc.stdout)), out


def _check_held_at_rest(out: Path) -> None:
    """A loop that never armed never moved: no ``move_start`` in the bag, the end point never
    headed for the 5 mm target (within 10 % of the move of its start) and the fine stage never
    reached its stop. Not tighter: a loop this late (a CI run here: 50 % of the periods missed
    while it waited) swings at rest until the loop-health trip latches, 278 um with the fine
    stage at 397 um of its 500 um stroke in that run."""
    from dualstage_ros.bag import iter_messages
    from dualstage_ros.bag.cdr import decode_joint_state
    from dualstage_ros.config import load_sim_config

    assert "/move_start" not in {m.topic for m in iter_messages(out / "bag")}
    cfg = load_sim_config(out / "config.yaml")
    pos = np.array(
        [decode_joint_state(m.data).position for m in iter_messages(out / "bag", ["/joint_states"])]
    )
    assert pos.shape[0] > 500, "the loop did not run"
    start = cfg.trajectory.start_position_m
    move = abs(cfg.trajectory.targets_m[0] - start)
    end = pos.sum(axis=1)
    print(f"held: max |y - start| {np.max(np.abs(end - start)):.3e} m, max |y2| "
          f"{np.max(np.abs(pos[:, 1])):.3e} m")  # fmt: skip
    assert np.max(np.abs(end - start)) < 0.1 * move
    assert np.max(np.abs(pos[:, 1])) < cfg.plant.fine_stroke_m


def _controller_watchdog_trips(bag: Path) -> tuple[int, int]:
    """The controller's measurement-watchdog expirations on the bag's /diagnostics, and the
    safe-stop latches on its /safe_stop."""
    from fixtures.bags import bag_statuses, node_values

    from dualstage_ros.conversions import safe_stop_from_msg

    trips = max((int(v) for v in node_values(bag, "pcsmc_controller", "watchdog_trips")), default=0)
    latches = sum(1 for st in bag_statuses(bag, "/safe_stop") if safe_stop_from_msg(st)[1])
    return trips, latches


def _check_broken_loop(out: Path, data: object, trips: int, latches: int, max_gap: int) -> None:
    """A run whose loop broke (the controller's watchdog zeroed the command and restarted it):
    the fine stage stays off its stops, the end point inside the travel, and unless a safe stop
    latched the move still ends within the following-error window of its target."""
    from dualstage_ros.config import load_sim_config

    cfg = load_sim_config(out / "config.yaml")
    y, y2, e = data.y, data.y2, data.error  # type: ignore[attr-defined]
    print(
        f"the loop broke: controller watchdog trips {trips}, largest sample gap {max_gap} "
        f"periods, safe-stop latches {latches}; final |e| {abs(float(e[-1])):.3e} m, "
        f"max |y2| {float(np.max(np.abs(y2))):.3e} m"
    )
    assert float(np.max(np.abs(y2))) < cfg.plant.fine_stroke_m, "fine stage on its stop"
    travel = cfg.limits.travel
    assert travel.min_m <= float(np.min(y)) and float(np.max(y)) <= travel.max_m
    if not latches:
        assert abs(float(e[-1])) < cfg.limits.following_error.rest_m


def _check_against_replay(out: Path, metrics: dict[str, float], rate_hz: float) -> None:
    import dataclasses
    import math

    from dualstage_ros.bag import load_run
    from dualstage_ros.bag.report import _parse, load_ticks
    from dualstage_ros.config import load_sim_config
    from dualstage_ros.core.replay import Warmup, replay
    from dualstage_ros.core.simulate import simulate
    from dualstage_ros.core.spec import replace_flat

    cfg = load_sim_config(out / "config.yaml")
    assert cfg.control_rate_hz == rate_hz
    data = load_run(out / "bag")
    ticks = load_ticks(out / "bag")
    parsed = _parse(out / "bag")
    lockstep = simulate(cfg)
    log = (out / "logs" / "trajectory_generator.log").read_text()
    # the start gate opened (armed, or after arm_timeout_s on a machine too busy to arm: the
    # replay below still holds the run to its timing)
    assert "start gate open" in log, log[-2000:]
    armed = "not armed" not in log
    i0 = int(np.flatnonzero(ticks.k >= 0)[0])
    # the loop armed at rest before the move (the start gate)
    assert i0 >= ARM_PERIODS, "the move started before the loop armed"
    s = np.s_[i0:]
    stamps = parsed.stamps[s]
    y1 = np.array([parsed.states[int(st)][0] for st in stamps])
    y2 = np.array([parsed.states[int(st)][1] for st in stamps])
    k = ticks.k[s]
    arrival = np.where(ticks.arrival[s] >= 0, ticks.arrival[s] - i0, -1)
    plant = replace_flat(cfg.plant, {"y1_initial_m": float(y1[0]), "y2_initial_m": float(y2[0])})
    # the replay's controller steps through the recorded clean run at rest first (warm-up)
    w = np.s_[i0 - ARM_PERIODS : i0]
    wst = parsed.stamps[w]
    vel = np.array([parsed.velocities.get(int(st), (0.0, 0.0)) for st in wst])
    warm = Warmup(
        k=ticks.k[w],
        y1=np.array([parsed.states[int(st)][0] for st in wst]),
        y2=np.array([parsed.states[int(st)][1] for st in wst]),
        v1=vel[:, 0],
        v2=vel[:, 1],
        u=parsed.u[w],
    )
    rep = replay(dataclasses.replace(cfg, plant=plant), k, arrival, warm)
    # the whole move is in the run (duration_s counts from the move start)
    n_move = len(lockstep) - 1
    assert k[-1] >= n_move - 1, (k[-1], n_move)
    # tolerance (module doc)
    lam = cfg.controller.lambda_end
    v0 = parsed.velocities.get(int(stamps[0]), (0.0, 0.0))
    labels = parsed.labels
    psi0 = parsed.internals[i0] if parsed.internals is not None else np.zeros(len(labels))
    assert rep.internals is not None
    psi0_rep = rep.internals[0]
    obs = cfg.controller.observer
    tau = obs.q_order / (2.0 * math.pi * obs.q_cutoff_hz) if obs.q_order else 0.0
    b = (cfg.nominal.coarse.b, cfg.nominal.fine.b)
    dpsi = sum(
        bj
        * abs(
            float(psi0[labels.index(f"psi_hat{j + 1}")])
            - float(psi0_rep[rep.internal_labels.index(f"psi_hat{j + 1}")])
        )
        for j, bj in enumerate(b)
    )
    start_term = (abs(v0[0]) + abs(v0[1])) / lam + dpsi * tau * (tau + 1.0 / lam)
    idx = np.arange(k.shape[0])
    sent = parsed.state_sent[s]
    ans = parsed.answer_sent[s]
    nxt = np.append(sent[1:], np.iinfo(np.int64).max)
    ambiguous = int(np.count_nonzero((ans >= 0) & (np.abs(ans - nxt) < AMBIGUOUS_S * 1e9)))
    late_answers = int(np.count_nonzero(arrival > idx))
    unanswered = int(np.count_nonzero(arrival < 0))
    gaps = int(np.sum(np.diff(k) - 1))
    big_t = cfg.dt
    e_t = 2.0 * cfg.nominal.coarse.b * big_t * (big_t / 2.0 + 1.0 / lam)
    tol = start_term + ambiguous * e_t + 1e-9
    dev = float(np.max(np.abs(data.y - rep.y)))
    e_run = float(np.max(np.abs(data.error)))
    e_rep = float(np.max(np.abs(rep.error)))
    e_ls = float(np.max(np.abs(lockstep.error)))
    print(
        f"realtime {rate_hz:g} Hz: max|e| run {e_run * 1e6:.3f} um, replay {e_rep * 1e6:.3f} um, "
        f"lockstep {e_ls * 1e6:.3f} um (ratio {e_run / e_ls:.2f}); max|y_run - y_replay| "
        f"{dev * 1e6:.4f} um <= {tol * 1e6:.4f} um (start {start_term * 1e6:.4f} um, "
        f"{ambiguous} ambiguous x {e_t * 1e6:.1f} um); late answers {late_answers}, "
        f"unanswered {unanswered}, skipped periods {gaps}; bag: misses "
        f"{metrics['deadline_misses']}, overruns {metrics['overruns']}; armed {armed}"
    )
    # the loop ran against the planned reference (an outage of the loop would have re-planned
    # it from the measured state: the prediction does not hold then, and the loop was broken)
    replanned = float(np.max(np.abs(data.yr - rep.yr)))
    trips, latches = _controller_watchdog_trips(out / "bag")
    if trips and (dev > tol or replanned > 1e-9):
        # the stage's samples stopped reaching the controller for watchdog_periods (a vCPU
        # stall: seen once here, 20 ms at 500 Hz): the command was zeroed and the controller
        # restarted where the stage was. A broken loop, which the replay does not model: the
        # run is held to what the safety design promises instead. A trip that did not break
        # the move (one during the arming: seen here too) leaves every assertion below
        _check_broken_loop(out, data, trips, latches, int(np.max(np.diff(k))))
        return
    log_tail = log[-1500:]
    assert replanned <= 1e-9, f"the reference was re-planned ({replanned:.3e} m): {log_tail}"
    assert dev <= tol, f"the run left its timing's prediction: {dev:.3e} m > {tol:.3e} m"
    assert e_run <= e_rep + tol
    # the fine stage never reaches its stops
    assert float(np.max(np.abs(data.y2))) < cfg.plant.fine_stroke_m, "fine stage on its stop"
    # the metrics report what the replay was given; the move starts at the origin (detected
    # from the reference to 1 ns, the stamps' resolution, also when the first samples are missing)
    assert metrics["overruns"] == gaps and abs(metrics["t_start_s"]) < 1e-9


def test_realtime_1khz_recommended_layout_tracks_as_its_timing_predicts(tmp_path: Path) -> None:
    """1 kHz, the default realtime run: realtime_1khz.yaml, stage+controller composed."""
    metrics, out = _run(tmp_path, 86)
    plan = (out / "run.yaml").read_text()
    # the configuration's node-only lines reach the nodes (the reference published ahead)
    from dualstage_ros.commands.run import config_node_params
    from dualstage_ros.config import default_config_path

    lead = config_node_params(default_config_path("realtime_1khz.yaml"))["trajectory_generator"]
    assert f"lead_periods: {lead['lead_periods']}" in plan
    assert (out / "logs" / "dualstage_composed.log").is_file()
    if metrics is None:
        _check_held_at_rest(out)
        return
    _check_against_replay(out, metrics, 1000.0)


def test_realtime_500hz_three_processes_track_as_their_timing_predicts(tmp_path: Path) -> None:
    """500 Hz: realtime_500hz.yaml, three processes (the recommended layout at this rate)."""
    metrics, out = _run(tmp_path, 87, "--rate", "500")
    assert (out / "logs" / "pcsmc_controller.log").is_file()
    if metrics is None:
        _check_held_at_rest(out)
        return
    _check_against_replay(out, metrics, 500.0)
