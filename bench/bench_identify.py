"""Benchmark: ``dualstage identify --run`` wall time (target < 60 s) and the offline fit time,
worst of ``--runs``; accuracy against the issue-11 true plant.

    ip netns exec <ns> .venv/bin/python bench/bench_identify.py --runs 3
    ip netns exec <ns> .venv/bin/python bench/bench_identify.py --runs 3 --mode realtime

Prints one line per run (wall [s], a and b of each stage against the truth, whether every 95 %
interval holds it, the measured delay, the loop's late ticks) and a summary: worst wall, ratio to
the 60 s target, worst offline fit [s]. ``--mode realtime``: the stage on its wall-clock timer
(``--layout`` as ``dualstage identify``; default stage+excitation composed).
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
KV = 0.05  # viscous friction of the perturbation set: the identifiable pole is a + b k_v
TARGET_S = 60.0


def _check(res: dict[str, object]) -> tuple[str, bool]:
    parts, ok = [], True
    for s, (a, b) in TRUE.items():
        st = res[s]
        assert isinstance(st, dict)
        a_eff = a + b * KV
        inside = st["a_ci95"][0] <= a_eff <= st["a_ci95"][1] and (
            st["b_ci95"][0] <= b <= st["b_ci95"][1]
        )
        b_err = st["b"] / b - 1.0
        ok = ok and inside and abs(b_err) < 0.05
        parts.append(
            f"{s} a {st['a']:.3f} [{st['a_ci95'][0]:.3f}, {st['a_ci95'][1]:.3f}] (a+b kv "
            f"{a_eff:.3f}; vs a {100 * (st['a'] / a - 1.0):+.1f} %), b {st['b']:.4f} "
            f"[{st['b_ci95'][0]:.4f}, {st['b_ci95'][1]:.4f}] ({100 * b_err:+.2f} %), "
            f"CIs hold truth: {'yes' if inside else 'NO'}"
        )
    coarse = res["coarse"]
    assert isinstance(coarse, dict)
    ok = ok and abs(coarse["a"] / 3.0 - 1.0) < 0.15
    return "; ".join(parts), ok


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--domain-id", type=int, default=89)
    ap.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    ap.add_argument("--layout", choices=("separate", "stage+excitation"), default=None)
    ap.add_argument("--rt-priority", type=int, default=0, help="SCHED_FIFO priority of the nodes")
    ap.add_argument("--no-offline", action="store_true", help="skip the offline simulate+fit")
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
    walls, fits, all_ok = [], [], True
    with tempfile.TemporaryDirectory(prefix="bench-identify-") as tmp:
        config = Path(tmp) / "c.yaml"
        config.write_text(dump_yaml(dataclasses.replace(cfg, plant=plant)))
        for i in range(args.runs):
            if not args.no_offline:
                t0 = time.monotonic()
                exc = ExcitationConfig(seed=i + 1, horizon_periods=1)
                run = simulate_excitation(plant, DualStageModel(), exc, 5000)
                identify_run(run)
                fits.append(time.monotonic() - t0)
            out = Path(tmp) / f"r{i}"
            extra = ["--layout", args.layout] if args.layout else []
            extra += ["--rt-priority", str(args.rt_priority)]
            t0 = time.monotonic()
            proc = subprocess.run(
                [sys.executable, "-m", "dualstage_ros.cli", "identify", "--run", "--json",
                 "--config", str(config), "--out", str(out), "--seed", str(i + 1),
                 "--mode", args.mode, *extra, "--domain-id", str(args.domain_id)],
                capture_output=True, text=True, timeout=600,
            )  # fmt: skip
            walls.append(time.monotonic() - t0)
            if proc.returncode != 0:
                print(f"run {i}: FAILED (exit {proc.returncode})\n{proc.stderr}", flush=True)
                all_ok = False
                continue
            res = json.loads(proc.stdout)
            text, ok = _check(res)
            all_ok = all_ok and ok
            st, loop = res["delay_stats_periods"], res.get("loop", {})
            print(
                f"run {i}: wall {walls[-1]:.1f} s (experiment {res['experiment_wall_s']:.1f} s); "
                f"{text}; delay {res['delay_periods']} periods (median {st.get('median')}, p95 "
                f"{st.get('p95')}, max {st.get('max')}); ticks {loop.get('ticks')}, overruns "
                f"{loop.get('overruns')}, misses {loop.get('deadline_misses')}",
                flush=True,
            )
    worst = max(walls)
    fit_s = f"; worst offline fit {max(fits):.1f} s" if fits else ""
    print(
        f"{args.mode}: worst identify --run wall {worst:.1f} s, ratio to the {TARGET_S:g} s "
        f"target {worst / TARGET_S:.2f}{fit_s}; every run within the targets: "
        f"{'yes' if all_ok else 'NO'}"
    )
    return 0 if worst < TARGET_S and all_ok else 1


if __name__ == "__main__":
    sys.exit(main())
