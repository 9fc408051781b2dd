"""A realtime loop that cannot arm never starts the move (``arm_timeout_action = hold``).

``dualstage run --mode realtime`` with ``arm_periods`` far beyond what the run lasts and
``arm_timeout_s = 0.5``: the trajectory node reports the loop as not on time (error log) and
holds the first move; the stage stays at rest for the whole run (the bag holds its states and no
``move_start`` event), and the run ends on its wall-clock limit.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import ros_env

ROOT = Path(__file__).resolve().parents[1]
DUALSTAGE = Path(sys.executable).parent / "dualstage"
DOMAIN = 89

pytestmark = pytest.mark.timeout(120)


def test_loop_that_cannot_arm_holds_the_stage_at_rest(tmp_path: Path) -> None:
    from dualstage_ros.bag import iter_messages
    from dualstage_ros.bag.cdr import decode_joint_state

    cfg = yaml.safe_load((ROOT / "config" / "realtime_1khz.yaml").read_text())
    cfg["trajectory_generator"]["ros__parameters"]["arm_timeout_s"] = 0.5
    path = tmp_path / "hold.yaml"
    path.write_text(yaml.safe_dump(cfg))
    out = tmp_path / "run"
    proc = subprocess.run(
        [str(DUALSTAGE), "run", "--mode", "realtime", "--config", str(path), "--out", str(out),
         "--domain-id", str(DOMAIN), "--arm-periods", "1000000", "--timeout", "8", "--quiet"],
        env=ros_env(DOMAIN), capture_output=True, text=True, timeout=100,
    )  # fmt: skip
    assert proc.returncode != 0, "the run ended as if it had moved"
    log = (out / "logs" / "trajectory_generator.log").read_text()
    assert "first move held at rest" in log, log[-2000:]
    assert "start gate open" not in log, log[-2000:]
    topics = {m.topic for m in iter_messages(out / "bag")}
    assert "/move_start" not in topics
    y = []
    for m in iter_messages(out / "bag", ["/joint_states"]):
        msg = decode_joint_state(m.data)
        y.append(msg.position[0] + msg.position[1])
    y_arr = np.asarray(y)
    assert y_arr.size > 500, "the loop did not run"
    start = float(cfg["trajectory_generator"]["ros__parameters"]["start_position_m"])
    target = float(cfg["trajectory_generator"]["ros__parameters"]["targets_m"][0])
    dev = np.abs(y_arr - start)
    trip = _stage_trip(out / "bag")
    if trip is None:
        # held at rest: the perturbation set's disturbances still act (transients of a few tens
        # of um at 1 kHz gains, also from the machine's late ticks at any time), but the stage
        # never heads for the target: every excursion is below 1 % of the move, and the hold
        # stays centred on the start (the median of the last 200 samples: no drift; one late
        # tick near the end left a 20 um transient in a CI run)
        assert np.max(dev) < 0.01 * abs(target - start), np.max(dev)
        assert np.median(dev[-200:]) < 5e-6, np.median(dev[-200:])
        return
    # a loaded machine may break the loop while it waits (loop health): the stage's quick stop
    # then holds the coarse stage where the stop began and the fine stage at neutral against the
    # perturbation set's largest forces, so the end point stays within their static deflection
    # (|F1| / coarse_kp + |F2| / fine_kp, plus the 1 % of the hold before the trip): never
    # heading for the target, never drifting away (zero input drifts ~28 mm/s here)
    assert "loop health" in trip, trip
    stop = cfg["/**"]["ros__parameters"]["limits"]["stop"]
    pert = cfg["stage_simulator"]["ros__parameters"]["perturbation"]
    f1 = abs(pert["coarse"]["step"]["amplitude"]) + abs(pert["coarse"]["sine"]["amplitude"])
    f2 = abs(pert["fine"]["step"]["amplitude"]) + abs(pert["fine"]["sine"]["amplitude"])
    bound = f1 / stop["coarse_kp"] + f2 / stop["fine_kp"] + 0.01 * abs(target - start)
    assert np.max(dev) < bound, (np.max(dev), bound, trip)


def _stage_trip(bag: Path) -> str | None:
    """The stage's latched e-stop reason on the bag's /diagnostics (None: it never tripped)."""
    from fixtures.bags import node_values

    return next((v for v in node_values(bag, "stage_simulator", "estop") if v), None)
