"""``dualstage simulate``: the offline closed loop (no ROS), metrics table / JSON, plots, paper.

Examples::

    dualstage simulate                       # the paper's 5 mm move, metrics table
    dualstage simulate --json --no-observer  # one JSON object (Metrics.to_dict keys)
    dualstage simulate --plot out/           # PNG figures of the run
    dualstage simulate --paper out/paper     # Figs 3-6 of the paper + metrics table
    dualstage simulate --sweep               # robustness batch: median / worst case
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

__all__ = ["apply_flags", "format_table", "register", "run"]


def register(subparsers: Any) -> None:
    """Add the ``simulate`` parser (called by ``dualstage_ros.cli``)."""
    p = subparsers.add_parser(
        "simulate",
        help="offline closed loop (no ROS): metrics, plots, paper figures",
        description="Simulate reference + PCSMC controller + dual-stage plant offline and print "
        "the metrics of the run (same keys as `dualstage run`).",
    )
    p.add_argument("--config", metavar="FILE", help="parameter YAML (default: the package's)")
    p.add_argument(
        "--target",
        metavar="METRES",
        type=float,
        action="append",
        help="target position [m] (repeat for a queue; default: the config's)",
    )
    p.add_argument("--no-observer", action="store_true", help="disable the perturbation observer")
    p.add_argument("--no-null-motion", action="store_true", help="disable the null-motion control")
    p.add_argument(
        "--coarse-only", action="store_true", help="baseline: coarse stage only, fine stage held"
    )
    p.add_argument(
        "--no-perturbation", action="store_true", help="ideal plant: no friction, no disturbances"
    )
    p.add_argument("--rate", metavar="HZ", type=float, help="override control_rate_hz")
    p.add_argument(
        "--delay-periods",
        metavar="N",
        type=int,
        help="stage delay model: the answer to sample k drives period k + N "
        "(override stage_simulator delay.periods)",
    )
    p.add_argument(
        "--late-ticks",
        metavar=("P", "N"),
        nargs=2,
        type=float,
        help="seeded late-tick model: each tick late with probability P, integrating N periods "
        "(override delay.late_tick_probability / delay.late_tick_periods)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object of the metrics")
    p.add_argument("--plot", metavar="DIR", help="write PNG figures of the run into DIR")
    p.add_argument(
        "--paper",
        metavar="DIR",
        help="write the paper's Figs 3-6 and a Markdown metrics table into DIR",
    )
    p.add_argument(
        "--sweep",
        action="store_true",
        help="robustness sweep over mismatched plants: median / worst-case table",
    )
    p.add_argument(
        "--sweep-size",
        metavar="N",
        type=int,
        default=64,
        help="plants in the sweep batch (default 64)",
    )
    p.set_defaults(func=run)


def apply_flags(cfg: Any, args: argparse.Namespace) -> Any:
    """The SimConfig ``cfg`` with the command-line switches applied (validated)."""
    from ..core.spec import replace_flat

    changes: dict[str, Any] = {}
    if args.no_observer:
        changes["observer.enabled"] = False
    if args.no_null_motion:
        changes["null_motion.enabled"] = False
    if args.coarse_only:
        changes["mode"] = "coarse_only"
    ctrl = replace_flat(cfg.controller, changes) if changes else cfg.controller
    plant = cfg.plant
    if args.no_perturbation:
        plant = replace_flat(plant, {"perturbation.enabled": False})
    traj = cfg.trajectory
    if args.target:
        traj = replace_flat(traj, {"targets_m": [float(x) for x in args.target]})
    rate = cfg.control_rate_hz if args.rate is None else float(args.rate)
    return dataclasses.replace(
        cfg,
        controller=ctrl,
        plant=plant,
        trajectory=traj,
        control_rate_hz=rate,
        delay=apply_delay_flags(cfg.delay, args),
    )


def apply_delay_flags(delay: Any, args: argparse.Namespace) -> Any:
    """The DelayConfig with ``--delay-periods`` / ``--late-ticks P N`` applied (validated)."""
    from ..core.errors import ConfigurationError
    from ..core.spec import replace_flat

    changes: dict[str, Any] = {}
    if getattr(args, "delay_periods", None) is not None:
        changes["periods"] = int(args.delay_periods)
    late = getattr(args, "late_ticks", None)
    if late is not None:
        n = late[1]
        if n != int(n):
            raise ConfigurationError(f"--late-ticks N = {n}: expected an integer of periods")
        changes["late_tick_probability"] = float(late[0])
        changes["late_tick_periods"] = int(n)
    return replace_flat(delay, changes) if changes else delay


_ROWS: tuple[tuple[str, str, float, str], ...] = (
    # key, label, scale, unit
    ("t_start_s", "move start", 1e3, "ms"),
    ("t_switch_s", "switching time", 1e3, "ms"),
    ("t_final_s", "reference end", 1e3, "ms"),
    ("alpha", "derating alpha", 1.0, ""),
    ("move_time_s", "move time", 1e3, "ms"),
    ("settle_time_s", "settle time (after ref end)", 1e3, "ms"),
    ("max_abs_error_m", "max |e| (run)", 1e6, "um"),
    ("rms_error_m", "RMS e (run)", 1e6, "um"),
    ("max_abs_error_during_m", "max |e| during move", 1e6, "um"),
    ("rms_error_during_m", "RMS e during move", 1e6, "um"),
    ("max_abs_error_after_m", "max |e| after move", 1e6, "um"),
    ("rms_error_after_m", "RMS e after move", 1e6, "um"),
    ("final_abs_error_m", "final |e|", 1e6, "um"),
    ("max_abs_fine_m", "max |y2| fine stroke", 1e6, "um"),
    ("saturation_fraction", "saturated samples", 100.0, "%"),
    ("control_effort", "effort sum int u^2 dt", 1.0, "s"),
    ("samples", "samples", 1.0, ""),
)
#: loop timing rows (``dualstage run`` / ``report``: from the bag), shown when present
_TIMING_ROWS: tuple[tuple[str, str, float, str], ...] = (
    ("deadline_misses", "deadline misses", 1.0, ""),
    ("deadline_miss_fraction", "deadline miss fraction", 100.0, "%"),
    ("overruns", "overruns (skipped periods)", 1.0, ""),
    ("latency_p50_ms", "latency p50", 1.0, "ms"),
    ("latency_p99_ms", "latency p99", 1.0, "ms"),
    ("latency_max_ms", "latency max", 1.0, "ms"),
)


def format_table(metrics: dict[str, Any], title: str = "") -> str:
    """Aligned text table of a ``Metrics.to_dict()``."""
    lines = [title] if title else []
    rows = _ROWS + (_TIMING_ROWS if "deadline_misses" in metrics else ())
    for key, label, scale, unit in rows:
        v = metrics.get(key)
        if v is None:
            text = "n/a" if key != "settle_time_s" else "not settled"
        elif key in ("samples", "deadline_misses", "overruns"):
            text = f"{int(v)}"
        else:
            text = f"{float(v) * scale:.4g}"
        lines.append(f"  {label:<30s} {text:>12s} {unit}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Entry point of ``dualstage simulate``."""
    from ..config import load_sim_config
    from ..core.metrics import compute_metrics
    from ..core.simulate import safety_report, simulate

    base = load_sim_config(args.config)
    cfg = apply_flags(base, args)
    if args.paper:
        from ..paper import write_paper

        written = write_paper(base, Path(args.paper))
        if not args.json:
            for path in written:
                print(f"wrote {path}")
    if args.sweep:
        from ..core.sweep import SweepConfig, format_sweep, run_sweep

        result = run_sweep(cfg, SweepConfig(size=args.sweep_size))
        if args.json:
            print(json.dumps(result.to_dict(), allow_nan=False))
        else:
            print(format_sweep(result))
        return 0
    data = simulate(cfg)
    metrics = compute_metrics(data, cfg.settle_tolerance_m).to_dict()
    metrics.update(safety_report(cfg, data))  # would the nodes' envelope have tripped?
    if args.plot:
        from ..plots import plot_run

        paths = plot_run(data, Path(args.plot), title=_title(cfg))
        if not args.json:
            for path in paths:
                print(f"wrote {path}")
    if args.json:
        print(json.dumps(metrics, allow_nan=False))
    else:
        print(format_table(metrics, _title(cfg)))
        print(_safety_lines(metrics))
    sys.stdout.flush()
    return 0


def _safety_lines(m: dict[str, Any]) -> str:
    """Reference limits and the safety verdict of the run, as text."""
    lines = []
    if "ref_peak_velocity_mps" in m:
        lines.append(
            f"  {'reference peak v / bound':<30s} {m['ref_peak_velocity_mps']:.4g} / "
            f"{m['ref_velocity_bound_mps']:.4g} m/s"
        )
        lines.append(
            f"  {'reference peak a / bound':<30s} {m['ref_peak_acceleration_mps2']:.4g} / "
            f"{m['ref_acceleration_bound_mps2']:.4g} m/s^2"
        )
    lines.append(
        f"  {'following error max / windows':<30s} {m['max_following_error_m'] * 1e6:.4g} um "
        f"(moving {m['following_error_moving_m'] * 1e6:g} um, rest "
        f"{m['following_error_rest_m'] * 1e6:g} um)"
    )
    if m.get("safety_trip"):
        lines.append(
            f"  SAFETY: the nodes would trip at t = {m['safety_trip_time_s']:.6f} s: "
            f"{m['safety_trip']}"
        )
    else:
        lines.append(f"  {'safety envelope':<30s} {'no trip':>12s}")
    return "\n".join(lines)


def _title(cfg: Any) -> str:
    c = cfg.controller
    parts = [
        "coarse-only" if c.mode == "coarse_only" else "dual-stage",
        "PO on" if c.observer.enabled else "PO off",
        "null motion on" if c.null_motion.enabled else "null motion off",
        "perturbed" if cfg.plant.perturbation.enabled else "ideal plant",
        f"{cfg.control_rate_hz:g} Hz",
    ]
    targets = ", ".join(f"{x * 1e3:g} mm" for x in cfg.trajectory.targets_m)
    return f"simulate: targets {targets} ({', '.join(parts)})"
