"""``dualstage identify --run --mode realtime`` over real DDS: the stage node on its wall-clock
timer (as a hardware driver runs) with the excitation node composed beside it (the default
realtime layout, ``stage+excitation``) and the recorder in its own process.

The config's 5 kHz is beyond what the layout holds (core.layouts): the experiment runs at 1 kHz.
The loop has late ticks (a tick that integrates several periods publishes one sample); the
excitation arms first (0.2 s on time), plans each command's next 10 ms (the fine doublets
exactly) and the fit uses the input the stage reports it applied in each period
(``joint_states.effort`` and the commands' horizons), on the period grid with the missing samples
left out. SCHED_FIFO (``--rt-priority``): without it the shared 2-core machine under the suite's
own load trips the stage's loop-health monitor (measured: 54 % overrun periods at load 5).

True plant as in test_dds_identify.py (issue 11): coarse a = 3.0 1/s, b = 8.744 m/s^2, fine
a = 2.0 1/s, b = 49.16 m/s^2, perturbation set on, 10 nm encoder; the identifiable pole is
a + b k_v (k_v = 0.05 s/m viscous friction). Every 95 % interval must hold the truth but the fine
stage's pole and Coulomb level, which the encoder's quantization couples (friction read as
damping or back): one experiment repeats one quantization realization run after run. Measured:
the inputs of a realtime run replayed through the plant give 4.4575 1/s with an ideal encoder;
with the 10 nm encoder over 8 offsets of its grid the estimates scatter about the truth with
sd 0.44 half-widths (the intervals honest, conservative), but at the grid of the run (the stage
starts at 0) at +0.7, and ten realtime runs of seed 2 here at +0.3 to +1.3 half-widths. Those
two are held to 1.5 of their half-widths (3.4 sd of that scatter) and their interval to +-3 %
(measured +-0.7-1.2 %): the old bias (11.0 [4.96, 17.1]) fails both. The containment of every
interval over many records is asserted offline (test_core_identify.py: the realtime loop model).
Own ROS domain 94, localhost-only discovery (the launcher sets it up).
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

DUALSTAGE = Path(sys.executable).parent / "dualstage"
DOMAIN = 94
TRUE = {"coarse": (3.0, 8.744), "fine": (2.0, 49.16)}
KV = 0.05

pytestmark = pytest.mark.timeout(150)


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("ROS_", "AMENT_", "RMW_"))}
    env.pop("PYTHONPATH", None)
    return env


def test_identify_run_realtime_recovers_the_plant(tmp_path: Path) -> None:
    from dualstage_ros.config import dump_yaml, load_sim_config
    from dualstage_ros.core.model import StageModel
    from dualstage_ros.core.plant import EncoderConfig

    cfg = load_sim_config()
    plant = dataclasses.replace(
        cfg.plant,
        coarse=StageModel(*TRUE["coarse"]),
        fine=StageModel(*TRUE["fine"]),
        encoder=EncoderConfig(resolution_m=1e-8),
    )
    config = tmp_path / "true_plant.yaml"
    config.write_text(dump_yaml(dataclasses.replace(cfg, plant=plant)))
    out = tmp_path / "id"
    proc = subprocess.run(
        [str(DUALSTAGE), "identify", "--run", "--mode", "realtime", "--config", str(config),
         "--rt-priority", "50", "--out", str(out), "--json", "--domain-id", str(DOMAIN),
         "--seed", "2", "--timeout", "90"],
        capture_output=True, text=True, timeout=140, env=_env(), cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    result = json.loads(proc.stdout)
    assert result["fit_inputs"] == "applied"
    assert result["control_rate_hz"] == pytest.approx(1000.0)  # what the layout holds
    for stage, (_a, b) in TRUE.items():
        st = result[stage]
        # targets of issue 11: b within 5 %, its 95 % interval holding the truth
        assert abs(st["b"] / b - 1.0) < 0.05, (stage, st)
        lo, hi = st["b_ci95"]
        assert lo <= b <= hi, (stage, st)
        assert st["fit_ratio"] < 0.05, (stage, st)  # the model explains the motion
    coarse, fine = result["coarse"], result["fine"]
    lo, hi = coarse["a_ci95"]
    assert lo <= 3.0 + 8.744 * KV <= hi, coarse
    assert abs(coarse["a"] / 3.0 - 1.0) < 0.15
    for par, truth in (("a", 2.0 + 49.16 * KV), ("coulomb", 0.02)):
        lo, hi = fine[f"{par}_ci95"]
        half = 0.5 * (hi - lo)
        assert half < 0.03 * truth, (par, fine)  # pinned
        assert abs(fine[par] - truth) <= 1.5 * half, (par, fine)  # module doc
    # the loop's delay, measured per period: composed, the answer drives its own period
    stats = result["delay_stats_periods"]
    assert result["delay_periods"] == 0 and stats["max"] >= stats["p95"] >= stats["median"] == 0
    assert stats["periods_known_fraction"] > 0.9
    assert result["loop"]["ticks"] > 0
    assert json.loads((out / "identify.json").read_text()) == result
