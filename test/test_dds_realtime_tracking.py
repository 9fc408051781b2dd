"""Realtime tracking over real DDS against its deterministic prediction (issue 8).

``dualstage run --mode realtime`` with the package's realtime configurations and layouts (1 kHz:
``realtime_1khz.yaml``, controller and stage composed, the trajectory apart; 500 Hz:
``realtime_500hz.yaml``, three processes), recorded. The prediction is the offline loop of the
same configuration with the run's own timing replayed (``core.replay``): the sample grid the
stage really ticked (late ticks = gaps) and, for every answer, the tick it really reached the
stage at (from the bag's publish times). With the lockstep twin that timing is the only
difference, so the run must track as its replay does:

``max |y_run - y_replay| <= floor + n_ambiguous * e_T``

- ``floor``: the difference the start-up leaves, measured in the same run while the loop holds
  the start position before the move. The replay starts ``PRE_PERIODS`` samples before the move
  start, with the plant where the run's was then (at rest) and a fresh controller (the real one
  has been running since the node started); its observer forgets that within a few of its time
  constants, so the floor is the largest difference over the last ``FLOOR_PERIODS`` samples
  before the move, and must itself stay below 1 um;
- ``n_ambiguous``: answers published within ``AMBIGUOUS_S`` of the stage's next tick (the
  publish times cannot tell which side of the tick they reached the stage);
- ``e_T = 2 b1 T (T / 2 + 1 / lambda_end)``: what one period on a wrong input can add at most
  (a full-swing input error ``|du1| <= 2`` gives ``dv <= 2 b1 T``; the sliding loop removes it
  within ``1 / lambda_end``).

A realtime loop that applies a command to the wrong period, loses the horizon, runs the
reference off its grid or starts the move before it is armed fails it by orders of magnitude
(tens of um). The run must also keep the fine stage off its stops, cover the whole move (the
run's duration counts from the move start) and start armed. The figures (max |e| run /
replay / lockstep) are printed; the targets per layout are the bench's (bench/bench_tracking.py).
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
#: the replay starts this many samples before the move start (the clean run the gate required)
PRE_PERIODS = 200
#: the floor is measured over the last samples before the move start
FLOOR_PERIODS = 50

pytestmark = pytest.mark.timeout(180)


def _clean_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("ROS_", "AMENT_", "RMW_"))}
    env.pop("PYTHONPATH", None)
    return env


def _run(tmp_path: Path, domain_id: int, *extra: str) -> tuple[dict[str, float], Path]:
    out = tmp_path / "run"
    proc = subprocess.run(
        [str(DUALSTAGE), "run", "--mode", "realtime", "--json", "--quiet", "--out", str(out),
         "--domain-id", str(domain_id), "--timeout", "120", *extra],
        capture_output=True, text=True, timeout=170, env=_clean_env(), cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return dict(json.loads(proc.stdout)), out


def _check_against_replay(out: Path, metrics: dict[str, float], rate_hz: float) -> None:
    import dataclasses

    from dualstage_ros.bag import load_run
    from dualstage_ros.bag.report import _parse, load_ticks
    from dualstage_ros.config import load_sim_config
    from dualstage_ros.core.replay import replay
    from dualstage_ros.core.simulate import simulate
    from dualstage_ros.core.spec import replace_flat

    cfg = load_sim_config(out / "config.yaml")
    assert cfg.control_rate_hz == rate_hz
    data = load_run(out / "bag")
    ticks = load_ticks(out / "bag")
    parsed = _parse(out / "bag")
    lockstep = simulate(cfg)
    log = (out / "logs" / "trajectory_generator.log").read_text()
    assert "start gate open" in log and "not armed" not in log, log[-2000:]
    i0 = int(np.flatnonzero(ticks.k >= 0)[0])
    # the loop armed at rest before the move (the start gate): at least arm_periods samples
    assert i0 >= PRE_PERIODS, "the move started before the loop armed"
    # the replay window: PRE_PERIODS samples before the move start to the end
    s = np.s_[i0 - PRE_PERIODS :]
    y1 = np.array([parsed.states[int(st)][0] for st in parsed.stamps[s]])
    y2 = np.array([parsed.states[int(st)][1] for st in parsed.stamps[s]])
    k = ticks.k[s]
    arrival = np.where(ticks.arrival[s] >= 0, ticks.arrival[s] - (i0 - PRE_PERIODS), -1)
    plant = replace_flat(cfg.plant, {"y1_initial_m": float(y1[0]), "y2_initial_m": float(y2[0])})
    rep = replay(dataclasses.replace(cfg, plant=plant), k, arrival)
    moving = k >= 0
    # the whole move is in the run (duration_s counts from the move start)
    n_move = len(lockstep) - 1
    assert k[-1] >= n_move - 1, (k[-1], n_move)
    # tolerance (module doc)
    floor = float(np.max(np.abs((y1 + y2 - rep.y)[PRE_PERIODS - FLOOR_PERIODS : PRE_PERIODS])))
    assert floor <= 1e-6, f"at rest before the move the run left its replay by {floor:.3e} m"
    idx = np.arange(k.shape[0])
    sent = parsed.state_sent[s]
    ans = parsed.answer_sent[s]
    nxt = np.append(sent[1:], np.iinfo(np.int64).max)
    near_tick = (ans >= 0) & (np.abs(ans - nxt) < AMBIGUOUS_S * 1e9)
    ambiguous = int(np.count_nonzero(moving & near_tick))
    late_answers = int(np.count_nonzero(moving & (arrival > idx)))
    unanswered = int(np.count_nonzero(moving & (arrival < 0)))
    gaps = int(np.sum(np.diff(k[moving]) - 1))
    big_t = cfg.dt
    e_t = 2.0 * cfg.nominal.coarse.b * big_t * (big_t / 2.0 + 1.0 / cfg.controller.lambda_end)
    tol = floor + 1e-9 + ambiguous * e_t
    dev = float(np.max(np.abs(data.y - rep.y[moving])))
    e_run = float(np.max(np.abs(data.error)))
    e_rep = float(np.max(np.abs(rep.error[moving])))
    e_ls = float(np.max(np.abs(lockstep.error)))
    print(
        f"realtime {rate_hz:g} Hz: max|e| run {e_run * 1e6:.3f} um, replay {e_rep * 1e6:.3f} um, "
        f"lockstep {e_ls * 1e6:.3f} um (ratio {e_run / e_ls:.2f}); max|y_run - y_replay| "
        f"{dev * 1e6:.4f} um <= {tol * 1e6:.4f} um (floor {floor * 1e6:.4f} um, {ambiguous} "
        f"ambiguous x {e_t * 1e6:.1f} um); late answers {late_answers}, unanswered "
        f"{unanswered}, skipped periods {gaps}; bag: misses {metrics['deadline_misses']}, "
        f"overruns {metrics['overruns']}"
    )
    assert dev <= tol, f"the run left its timing's prediction: {dev:.3e} m > {tol:.3e} m"
    assert abs(e_run - e_rep) <= tol
    # the fine stage never reaches its stops
    assert float(np.max(np.abs(data.y2))) < cfg.plant.fine_stroke_m, "fine stage on its stop"
    # the metrics report what the replay was given
    assert metrics["overruns"] == gaps and metrics["t_start_s"] == 0.0


def test_realtime_1khz_recommended_layout_tracks_as_its_timing_predicts(tmp_path: Path) -> None:
    """1 kHz, the default realtime run: realtime_1khz.yaml, stage+controller composed."""
    metrics, out = _run(tmp_path, 86)
    plan = (out / "run.yaml").read_text()
    assert "lead_periods: 5" in plan  # the configuration's node-only lines reach the nodes
    assert (out / "logs" / "dualstage_composed.log").is_file()
    _check_against_replay(out, metrics, 1000.0)


def test_realtime_500hz_three_processes_track_as_their_timing_predicts(tmp_path: Path) -> None:
    """500 Hz: realtime_500hz.yaml, three processes (the recommended layout at this rate)."""
    metrics, out = _run(tmp_path, 87, "--rate", "500")
    assert (out / "logs" / "pcsmc_controller.log").is_file()
    _check_against_replay(out, metrics, 500.0)
