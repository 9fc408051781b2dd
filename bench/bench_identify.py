"""Benchmark: ``dualstage identify --run`` wall time in lockstep (target < 60 s) and the offline
fit time, worst of ``--runs``; accuracy against the issue-11 true plant.

    ip netns exec <ns> .venv/bin/python bench/bench_identify.py --runs 3

Prints one line per run and a summary: wall [s], ratio to the 60 s target, fit [s], errors of b.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TRUE = {"coarse": (3.0, 8.744), "fine": (2.0, 49.16)}
TARGET_S = 60.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--domain-id", type=int, default=89)
    args = ap.parse_args()
    from dualstage_ros.config import dump_yaml, load_sim_config
    from dualstage_ros.core.excitation import ExcitationConfig, simulate_excitation
    from dualstage_ros.core.identify import identify_run
    from dualstage_ros.core.model import DualStageModel, StageModel
    from dualstage_ros.core.plant import EncoderConfig

    cfg = load_sim_config()
    plant = dataclasses.replace(
        cfg.plant,
        coarse=StageModel(*TRUE["coarse"]),
        fine=StageModel(*TRUE["fine"]),
        encoder=EncoderConfig(resolution_m=1e-8),
    )
    walls, fits = [], []
    with tempfile.TemporaryDirectory(prefix="bench-identify-") as tmp:
        config = Path(tmp) / "c.yaml"
        config.write_text(dump_yaml(dataclasses.replace(cfg, plant=plant)))
        for i in range(args.runs):
            t0 = time.monotonic()
            run = simulate_excitation(plant, DualStageModel(), ExcitationConfig(seed=i + 1), 5000)
            identify_run(run)
            fits.append(time.monotonic() - t0)
            out = Path(tmp) / f"r{i}"
            t0 = time.monotonic()
            proc = subprocess.run(
                [sys.executable, "-m", "dualstage_ros.cli", "identify", "--run", "--json",
                 "--config", str(config), "--out", str(out), "--seed", str(i + 1),
                 "--domain-id", str(args.domain_id)],
                capture_output=True, text=True, timeout=600,
            )  # fmt: skip
            walls.append(time.monotonic() - t0)
            if proc.returncode != 0:
                print(proc.stderr, file=sys.stderr)
                return 1
            res = json.loads(proc.stdout)
            errs = {s: res[s]["b"] / TRUE[s][1] - 1.0 for s in TRUE}
            print(
                f"run {i}: identify --run wall {walls[-1]:.1f} s (experiment "
                f"{res['experiment_wall_s']:.1f} s), offline simulate+fit {fits[-1]:.1f} s, "
                f"b error coarse {100 * errs['coarse']:+.2f} %, fine {100 * errs['fine']:+.2f} %",
                flush=True,
            )
    worst = max(walls)
    print(
        f"worst identify --run wall {worst:.1f} s, ratio to the {TARGET_S:g} s target "
        f"{worst / TARGET_S:.2f}; worst offline fit {max(fits):.1f} s"
    )
    return 0 if worst < TARGET_S else 1


if __name__ == "__main__":
    sys.exit(main())
