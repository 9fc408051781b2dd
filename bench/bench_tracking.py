"""Tracking benchmark of the timer loop: max and RMS |e| per layout and rate, worst of N runs,
side by side with the lockstep twin of the same configuration (issue 8).

Run (one command; about 15 min with the defaults on a 2-core machine, ~5 min with --runs 3)::

    .venv/bin/python bench/bench_tracking.py [--runs 10] [--rates 500 1000]
        [--layouts all stage+controller separate] [--soak-s 60] [--json]

For each rate and layout: ``--runs`` realtime runs of ``dualstage run --mode realtime --rate R
--layout L`` (the package's realtime configuration for the rate: ``realtime_1khz.yaml`` at 1 kHz,
``realtime_500hz.yaml`` at 500 Hz; 5 mm move), each recorded and reported from its bag (times
from the move start, the loop's deadline misses and overruns over the move). Lockstep: the
offline loop of the same configuration (``core.simulate``, which the ROS lockstep run equals to
1e-9 m, test/test_dds_run.py), computed in the same run. Figures: worst-of-N max |e| and the
RMS e of that run, their ratios to lockstep, the worst max |y2| against the fine stroke (a run
on the stop is flagged), deadline misses / overruns (worst run), arming time-outs.

Then ``--soak-s`` seconds (default 60; 0 = skip) of realtime at rest and moving (the moves of the
configuration, then rest) at 500 Hz in three processes and at 1 kHz in the recommended layout
(stage+controller): the stage's deadline-miss fraction over the whole run (``stats.json``).

Targets (issue 8): composed realtime 1 kHz max |e| <= 1.3 x lockstep and <= 10 um; three
processes at 500 Hz <= 2 x lockstep; no run on a fine stop; deadline misses < 0.1 % at 500 Hz
(separate) and 1 kHz (recommended layout) over 60 s. The machine state (load average, CPU) is
printed with the figures: on a shared machine, say so.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

DUALSTAGE = Path(sys.executable).parent / "dualstage"


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("ROS_", "AMENT_", "RMW_"))}
    env.pop("PYTHONPATH", None)
    return env


def _dualstage_run(
    out: Path, *args: str, timeout_s: float = 300.0
) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(DUALSTAGE), "run", "--mode", "realtime", "--quiet", "--out", str(out), *args],
        capture_output=True, text=True, timeout=timeout_s, env=_env(), cwd=str(out.parent),
    )  # fmt: skip


def _lockstep(rate: float) -> dict[str, float]:
    from dualstage_ros.config import default_config_path, load_sim_config
    from dualstage_ros.core.layouts import recommended_config
    from dualstage_ros.core.metrics import compute_metrics
    from dualstage_ros.core.simulate import simulate

    cfg = load_sim_config(default_config_path(recommended_config(rate)))
    m = compute_metrics(simulate(cfg), cfg.settle_tolerance_m).to_dict()
    return {
        "max_abs_error_m": m["max_abs_error_m"],
        "rms_error_m": m["rms_error_m"],
        "max_abs_fine_m": m["max_abs_fine_m"],
        "fine_stroke_m": float(cfg.plant.fine_stroke_m),
    }


def _one(tmp: Path, rate: float, layout: str, i: int) -> dict[str, Any]:
    out = tmp / f"{layout.replace('+', '_')}_{rate:g}_{i}"
    proc = _dualstage_run(out, "--rate", f"{rate:g}", "--layout", layout, "--json", "--allow-rate")
    if proc.returncode != 0:
        return {"error": (proc.stderr or proc.stdout)[-400:]}
    m = json.loads(proc.stdout)
    logs = "".join(f.read_text(errors="replace") for f in (out / "logs").glob("*.log"))
    m["armed"] = "not armed" not in logs
    return m


def bench_layout(
    tmp: Path, rate: float, layout: str, runs: int, ls: dict[str, float]
) -> dict[str, Any]:
    results = [_one(tmp, rate, layout, i) for i in range(runs)]
    ok = [r for r in results if "error" not in r]
    errors = [r["error"] for r in results if "error" in r]
    if not ok:
        return {"rate_hz": rate, "layout": layout, "runs": 0, "errors": errors}
    worst = max(ok, key=lambda r: r["max_abs_error_m"])
    stroke = ls["fine_stroke_m"]
    return {
        "rate_hz": rate,
        "layout": layout,
        "runs": len(ok),
        "errors": errors,
        "max_abs_error_um": worst["max_abs_error_m"] * 1e6,
        "rms_error_um": worst["rms_error_m"] * 1e6,
        "median_max_abs_error_um": float(sorted(r["max_abs_error_m"] for r in ok)[len(ok) // 2])
        * 1e6,
        "ratio_max": worst["max_abs_error_m"] / ls["max_abs_error_m"],
        "ratio_rms": worst["rms_error_m"] / ls["rms_error_m"],
        "max_abs_fine_um": max(r["max_abs_fine_m"] for r in ok) * 1e6,
        "on_stop_runs": sum(1 for r in ok if r["max_abs_fine_m"] >= 0.999 * stroke),
        "deadline_misses_worst": max(int(r.get("deadline_misses") or 0) for r in ok),
        "overruns_worst": max(int(r.get("overruns") or 0) for r in ok),
        "ticks": int(worst.get("ticks") or 0),
        "arm_timeouts": sum(1 for r in ok if not r["armed"]),
    }


def soak(tmp: Path, rate: float, layout: str, seconds: float) -> dict[str, Any]:
    out = tmp / f"soak_{layout.replace('+', '_')}_{rate:g}"
    proc = _dualstage_run(
        out, "--rate", f"{rate:g}", "--layout", layout, "--duration", f"{seconds:g}", "--no-bag",
        timeout_s=seconds + 240.0,
    )  # fmt: skip
    if proc.returncode != 0:
        return {"rate_hz": rate, "layout": layout, "error": (proc.stderr or proc.stdout)[-400:]}
    stats = json.loads((out / "stats.json").read_text())
    return {
        "rate_hz": rate,
        "layout": layout,
        "seconds": seconds,
        "ticks": (stats.get("stage_summary") or {}).get("ticks"),
        "deadline_misses": stats.get("deadline_misses"),
        "deadline_miss_fraction": stats.get("deadline_miss_fraction"),
        "overruns": stats.get("overruns"),
        "latency_p99_ms": stats.get("latency_p99_ms"),
    }


def machine() -> dict[str, Any]:
    info: dict[str, Any] = {
        "nproc": os.cpu_count(),
        "python": platform.python_version(),
        "kernel": platform.release(),
        "loadavg_start": os.getloadavg(),
    }
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                info["cpu"] = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return info


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=10, help="realtime runs per layout and rate")
    p.add_argument("--rates", type=float, nargs="+", default=[500.0, 1000.0])
    p.add_argument(
        "--layouts", nargs="+", default=["all", "stage+controller", "separate"],
        choices=["all", "stage+controller", "separate"],
    )  # fmt: skip
    p.add_argument("--soak-s", type=float, default=60.0, help="soak seconds (0 = skip)")
    p.add_argument("--json", action="store_true")
    a = p.parse_args(argv)
    t_start = time.monotonic()
    info = machine()
    rows: list[dict[str, Any]] = []
    lock: dict[float, dict[str, float]] = {}
    with tempfile.TemporaryDirectory(prefix="bench_tracking_") as tmpdir:
        tmp = Path(tmpdir)
        for rate in a.rates:
            lock[rate] = _lockstep(rate)
            for layout in a.layouts:
                row = bench_layout(tmp, rate, layout, a.runs, lock[rate])
                row["lockstep_max_abs_error_um"] = lock[rate]["max_abs_error_m"] * 1e6
                row["lockstep_rms_error_um"] = lock[rate]["rms_error_m"] * 1e6
                rows.append(row)
                if not a.json:
                    print(_row_text(row), flush=True)
        soaks = []
        if a.soak_s > 0:
            for rate, layout in ((500.0, "separate"), (1000.0, "stage+controller")):
                soaks.append(soak(tmp, rate, layout, a.soak_s))
                if not a.json:
                    print(_soak_text(soaks[-1]), flush=True)
    info["loadavg_end"] = os.getloadavg()
    info["wall_s"] = time.monotonic() - t_start
    if a.json:
        print(json.dumps({"machine": info, "tracking": rows, "soak": soaks}))
    else:
        print(f"machine: {info}")
    return 0


def _row_text(r: dict[str, Any]) -> str:
    if not r.get("runs"):
        return f"{r['rate_hz']:6g} Hz {r['layout']:<17s} no successful run: {r.get('errors')}"
    return (
        f"{r['rate_hz']:6g} Hz {r['layout']:<17s} worst of {r['runs']:2d}: max|e| "
        f"{r['max_abs_error_um']:8.2f} um (lockstep {r['lockstep_max_abs_error_um']:.2f}, x"
        f"{r['ratio_max']:.2f}; median {r['median_max_abs_error_um']:.2f}), RMS "
        f"{r['rms_error_um']:7.2f} um (x{r['ratio_rms']:.2f}), max|y2| "
        f"{r['max_abs_fine_um']:.0f} um, on stop {r['on_stop_runs']}, misses "
        f"{r['deadline_misses_worst']}/{r['ticks']}, overruns {r['overruns_worst']}, arm "
        f"time-outs {r['arm_timeouts']}, failed runs {len(r['errors'])}"
    )


def _soak_text(s: dict[str, Any]) -> str:
    if "error" in s:
        return f"soak {s['rate_hz']:g} Hz {s['layout']}: failed: {s['error']}"
    frac = s.get("deadline_miss_fraction")
    return (
        f"soak {s['rate_hz']:g} Hz {s['layout']:<17s} {s['seconds']:g} s: deadline misses "
        f"{s['deadline_misses']} ({100 * frac if frac is not None else float('nan'):.3f} %), "
        f"overruns {s['overruns']}, latency p99 {s['latency_p99_ms']} ms"
    )


if __name__ == "__main__":
    sys.exit(main())
