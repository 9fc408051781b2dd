"""``dualstage`` console script: dispatches to one module per sub-command in ``commands/``.

Each ``dualstage_ros.commands.<name>`` module provides ``register(subparsers) -> None`` that adds
its parser and sets ``func=<callable(args) -> int>`` as default. Modules are imported only when
their sub-command is used, so ``dualstage simulate`` never imports rclpy.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from .core.errors import DualStageError

# sub-command -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("simulate", "offline closed loop (no ROS): metrics, plots, paper figures"),
    "run": ("run", "run the nodes over ROS 2 (lockstep/realtime, composed), record a bag, report"),
    "bag": ("bag", "MCAP bag tools: info, play, recover"),
    "report": ("report", "metrics and plots from a bag"),
    "identify": ("identify", "identify a, b, friction and delay of both stages (bag or --run)"),
    "tune": ("tune", "gains for a model, a rate and a delay: write a complete config file"),
}


def build_parser(argv: Sequence[str]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dualstage", description="Robust time-optimal dual-stage servo control (PCSMC)."
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    wanted = next((a for a in argv if not a.startswith("-")), None)
    for name, (module, help_text) in COMMANDS.items():
        if wanted == name:
            mod = importlib.import_module(f"dualstage_ros.commands.{module}")
            mod.register(sub)
        else:
            sub.add_parser(name, help=help_text, add_help=False)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args_list = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(args_list)
    args = parser.parse_args(args_list)
    try:
        return int(args.func(args) or 0)
    except DualStageError as exc:
        print(f"dualstage {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
