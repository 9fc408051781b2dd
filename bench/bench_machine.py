"""Machine floor: how well can *any* wall-clock loop keep time on this machine?

Run:  .venv/bin/python bench/bench_machine.py [--seconds 20] [--rounds 3] [--rates 500 1000]
                                             [--rt-priority 50] [--json]

The package's realtime figures (deadline misses, overruns: bench_tracking.py, bench_soak.py) are
bounded below by the machine itself: on a virtual machine whose vCPUs the host takes away for
milliseconds, no loop can answer every period. This script measures that floor with no ROS, no
DDS and no package code, so a loop figure can be read against it (ratios side by side):

1. ``spin``: a tight loop reading ``time.perf_counter`` for ``--seconds``; every gap between two
   reads longer than 0.2 ms is time the process did not have the CPU. Printed: the fraction of
   the time lost, gaps per second longer than 0.5 / 1 / 2 ms, the longest gap.
2. ``timer R``: a periodic loop at R Hz on absolute deadlines (``t0 + k / R``, what the stage
   node's timer does), sleeping until each; the lateness of every wake-up. Printed: p50 / p99 /
   max lateness and the fraction of periods woken more than half a period late (a loop whose
   round trip takes half a period then misses that deadline) and more than a whole period late
   (that period is skipped: an overrun).

Each figure is the worst over ``--rounds`` rounds. ``--rt-priority N`` repeats the timer loops
under SCHED_FIFO N (as ``dualstage run --rt-priority N``) where permitted.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from typing import Any


def spin(seconds: float) -> dict[str, float]:
    """Gaps in a tight perf_counter loop (time without the CPU)."""
    now = time.perf_counter
    t_end = now() + seconds
    last = now()
    gaps: list[float] = []
    while True:
        t = now()
        g = t - last
        if g > 2e-4:
            gaps.append(g)
        last = t
        if t > t_end:
            break
    lost = sum(gaps)
    return {
        "lost_fraction": lost / seconds,
        "gaps_over_0.5ms_per_s": sum(g > 5e-4 for g in gaps) / seconds,
        "gaps_over_1ms_per_s": sum(g > 1e-3 for g in gaps) / seconds,
        "gaps_over_2ms_per_s": sum(g > 2e-3 for g in gaps) / seconds,
        "max_gap_ms": max(gaps, default=0.0) * 1e3,
    }


def timer(rate_hz: float, seconds: float) -> dict[str, float]:
    """Lateness of a periodic absolute-deadline sleep loop at ``rate_hz``."""
    period = 1.0 / rate_hz
    n = int(seconds * rate_hz)
    late: list[float] = []
    now = time.monotonic
    t0 = now()
    for k in range(1, n + 1):
        deadline = t0 + k * period
        d = deadline - now()
        if d > 0.0:
            time.sleep(d)
        late.append(now() - deadline)
    late.sort()
    return {
        "periods": float(n),
        "late_p50_ms": late[n // 2] * 1e3,
        "late_p99_ms": late[int(n * 0.99)] * 1e3,
        "late_max_ms": late[-1] * 1e3,
        "late_over_half_period": sum(x > 0.5 * period for x in late) / n,
        "late_over_period": sum(x > period for x in late) / n,
    }


def _worst(runs: list[dict[str, float]]) -> dict[str, float]:
    """Worst of the rounds, figure by figure (a lower loss or lateness is never worse)."""
    return {k: max(r[k] for r in runs) for k in runs[0]}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=20.0, help="seconds per measurement")
    p.add_argument("--rounds", type=int, default=3, help="rounds (worst is printed)")
    p.add_argument("--rates", type=float, nargs="+", default=[500.0, 1000.0])
    p.add_argument("--rt-priority", type=int, default=0, help="also under SCHED_FIFO N")
    p.add_argument("--json", action="store_true", help="one JSON object instead of the table")
    a = p.parse_args(argv)
    if not 0.1 <= a.seconds <= 600.0:
        p.error(f"--seconds = {a.seconds}: expected a value in [0.1, 600] s")
    if not 1 <= a.rounds <= 100:
        p.error(f"--rounds = {a.rounds}: expected an integer in [1, 100]")
    if any(not 1.0 <= r <= 20000.0 for r in a.rates):
        p.error(f"--rates = {a.rates}: expected values in [1, 20000] Hz")
    info: dict[str, Any] = {
        "nproc": os.cpu_count(),
        "python": platform.python_version(),
        "kernel": platform.release(),
        "loadavg_start": os.getloadavg(),
    }
    out: dict[str, Any] = {"machine": info}
    out["spin"] = _worst([spin(a.seconds) for _ in range(a.rounds)])
    policies = [("normal", 0)]
    if a.rt_priority > 0:
        policies.append((f"SCHED_FIFO {a.rt_priority}", a.rt_priority))
    rows = []
    for name, prio in policies:
        if prio:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
            except (PermissionError, OSError) as exc:
                rows.append({"policy": name, "error": str(exc)})
                continue
        for rate in a.rates:
            rows.append(
                {
                    "policy": name,
                    "rate_hz": rate,
                    **_worst([timer(rate, a.seconds) for _ in range(a.rounds)]),
                }
            )
        if prio:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    out["timer"] = rows
    info["loadavg_end"] = os.getloadavg()
    if a.json:
        print(json.dumps(out))
        return 0
    s = out["spin"]
    print(f"machine: {info}")
    print(
        f"spin ({a.seconds:g} s, worst of {a.rounds}): CPU lost {100 * s['lost_fraction']:.2f} % "
        f"of the time; gaps > 0.5 / 1 / 2 ms: {s['gaps_over_0.5ms_per_s']:.1f} / "
        f"{s['gaps_over_1ms_per_s']:.1f} / {s['gaps_over_2ms_per_s']:.1f} per s; longest "
        f"{s['max_gap_ms']:.2f} ms"
    )
    print()
    print("| policy | rate | late p50 / p99 / max [ms] | > 1/2 period late | > 1 period late |")
    print("|---|---|---|---|---|")
    for r in rows:
        if "error" in r:
            print(f"| {r['policy']} | - | not permitted: {r['error']} | | |")
            continue
        print(
            f"| {r['policy']} | {r['rate_hz']:g} Hz | {r['late_p50_ms']:.3f} / "
            f"{r['late_p99_ms']:.3f} / {r['late_max_ms']:.2f} | "
            f"{100 * r['late_over_half_period']:.3f} % | {100 * r['late_over_period']:.3f} % |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
