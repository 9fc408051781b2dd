"""``dualstage identify``: the stages' models from an excitation run or from any recorded bag.

Examples::

    dualstage identify --run                      # excite the simulated stage (lockstep), fit
    dualstage identify --run --config hw.yaml --mode realtime --out /tmp/id   # a driver
    dualstage identify runs/20260101-120000/bag   # fit a recorded bag (a run's, ros2 bag record)
    dualstage identify BAG --json                 # {"coarse": {"a", "a_ci95", "b", ...}, ...}

``--run`` starts the stage node of the configuration (``stage_simulator`` with its driver), the
``excitation`` node (coarse staircase with the fine held, then the fine with the coarse held;
bounded amplitudes and input, abort on leaving a window) and the bag recorder with the
launcher's machinery (``dualstage run``: isolated domain, lifecycle, logs), then fits the bag.
The fit (:mod:`dualstage_ros.core.identify`) reports a, b, Coulomb friction and offset of each
stage with 95 % intervals, the residual and the measured state -> command delay; it writes
``identify.json`` and ``identify_fit.png`` (measured vs model response) to ``--out``. A bag that
does not excite a stage enough is refused with the reason (exit status 2).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

from ..core.errors import ConfigurationError, DualStageError, InputError

__all__ = ["register", "run"]

EXCITATION = "excitation"
LAYOUTS = ("separate", "stage+excitation")


def register(subparsers: Any) -> None:
    """Add the ``identify`` parser (called by ``dualstage_ros.cli``)."""
    p = subparsers.add_parser(
        "identify",
        help="identify a, b (with 95 % intervals), friction and delay of both stages",
        description="Fit y'' + a y' = b (u + psi) per stage (Coulomb friction, offset, exact ZOH) "
        "to a recorded bag, or run a safe excitation experiment first (--run).",
    )
    p.add_argument("bag", nargs="?", help="bag directory or .mcap to fit (omit with --run)")
    p.add_argument("--run", action="store_true", help="run the excitation experiment, then fit")
    p.add_argument("--config", metavar="FILE", help="parameter YAML (default: the package's)")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    p.add_argument(
        "--layout",
        choices=LAYOUTS,
        help="processes: separate (stage, excitation, recorder) or stage+excitation (composed: "
        "the excitation answers each sample before the stage's next tick); default: separate in "
        "lockstep, stage+excitation in realtime",
    )
    p.add_argument(
        "--rate",
        metavar="HZ",
        type=float,
        help="control rate of the experiment (default: the config's; realtime: at most the rate "
        "the layout holds, core.layouts: 1 kHz composed, 500 Hz separate)",
    )
    p.add_argument("--out", metavar="DIR", help="output directory (default runs/identify-<time>)")
    p.add_argument(
        "--rt-priority",
        metavar="N",
        type=int,
        default=0,
        help="SCHED_FIFO priority of the nodes (realtime; 0 = normal scheduling, as dualstage run)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object (SI units)")
    p.add_argument("--domain-id", metavar="N", type=int, help="ROS_DOMAIN_ID (default: free)")
    p.add_argument("--timeout", metavar="S", type=float, default=0.0, help="wall limit [s]")
    p.add_argument(
        "--max-delay", metavar="N", type=int, default=3, help="largest delay tried [periods]"
    )
    p.add_argument(
        "--coarse-amplitude",
        metavar="M",
        type=float,
        help="half-range of the coarse staircase [m] (default 3e-3)",
    )
    p.add_argument(
        "--fine-fraction",
        metavar="F",
        type=float,
        help="half-range of the fine staircase as a fraction of the stroke (default 0.3)",
    )
    p.add_argument("--seed", metavar="N", type=int, help="seed of the staircase (default 1)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=run)


def excitation_config(cfg: Any, args: argparse.Namespace) -> Any:
    """The experiment of ``--run``: defaults, the stage's stroke, the options."""
    from ..core.excitation import ExcitationConfig

    # hold bandwidths within the rate: fine W dt <= 0.2 rad/sample (250 rad/s at 5 kHz, 200 at
    # 1 kHz: the fine stage must be held against its disturbances), coarse <= 0.05
    rate = float(cfg.control_rate_hz)
    changes: dict[str, Any] = {
        "fine_stroke_m": float(cfg.plant.fine_stroke_m),
        "fine_bandwidth_rad_s": min(250.0, 0.2 * rate),
        "coarse_bandwidth_rad_s": min(20.0, 0.05 * rate),
    }
    if args.mode == "realtime":
        # each command plans the next 10 ms; the experiment starts once the loop has sampled
        # on time (gaps within half the horizon) for 0.2 s
        h = min(500, max(5, round(0.01 * rate)))
        changes.update(horizon_periods=h, arm_s=0.2, arm_max_gap_periods=max(1, h // 2))
    else:
        changes["horizon_periods"] = 1
    if args.coarse_amplitude is not None:
        changes["coarse_amplitude_m"] = float(args.coarse_amplitude)
    if args.fine_fraction is not None:
        changes["fine_stroke_fraction"] = float(args.fine_fraction)
    if args.seed is not None:
        changes["seed"] = int(args.seed)
    return ExcitationConfig(**changes)


def _experiment_rate(cfg: Any, args: argparse.Namespace, quiet: bool) -> Any:
    """The configuration at the experiment's rate: ``--rate``, else the config's; in realtime
    at most the rate the layout holds (``core.layouts.HELD_RATE_HZ``; the identified model is
    continuous, ``dualstage tune --rate`` takes the loop's rate). A ``--rate`` the layout does
    not hold is warned, far beyond it refused (as ``dualstage run``)."""
    from ..core.layouts import HELD_RATE_HZ, LayoutCheck, check_realtime_layout

    rate = float(cfg.control_rate_hz)
    if args.rate is not None:
        if not (args.rate > 0.0 and args.rate <= 1e6):
            raise ConfigurationError(f"--rate = {args.rate!r}: expected a rate in (0, 1e6] Hz")
        rate = float(args.rate)
    if args.mode == "realtime":
        # the excitation stands in for the controller: the layouts of dualstage run
        layout = "separate" if _layout(args) == "separate" else "stage+controller"
        held = HELD_RATE_HZ[layout]
        if args.rate is None and rate > held:
            if not quiet:
                print(
                    f"[dualstage identify] realtime experiment at {held:g} Hz (the config's "
                    f"{rate:g} Hz is beyond what the {_layout(args)} layout holds: "
                    "core.layouts; --rate to choose)",
                    file=sys.stderr,
                )
            rate = held
        verdict = check_realtime_layout(rate, layout)
        if verdict.check is LayoutCheck.REFUSE:
            raise ConfigurationError(f"--rate {rate:g}: {verdict.reason}")
        if verdict.check is LayoutCheck.WARN and not quiet:
            print(f"[dualstage identify] warning: {verdict.reason}", file=sys.stderr)
    if rate == float(cfg.control_rate_hz):
        return cfg
    return dataclasses.replace(cfg, control_rate_hz=rate)


def _layout(args: argparse.Namespace) -> str:
    """The process layout of ``--run`` (``--layout``, else by mode)."""
    if args.layout is not None:
        return str(args.layout)
    return "stage+excitation" if args.mode == "realtime" else "separate"


def _windows(exc: Any, t0: float) -> dict[str, tuple[float, float]]:
    c = exc.settle_s
    return {
        "coarse": (t0 + c, t0 + c + exc.coarse_s),
        "fine": (t0 + 2 * c + exc.coarse_s, t0 + exc.duration_s),
    }


def fit_bag(
    bag: Path, max_delay: int, exc: Any | None = None
) -> tuple[Any, Any, dict[str, tuple[float, float]] | None]:
    """Load ``bag`` and fit it; with the experiment ``exc``, each stage on its own phase.

    The fit uses the input applied in each period (``joint_states.effort`` and the commands'
    horizons: ``bag.load_applied``) when the stage reports it for most periods, else the
    commands (with the delay search)."""
    from ..bag import load_applied, load_run
    from ..core.identify import identify_run

    data = load_run(bag)
    windows = _windows(exc, float(data.t[0])) if exc is not None else None
    try:
        applied = load_applied(bag)
    except InputError:
        applied = None
    if applied is not None and float(applied.known.mean()) < 0.5:
        applied = None
    fit = identify_run(data, max_delay=max_delay, windows=windows, applied=applied)
    return fit, data, windows


def plot_fit(fit: Any, path: Path, title: str) -> Path:
    """Measured vs model position of each stage and the residual (PNG)."""
    import matplotlib.pyplot as plt

    from ..plots import save

    fig, axes = plt.subplots(2, 2, figsize=(11, 6.5), sharex="col")
    for col, f in enumerate((fit.coarse, fit.fine)):
        scale, unit = (1e3, "mm") if f.stage == "coarse" else (1e6, "um")
        ax = axes[0][col]
        ax.plot(f.t, f.y * scale, color="black", lw=1.0, label="measured")
        ax.plot(f.t, f.y_model * scale, color="tab:blue", lw=0.8, ls="--", label="model")
        ax.set_ylabel(f"y ({f.stage}) [{unit}]")
        ax.set_title(
            f"{f.stage}: a = {f.a:.3g} [{f.a_ci95[0]:.3g}, {f.a_ci95[1]:.3g}] 1/s, "
            f"b = {f.b:.4g} [{f.b_ci95[0]:.4g}, {f.b_ci95[1]:.4g}] m/s^2",
            fontsize=9,
        )
        ax.legend(loc="best", fontsize=8)
        ax.grid(True, alpha=0.3)
        ax = axes[1][col]
        ax.plot(f.t, (f.y - f.y_model) * 1e6, color="tab:red", lw=0.7)
        ax.set_ylabel("residual [um]")
        ax.set_xlabel("t [s]")
        ax.set_title(f"RMS residual {f.residual_rms_m * 1e6:.3g} um", fontsize=9)
        ax.grid(True, alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    return save(fig, path)


def format_fit(fit: Any) -> str:
    """Human-readable summary."""
    lines = [f"{'':8s}{'a [1/s]':>30s}{'b [m/s^2]':>32s}{'Coulomb':>24s}{'residual':>12s}"]
    for f in (fit.coarse, fit.fine):
        lines.append(
            f"{f.stage:8s}{f.a:10.4g} [{f.a_ci95[0]:8.4g}, {f.a_ci95[1]:8.4g}]"
            f"{f.b:12.5g} [{f.b_ci95[0]:8.5g}, {f.b_ci95[1]:8.5g}]"
            f"{f.coulomb:9.3g} [{f.coulomb_ci95[0]:.3g}, {f.coulomb_ci95[1]:.3g}]"
            f"{f.residual_rms_m * 1e6:9.3g} um"
        )
    st = fit.delay_stats
    how = (
        f"measured per period: median, p95 {st['p95']:.3g}, max {st['max']:.3g} periods"
        if st
        else "smallest residual of 0..N"
    )
    lines.append(
        f"delay: {fit.delay_periods} period(s) = {fit.delay_s * 1e3:.3g} ms at "
        f"{fit.control_rate_hz:.6g} Hz (state -> applied command; {how})"
    )
    lines.append("intervals: 95 %; a includes any viscous friction (indistinguishable from it)")
    return "\n".join(lines)


def _run_experiment(args: argparse.Namespace, out: Path) -> tuple[Path, Any, float]:
    """Start recorder + excitation + stage, run the experiment; returns (bag, exc, wall s)."""
    from ..config import dump_yaml, load_sim_config
    from ..launcher import python_module_argv
    from .run import COMPOSED, RECORDER, STAGE, RunPlan, _node_params, execute, run_yaml

    cfg = _experiment_rate(load_sim_config(args.config), args, quiet=args.quiet or args.json)
    exc = excitation_config(cfg, args)
    bag_dir = out / "bag"
    if bag_dir.exists():
        raise ConfigurationError(f"bag directory {bag_dir} exists already: choose another --out")
    params_file = out / "run.yaml"
    config_file = out / "config.yaml"
    ready_file = out / "logs" / f"{RECORDER}.ready"
    ros_args = ["--ros-args", "--params-file", str(params_file)]
    layout = _layout(args)
    children = {RECORDER: python_module_argv(f"dualstage_ros.nodes.{RECORDER}", *ros_args)}
    if layout == "separate":
        children[EXCITATION] = python_module_argv(f"dualstage_ros.nodes.{EXCITATION}", *ros_args)
        children[STAGE] = python_module_argv(f"dualstage_ros.nodes.{STAGE}", *ros_args)
    else:
        children[COMPOSED] = python_module_argv(
            "dualstage_ros.nodes.composed", "--nodes", layout, *ros_args
        )
    duration = exc.duration_s
    plan = RunPlan(
        cfg=dataclasses.replace(cfg, duration_s=duration),
        mode=args.mode,
        compose=layout != "separate",
        layout=layout,
        rt_priority=args.rt_priority,
        duration_s=duration,
        move_starts_s=(),
        out_dir=out,
        bag_dir=bag_dir,
        params_file=params_file,
        config_file=config_file,
        ready_file=ready_file,
        children=children,
    )
    out.mkdir(parents=True, exist_ok=True)
    ready_file.unlink(missing_ok=True)
    config_file.write_text(dump_yaml(plan.cfg))
    if not 0 <= args.rt_priority <= 99:
        raise ConfigurationError(
            f"--rt-priority = {args.rt_priority}: expected an integer in [0, 99]"
        )
    node_params = _node_params(
        args.mode, duration, bag_dir, ready_file, config_file, rt_priority=args.rt_priority
    )
    # no trajectory generator: the excitation node announces the start (move_start) after
    # arming in realtime (the stage's duration counts from it); lockstep starts at step 0
    node_params["stage_simulator"]["wait_for_move_start"] = args.mode == "realtime"
    node_params[EXCITATION] = {
        "use_sim_time": False,
        "excitation": dataclasses.asdict(exc),
    }
    params_file.write_text(run_yaml(plan.cfg, node_params))
    t0 = time.monotonic()
    execute(plan, args.domain_id, args.timeout, args.quiet or args.json)
    return bag_dir, exc, time.monotonic() - t0


def run(args: argparse.Namespace) -> int:
    """Entry point of ``dualstage identify``."""
    from ..core.metrics import LOOP_TIMING_KEYS
    from ..launcher import Terminated, handle_termination_signals

    if args.run == (args.bag is not None):
        raise ConfigurationError("dualstage identify: give either a BAG to fit or --run")
    if not 0 <= args.max_delay <= 50:
        raise ConfigurationError(f"--max-delay = {args.max_delay}: expected an integer in [0, 50]")
    out = Path(args.out) if args.out else Path("runs") / time.strftime("identify-%Y%m%d-%H%M%S")
    out = out.resolve()
    exc = None
    wall = None
    if args.run:
        try:
            with handle_termination_signals():
                bag, exc, wall = _run_experiment(args, out)
        except (KeyboardInterrupt, Terminated):
            print("dualstage identify: interrupted; every process stopped", file=sys.stderr)
            return 130
        except DualStageError as exc_err:
            if isinstance(exc_err, ConfigurationError | InputError):
                raise
            print(f"dualstage identify: error: {exc_err}", file=sys.stderr)
            print(f"dualstage identify: logs in {out / 'logs'}", file=sys.stderr)
            return 1
    else:
        bag = Path(args.bag)
        if not bag.exists():
            raise InputError(f"bag {str(bag)!r}: no such file or directory")
    fit, data, windows = fit_bag(bag, args.max_delay, exc)
    result: dict[str, Any] = fit.to_dict()
    result["bag"] = str(bag)
    result["fit_inputs"] = "applied" if fit.delay_stats else "commands"
    result["loop"] = {
        k: data.info[k] for k in LOOP_TIMING_KEYS if k in data.info and math.isfinite(data.info[k])
    }
    if windows is not None:
        result["windows_s"] = {k: list(v) for k, v in windows.items()}
    if wall is not None:
        result["experiment_wall_s"] = wall
    out.mkdir(parents=True, exist_ok=True)
    (out / "identify.json").write_text(json.dumps(result, indent=2) + "\n")
    plot_fit(fit, out / "identify_fit.png", f"dualstage identify: {bag}")
    if args.json:
        print(json.dumps(result, allow_nan=False))
    else:
        print(format_fit(fit))
        print(f"  output: {out} (identify.json, identify_fit.png)")
        print(f"  next: dualstage tune --from-identify {out / 'identify.json'} --rate HZ")
    sys.stdout.flush()
    return 0
