"""``dualstage report PATH [--out DIR] [--json]``: metrics and plots of a recorded run.

PATH is a bag directory or a single ``.mcap`` file with the contract topics (recorded by
``dualstage run``, by ``bag_recorder`` or by a standard ``ros2 bag record -s mcap``). Times are
relative to the move start (the ``move_start`` event); the loop's deadline misses, overruns and
latency percentiles (from the bag's publish times, ``core.metrics.loop_timing``) are added to
the metrics. The run is
extracted with :func:`dualstage_ros.bag.load_run`, the metrics computed by
:func:`dualstage_ros.core.metrics.compute_metrics` with the settling tolerance of the run
configuration stored in the bag (``dualstage_config``; else the default 1 um), exactly as
``dualstage run`` does for its own bag, so both print the same numbers.

Examples::

    dualstage report out/bag                 # metrics table
    dualstage report out/bag --json          # one JSON object (Metrics.to_dict keys)
    dualstage report run.mcap --out figs/    # + PNG plots
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

__all__ = ["bag_metrics", "register", "run"]


def register(subparsers: Any) -> None:
    """Add the ``report`` parser (called by ``dualstage_ros.cli``)."""
    p = subparsers.add_parser(
        "report",
        help="metrics and plots from a bag",
        description="Metrics (same keys as `dualstage simulate/run`) and PNG plots of the run "
        "recorded in a bag directory or .mcap file.",
    )
    p.add_argument("path", metavar="PATH", help="bag directory or .mcap file")
    p.add_argument("--out", metavar="DIR", help="write PNG plots of the run into DIR")
    p.add_argument("--json", action="store_true", help="print one JSON object of the metrics")
    p.add_argument(
        "--settle-tolerance",
        metavar="METRES",
        type=float,
        help="settling tolerance [m] (default: the bag's configuration, else 1e-6)",
    )
    p.set_defaults(func=run)


def _stored_config(path: Path) -> Any | None:
    """The SimConfig stored in the bag by the launcher, or None."""
    from ..bag import read_config_yaml
    from ..config import load_sim_config

    text = read_config_yaml(path)
    if not text:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        f = Path(tmp) / "config.yaml"
        f.write_text(text, encoding="utf-8")
        try:
            return load_sim_config(f)
        except Exception:  # a configuration of another version: fall back to the defaults
            return None


def bag_metrics(
    path: str | Path, settle_tolerance_m: float | None = None
) -> tuple[Any, dict[str, Any], Any | None]:
    """(RunData, ``Metrics.to_dict()``, stored SimConfig or None) of the bag at ``path``."""
    from ..bag import load_run
    from ..core.metrics import compute_metrics, loop_timing_metrics

    p = Path(path)
    data = load_run(p)
    cfg = _stored_config(p)
    tol = settle_tolerance_m
    if tol is None:
        tol = float(cfg.settle_tolerance_m) if cfg is not None else 1e-6
    metrics: dict[str, Any] = compute_metrics(data, tol).to_dict()
    metrics.update(loop_timing_metrics(data.info))
    if cfg is not None:  # the safety keys of `dualstage run` / `simulate` (core.simulate)
        from ..core.simulate import safety_report

        metrics.update(safety_report(cfg, data))
    return data, metrics, cfg


def run(args: argparse.Namespace) -> int:
    """Entry point of ``dualstage report``."""
    from .simulate import format_table

    path = Path(args.path)
    data, metrics, _cfg = bag_metrics(path, args.settle_tolerance)
    if args.out:
        from ..plots import plot_run

        paths = plot_run(data, Path(args.out), title=f"dualstage report: {path.name}")
        if not args.json:
            for p in paths:
                print(f"wrote {p}")
    if args.json:
        print(json.dumps(metrics, allow_nan=False))
    else:
        print(format_table(metrics, f"report of {path}"))
    sys.stdout.flush()
    return 0
