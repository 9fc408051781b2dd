"""``bag_player``: republish a bag's raw messages with their original timing and QoS.

Message ``i`` (log time ``t_i``) is published at wall time ``T0 + (t_i - t_first - offset) / rate``
(absolute deadlines, so no drift accumulates); payloads are published as recorded (raw CDR,
never deserialized). Each topic's publisher takes reliability and durability from the bag's
``offered_qos_profiles`` (first offer; history keep-last with the recorded depth, at least 1000).
With ``clock: true`` the player publishes ``/clock`` = the bag time of each message just before
it (so nodes on ``use_sim_time`` run on the recorded time) and does not replay a recorded
``/clock``. ``topics`` selects topics, ``remap`` renames them (``A:=B``), ``start_offset_s`` skips
the first seconds, ``loop`` repeats, ``wait_for_subscribers_s`` first waits until every publisher
has a subscriber (or that much time passed), then ``MATCH_SETTLE_S`` more so that the readers'
side of the matching is complete too.
"""

from __future__ import annotations

import importlib
import time
from collections.abc import Sequence
from typing import Any

import rclpy
from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..bag.cdr import encode_clock
from ..bag.reader import BagMessage, bag_info, iter_messages
from ..core.errors import ConfigurationError, DualStageError
from ..params import ParameterGuard, node_spec

__all__ = ["MATCH_SETTLE_S", "BagPlayer", "main", "parse_remaps"]

#: after every publisher has matched a subscriber, wait this long before the first message [s]
MATCH_SETTLE_S = 0.3

_SPECS = {
    s.name: s
    for s in (
        node_spec("bag", "", "bag directory or .mcap file to play"),
        node_spec("rate", 1.0, "playback rate factor", lo=0.0, lo_open=True),
        node_spec("loop", False, "repeat the bag until stopped"),
        node_spec("clock", False, "publish /clock with the bag time before each message"),
        node_spec("start_offset_s", 0.0, "skip this much of the bag's start", unit="s", lo=0.0),
        node_spec(
            "wait_for_subscribers_s",
            0.0,
            "before playing, wait up to this long for a subscriber on every topic",
            unit="s",
            lo=0.0,
        ),
        node_spec("delay_s", 0.0, "wait this long before playing", unit="s", lo=0.0),
        node_spec(
            "rt_priority",
            0,
            "SCHED_FIFO priority of the publishing thread where permitted (0 = off)",
            lo=0,
            hi=99,
        ),
    )
}


def parse_remaps(items: Sequence[str]) -> dict[str, str]:
    """``["A:=B", ...]`` -> ``{"/A": "/B"}`` (names made absolute)."""
    out: dict[str, str] = {}
    for item in items:
        if ":=" not in item:
            raise ConfigurationError(f"remap {item!r}: expected FROM:=TO")
        a, b = item.split(":=", 1)
        if not a or not b:
            raise ConfigurationError(f"remap {item!r}: expected FROM:=TO with non-empty names")
        out[a if a.startswith("/") else "/" + a] = b if b.startswith("/") else "/" + b
    return out


def _qos(offers: Sequence[dict[str, Any]]) -> QoSProfile:
    first = offers[0] if offers else {}
    depth = max(1000, int(first.get("depth", 0) or 0))
    rel = (
        ReliabilityPolicy.BEST_EFFORT
        if first.get("reliability") == "best_effort"
        else ReliabilityPolicy.RELIABLE
    )
    dur = (
        DurabilityPolicy.TRANSIENT_LOCAL
        if first.get("durability") == "transient_local"
        else DurabilityPolicy.VOLATILE
    )
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=rel, durability=dur)


def _msg_class(msgtype: str) -> Any:
    pkg, ns, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.{ns}"), name)


class BagPlayer(Node):
    """Plays a bag (see module doc); :meth:`play` runs the whole playback."""

    def __init__(self, node_name: str = "bag_player", **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self._guard = ParameterGuard(self, _SPECS, dict, read_only=tuple(_SPECS))
        v = self._guard.values
        for name, desc in (
            ("topics", "topics to play (default: all)"),
            ("remap", "topic remaps FROM:=TO"),
        ):
            self.declare_parameter(
                name,
                [""],
                ParameterDescriptor(
                    name=name,
                    type=ParameterType.PARAMETER_STRING_ARRAY,
                    description=desc,
                    read_only=True,
                ),
            )
        bag = str(v["bag"])
        if not bag:
            raise ConfigurationError(f"{self.get_name()}: bag = '': expected a bag path")
        self.rate = float(v["rate"])
        self.loop = bool(v["loop"])
        self.clock = bool(v["clock"])
        self.offset_ns = int(float(v["start_offset_s"]) * 1e9)
        self.wait_s = float(v["wait_for_subscribers_s"])
        self.delay_s = float(v["delay_s"])
        if int(v["rt_priority"]) > 0:
            from ._common import set_rt_priority

            set_rt_priority(self, int(v["rt_priority"]))
        topics = [t for t in self.get_parameter("topics").value if t]
        remaps = parse_remaps([r for r in self.get_parameter("remap").value if r])
        info = bag_info(bag)
        wanted = None
        if topics:
            wanted = {t if t.startswith("/") else "/" + t for t in topics}
        if self.clock:
            wanted = (wanted or set(info.topics)) - {"/clock"}
        selected = [t for t in info.topics.values() if wanted is None or t.name in wanted]
        self.messages: list[BagMessage] = list(
            iter_messages(bag, topics=[t.name for t in selected])
        )
        self.publishers_by_topic: dict[str, Any] = {}
        for t in selected:
            out = remaps.get(t.name, t.name)
            self.publishers_by_topic[t.name] = self.create_publisher(
                _msg_class(t.msgtype), out, _qos(t.offered_qos_profiles)
            )
        self.clock_pub: Any = None
        if self.clock:
            from rosgraph_msgs.msg import Clock

            self.clock_pub = self.create_publisher(
                Clock,
                "/clock",
                QoSProfile(
                    history=HistoryPolicy.KEEP_LAST,
                    depth=100,
                    reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.VOLATILE,
                ),
            )
        self.published = 0
        self.get_logger().info(
            f"playing {bag}: {len(self.messages)} messages on {len(selected)} topics "
            f"(rate {self.rate:g}{', loop' if self.loop else ''}{', clock' if self.clock else ''})"
        )

    def wait_for_subscribers(self, executor: Any, ok: Any) -> bool:
        """Wait until every publisher has a subscriber (<= ``wait_for_subscribers_s``)."""
        pubs = list(self.publishers_by_topic.values())
        if self.clock_pub is not None:
            pubs.append(self.clock_pub)
        deadline = time.monotonic() + self.wait_s
        while ok() and time.monotonic() < deadline:
            if all(p.get_subscription_count() > 0 for p in pubs):
                # the writers see the readers; give the readers the same time to see the
                # writers, else the first samples arrive late by a reliable repair
                end = time.monotonic() + MATCH_SETTLE_S
                while ok() and time.monotonic() < end:
                    executor.spin_once(timeout_sec=0.02)
                return True
            executor.spin_once(timeout_sec=0.02)
        return all(p.get_subscription_count() > 0 for p in pubs)

    def play(self, executor: Any, ok: Any) -> int:
        """Publish every message at its time (loops with ``loop``); returns messages published."""
        if self.wait_s > 0.0:
            self.wait_for_subscribers(executor, ok)
        if self.delay_s > 0.0:
            end = time.monotonic() + self.delay_s
            while ok() and time.monotonic() < end:
                executor.spin_once(timeout_sec=0.01)
        msgs = self.messages
        if not msgs:
            return 0
        start_ns = msgs[0].log_time_ns + self.offset_ns
        msgs = [m for m in msgs if m.log_time_ns >= start_ns]
        if not msgs:
            return 0
        pubs = self.publishers_by_topic
        clock_pub = self.clock_pub
        rate = self.rate
        while True:
            t0 = time.monotonic_ns()
            last_clock = -1
            for m in msgs:
                target = t0 + int((m.log_time_ns - start_ns) / rate)
                while True:
                    rem = target - time.monotonic_ns()
                    if rem <= 0:
                        break
                    if rem > 2_000_000:
                        executor.spin_once(timeout_sec=(rem - 1_000_000) * 1e-9)
                        if not ok():
                            return self.published
                    elif rem > 200_000:
                        time.sleep((rem - 100_000) * 1e-9)
                if clock_pub is not None and m.log_time_ns != last_clock:
                    clock_pub.publish(encode_clock(m.log_time_ns))
                    last_clock = m.log_time_ns
                pubs[m.topic].publish(m.data)
                self.published += 1
            if not (self.loop and ok()):
                return self.published


def main(args: Sequence[str] | None = None) -> int:
    """Console entry point ``bag_player`` (``--ros-args -p bag:=PATH -p rate:=2.0 ...``)."""
    import sys

    from rclpy.executors import ExternalShutdownException
    from rclpy.experimental import EventsExecutor

    from . import _shutdown
    from ._common import init_rclpy, running

    init_rclpy(args)  # SIGINT / SIGTERM: a shutdown request, never an exception in a callback
    node: BagPlayer | None = None
    code = 0
    try:
        node = BagPlayer()
        executor: Any = EventsExecutor()
        executor.add_node(node)
        n = node.play(executor, running)
        print(f"bag_player: published {n} messages", flush=True)
        # let reliable subscribers fetch the last samples before the publishers go away
        end = time.monotonic() + 0.5
        while running() and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except DualStageError as exc:
        print(f"bag_player: error: {exc}", file=sys.stderr, flush=True)
        code = 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        _shutdown.finish()
    return code


if __name__ == "__main__":
    raise SystemExit(main())
