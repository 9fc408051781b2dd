"""``dualstage bag info|play|record|recover``: MCAP bag tools (see docs/bags.md).

Examples::

    dualstage bag info out/bag                     # topics, types, counts, duration
    dualstage bag play out/bag --rate 2 --clock    # republish with original timing and QoS
    dualstage bag play out/bag --topics command --remap command:=/axis2/command
    dualstage bag record mybag --all --duration 10 # record every topic for 10 s
    dualstage bag recover out/bag                  # after the recorder was killed (SIGKILL)

``play`` and ``record`` use the current ``ROS_DOMAIN_ID`` (default 0); ``--domain-id`` sets it.
They need no sourced ROS environment (the ament prefix of this install is added).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Any

__all__ = ["register", "run_info", "run_play", "run_record", "run_recover"]


def register(subparsers: Any) -> None:
    """Add the ``bag`` parser and its sub-commands (called by ``dualstage_ros.cli``)."""
    p = subparsers.add_parser(
        "bag",
        help="MCAP bag tools: info, play, recover",
        description="rosbag2-compatible MCAP bag tools.",
    )
    sub = p.add_subparsers(dest="bag_command", metavar="BAG_COMMAND")
    sub.required = True

    info = sub.add_parser("info", help="topics, types, counts, duration (like ros2 bag info)")
    info.add_argument("path", metavar="PATH", help="bag directory or .mcap file")
    info.add_argument("--json", action="store_true", help="print one JSON object")
    info.set_defaults(func=run_info)

    play = sub.add_parser("play", help="republish the messages with original timing and QoS")
    play.add_argument("path", metavar="PATH", help="bag directory or .mcap file")
    play.add_argument("--rate", type=float, default=1.0, help="playback rate factor")
    play.add_argument("--loop", action="store_true", help="repeat until Ctrl-C")
    play.add_argument("--clock", action="store_true", help="publish /clock with the bag time")
    play.add_argument("--topics", nargs="+", metavar="TOPIC", help="only these topics")
    play.add_argument(
        "--remap", action="append", default=[], metavar="A:=B", help="rename topic A to B"
    )
    play.add_argument(
        "--start-offset", type=float, default=0.0, metavar="S", help="skip the first S seconds"
    )
    play.add_argument(
        "--wait-for-subscribers",
        type=float,
        default=0.0,
        metavar="S",
        help="first wait up to S seconds for a subscriber on every topic",
    )
    play.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID (default: the environment's)")
    play.set_defaults(func=run_play)

    rec = sub.add_parser("record", help="record topics to a new bag (as the bag_recorder node)")
    rec.add_argument("output", metavar="DIR", help="bag directory to create")
    rec.add_argument("--topics", nargs="+", metavar="TOPIC", help="default: the topic contract")
    rec.add_argument("--all", action="store_true", help="record every topic")
    rec.add_argument("--duration", type=float, default=0.0, metavar="S", help="stop after S s")
    rec.add_argument("--compression", choices=("none", "zstd", "lz4"), default="none")
    rec.add_argument("--max-bag-size", type=int, default=0, metavar="BYTES", help="split size")
    rec.add_argument(
        "--max-bag-duration", type=float, default=0.0, metavar="S", help="split duration"
    )
    rec.add_argument("--use-sim-time", action="store_true", help="log time from /clock")
    rec.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID (default: the environment's)")
    rec.add_argument("--ready-file", metavar="FILE", help="written (bag path) once subscribed")
    rec.add_argument(
        "--discovery-period", type=float, default=0.1, metavar="S", help="graph poll period"
    )
    rec.set_defaults(func=run_record)

    recov = sub.add_parser("recover", help="rebuild summary and metadata.yaml after a crash")
    recov.add_argument("path", metavar="PATH", help="bag directory or .mcap file")
    recov.set_defaults(func=run_recover)


def run_info(args: argparse.Namespace) -> int:
    """``dualstage bag info``."""
    from ..bag import bag_info

    info = bag_info(args.path)
    if args.json:
        print(json.dumps(info.to_dict()))
    else:
        print(info.format())
    return 0


def run_recover(args: argparse.Namespace) -> int:
    """``dualstage bag recover``."""
    from ..bag import recover_report

    rep = recover_report(args.path)
    for err in rep.errors:
        print(f"found: {err}")
    for f in rep.rewritten:
        print(f"rebuilt {f} (damaged original kept as {f.name}.damaged)")
    print(f"recovered {rep.path}: {rep.kept_messages} messages readable")
    return 0


def _ros_env(domain_id: int | None) -> None:
    from ..rosenv import ament_prefixes

    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    for p in reversed(ament_prefixes()):
        if p not in prefixes:
            prefixes.insert(0, p)
    os.environ["AMENT_PREFIX_PATH"] = os.pathsep.join(prefixes)
    if domain_id is not None:
        from ..rosenv import check_domain_id

        os.environ["ROS_DOMAIN_ID"] = str(check_domain_id(domain_id))


def run_play(args: argparse.Namespace) -> int:
    """``dualstage bag play``: a BagPlayer node in this process."""
    _ros_env(args.domain_id)
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.experimental import EventsExecutor
    from rclpy.parameter import Parameter

    from ..nodes.bag_player import BagPlayer, parse_remaps

    parse_remaps(args.remap)  # validate before starting ROS
    overrides = [
        Parameter("bag", value=str(args.path)),
        Parameter("rate", value=float(args.rate)),
        Parameter("loop", value=bool(args.loop)),
        Parameter("clock", value=bool(args.clock)),
        Parameter("start_offset_s", value=float(args.start_offset)),
        Parameter("wait_for_subscribers_s", value=float(args.wait_for_subscribers)),
        Parameter("topics", value=list(args.topics or [""])),
        Parameter("remap", value=list(args.remap or [""])),
    ]
    rclpy.init(args=[])
    node: BagPlayer | None = None
    try:
        node = BagPlayer(parameter_overrides=overrides)
        executor: Any = EventsExecutor()
        executor.add_node(node)
        n = node.play(executor, rclpy.ok)
        print(f"published {n} messages", flush=True)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


def run_record(args: argparse.Namespace) -> int:
    """``dualstage bag record``: a BagRecorder node in this process until Ctrl-C/duration."""
    _ros_env(args.domain_id)
    from ..bag import record

    path = record(
        args.output,
        args.topics,
        all_topics=args.all,
        duration_s=args.duration,
        compression=args.compression,
        max_bag_size=args.max_bag_size,
        max_bag_duration_s=args.max_bag_duration,
        use_sim_time=args.use_sim_time,
        ready_file=args.ready_file,
        discovery_period_s=args.discovery_period,
    )
    print(f"wrote {path}", file=sys.stderr)
    return 0
