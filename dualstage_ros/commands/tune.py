"""``dualstage tune``: gains for a model, a control rate and a delay -> a complete config file.

Examples::

    dualstage tune --from-identify runs/identify-x/identify.json --rate 5000 --out hw.yaml
    dualstage tune --model model.yaml --rate 1000 --delay-periods 1 --out hw.yaml
    dualstage tune --model config/dualstage.yaml --rate 5000      # the package file, to stdout

``--model FILE``: a YAML/JSON file with ``coarse: {a, b}`` and ``fine: {a, b}`` [1/s, m/s^2]
(optionally ``b_rel_uncertainty``), or a dualstage config file (its ``nominal`` models).
``--from-identify JSON``: the ``identify.json`` of ``dualstage identify``: the models, the
uncertainty of b (the relative half-width of its 95 % interval, the larger of the two stages)
and, unless ``--delay-periods`` is given, the measured delay. The rules and the robustness check
are those of :mod:`dualstage_ros.core.tune`; the file written is ``dump_yaml`` of the tuned
configuration (every value explicit) with the reasons as comments on top. The other settings
come from ``--base FILE`` (default: the package configuration).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from ..core.errors import ConfigurationError, InputError

__all__ = ["load_model", "register", "run", "tuned_yaml"]


def register(subparsers: Any) -> None:
    """Add the ``tune`` parser (called by ``dualstage_ros.cli``)."""
    p = subparsers.add_parser(
        "tune",
        help="gains for a model, a rate and a delay: write a complete config file",
        description="Pick lambda/P per stage, the observer cutoff and the null-motion gains for "
        "a control rate and a loop delay with a gain margin, checked at b +- its uncertainty, "
        "and write a complete configuration file (nominal models = the given ones).",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--model", metavar="FILE", help="YAML/JSON model file or a config file")
    src.add_argument("--from-identify", metavar="JSON", help="identify.json of dualstage identify")
    p.add_argument("--rate", metavar="HZ", type=float, required=True, help="control rate [Hz]")
    p.add_argument(
        "--delay-periods",
        metavar="N",
        type=int,
        help="input delay [periods] (default: the identified one, else 0)",
    )
    p.add_argument(
        "--bandwidth",
        metavar="RAD_S",
        type=float,
        default=500.0,
        help="end-point bandwidth wanted lambda_end [rad/s] (default 500, the paper's)",
    )
    p.add_argument(
        "--margin", metavar="K", type=float, default=2.0, help="gain margin on lambda_end (2)"
    )
    p.add_argument("--base", metavar="FILE", help="config for everything else (default: package)")
    p.add_argument("--out", metavar="FILE", help="write the config here (default: stdout)")
    p.set_defaults(func=run)


def _stage(src: str, tree: Any, name: str) -> Any:
    from ..core.model import StageModel

    try:
        node = tree[name]
        return StageModel(a=float(node["a"]), b=float(node["b"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(
            f"{src}: expected {name}: {{a: <1/s>, b: <m/s^2>}} with a, b > 0 ({exc})"
        ) from exc


def load_model(path: str, identify_json: bool) -> tuple[Any, float, int | None]:
    """``(DualStageModel, b_rel_uncertainty, delay_periods or None)`` from a model file, a
    config file or an ``identify.json``."""
    import yaml

    from ..core.model import DualStageModel

    p = Path(path)
    if not p.is_file():
        raise InputError(f"{path!r}: no such file")
    try:
        tree = json.loads(p.read_text()) if identify_json else yaml.safe_load(p.read_text())
    except (json.JSONDecodeError, yaml.YAMLError) as exc:
        kind = "JSON" if identify_json else "YAML"
        raise InputError(f"{path!r}: not valid {kind}: {exc}") from exc
    if not isinstance(tree, dict):
        raise InputError(f"{path!r}: expected a mapping with coarse and fine models")
    if not identify_json and "coarse" not in tree:  # a dualstage config file
        from ..config import load_sim_config

        cfg = load_sim_config(p)
        return cfg.nominal, 0.0, None
    coarse = _stage(path, tree, "coarse")
    fine = _stage(path, tree, "fine")
    rel = 0.0
    if identify_json:
        for name, st in (("coarse", coarse), ("fine", fine)):
            lo, hi = tree[name].get("b_ci95", [st.b, st.b])
            rel = max(rel, 0.5 * (float(hi) - float(lo)) / st.b)
        delay = tree.get("delay_periods")
        return DualStageModel(coarse, fine), rel, None if delay is None else int(delay)
    rel = float(tree.get("b_rel_uncertainty", 0.0))
    if not (math.isfinite(rel) and 0.0 <= rel < 0.9):
        raise InputError(f"{path!r}: b_rel_uncertainty = {rel!r}: expected a value in [0, 0.9)")
    return DualStageModel(coarse, fine), rel, None


def tuned_yaml(result: Any, source: str = "") -> str:
    """The config text of a :class:`~dualstage_ros.core.tune.TuneResult` (reasons on top)."""
    from ..config import dump_yaml

    header = [
        "dualstage_ros configuration written by `dualstage tune`"
        + (f" from {source}" if source else ""),
        "Why these values (core/tune.py rules):",
        *[f"  {r}" for r in result.reasons],
        "Every line below: description; allowed range [unit].",
    ]
    return dump_yaml(result.config, header="\n".join(header))


def run(args: argparse.Namespace) -> int:
    """Entry point of ``dualstage tune``."""
    from ..config import load_sim_config
    from ..core.tune import tune

    src = args.from_identify or args.model
    model, rel, delay = load_model(src, identify_json=bool(args.from_identify))
    if args.delay_periods is not None:
        delay = args.delay_periods
    if delay is None:
        delay = 0
    if delay < 0:
        raise ConfigurationError(f"--delay-periods = {delay}: expected an integer >= 0")
    base = load_sim_config(args.base)
    result = tune(
        model,
        float(args.rate),
        delay_periods=int(delay),
        b_rel_uncertainty=rel,
        bandwidth_rad_s=float(args.bandwidth),
        margin=float(args.margin),
        base=base,
    )
    text = tuned_yaml(result, src)
    if args.out:
        Path(args.out).write_text(text)
        for r in result.reasons:
            print(f"  {r}")
        print(f"  written: {args.out}")
    else:
        sys.stdout.write(text)
    return 0
