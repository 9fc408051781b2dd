"""Safety-envelope benchmark (no ROS): per-sample cost of the checks the nodes run, and the
margins of the default windows over the nominal errors of offline (= lockstep) runs.

Run:  .venv/bin/python bench/bench_limits.py [--json] [--repeat 5]

1. cost per sample [us] of ``TravelLimits.inside`` + ``check_speed`` (stage host, every sample),
   ``FollowingErrorMonitor.update`` (controller, every state), ``LoopHealthMonitor.update``
   (realtime tick) and ``stop_input`` (every period of a safe stop), best of ``--repeat``, next to
   the controller step (``PCSMCController.step``, ~3 us) they ride along with;
2. nominal errors of ``dualstage simulate`` runs (5 mm, 100 mm, 1 mm and back, 200 mm) at 5 kHz
   and 1 kHz against the default windows (``safety_verdict``): the margin = window / max error.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dualstage_ros.config import load_sim_config
from dualstage_ros.core.limits import (
    FollowingErrorMonitor,
    LoopHealthMonitor,
    StopConfig,
    TravelLimits,
    stop_input,
)
from dualstage_ros.core.simulate import safety_verdict, simulate
from dualstage_ros.core.spec import replace_flat

N = 20_000


def _best(fn: Callable[[], None], repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        best = min(best, time.process_time() - t0)
    return best / N * 1e6


def costs(repeat: int) -> dict[str, float]:
    travel = TravelLimits()
    fe = FollowingErrorMonitor()
    lh = LoopHealthMonitor()
    stop = StopConfig()

    def travel_loop() -> None:
        for k in range(N):
            y = 1e-6 * k
            travel.inside(y, 1e-7)
            travel.check_speed(1e-6, 2e-4)

    def fe_loop() -> None:
        for k in range(N):
            fe.update(k * 200_000, 1e-6, k % 2 == 0, 2e-6)

    def lh_loop() -> None:
        for k in range(N):
            lh.update(k % 50 == 0)

    def stop_loop() -> None:
        for _ in range(N):
            stop_input(stop, 0.01, 1e-4, 0.02)

    return {
        "travel_us": _best(travel_loop, repeat),
        "following_error_us": _best(fe_loop, repeat),
        "loop_health_us": _best(lh_loop, repeat),
        "stop_input_us": _best(stop_loop, repeat),
    }


def margins() -> list[dict[str, object]]:
    base = load_sim_config()
    fe = base.limits.following_error
    out = []
    for rate in (5000.0, 1000.0):
        for targets in ((0.005,), (0.1,), (0.001, 0.0), (0.1, -0.1)):
            traj = replace_flat(base.trajectory, {"targets_m": list(targets), "dwell_s": 0.2})
            cfg = dataclasses.replace(base, control_rate_hz=rate, trajectory=traj, tail_s=0.3)
            v = safety_verdict(cfg, simulate(cfg))
            out.append(
                {
                    "rate_hz": rate,
                    "targets_m": list(targets),
                    "max_error_um": v.max_following_error_m * 1e6,
                    "moving_window_margin": fe.moving_m / v.max_following_error_m,
                    "trip": v.trip or None,
                }
            )
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    res = {"costs": costs(args.repeat), "margins": margins()}
    if args.json:
        print(json.dumps(res))
        return 0
    print(f"per-sample cost [us] (process CPU, best of {args.repeat}):")
    for k, v in res["costs"].items():
        print(f"  {k:<22s} {v:7.3f}")
    print("nominal offline runs vs the default moving window (margin = window / max |e|):")
    for m in res["margins"]:
        print(
            f"  {m['rate_hz']:6.0f} Hz  targets {m['targets_m']!s:14s} max |e| "
            f"{m['max_error_um']:8.2f} um  margin {m['moving_window_margin']:8.1f}x  "
            f"trip: {m['trip'] or 'none'}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
