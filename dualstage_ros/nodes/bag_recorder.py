"""``bag_recorder``: record topics as raw CDR to a rosbag2 MCAP bag (see docs/bags.md).

Subscribes (``raw=True``: payloads are never deserialized) to the chosen topics -- by default the
topic contract (``joint_states``, ``reference``, ``command``, ``controller_state``, ``goal``,
``move_start`` and ``safe_stop`` (transient-local), ``/clock``, ``/diagnostics``; relative names
resolve in the node's namespace), or every topic with ``all: true`` -- and hands each message to
:class:`dualstage_ros.bag.BagWriter` with

- log time = receive time on this node's clock (``/clock`` sim time with ``use_sim_time``),
- publish time = the sender's ``source_timestamp`` (rclpy ``MessageInfo``),
- sequence = the publisher's sequence number (low 32 bits).

Subscriptions are reliable (when every publisher offers it, else best effort) with
``qos_depth`` history so nothing is dropped at the reader; topics appearing later are found by a
graph poll every ``discovery_period_s``. When the subscriptions of the known topics exist it logs
``ready``, sets parameter ``ready`` to true and writes ``ready_file`` (if set; content: the bag
path). SIGINT / SIGTERM (a shutdown request, see ``nodes/_shutdown.py``: a second one is
ignored) or ``duration_s`` end the recording and the bag is finalized; after SIGKILL see
``dualstage bag recover``. ``config_yaml_path`` stores that file in the bag (MCAP metadata
``dualstage_config``, key ``yaml``).
"""

from __future__ import annotations

import bisect
import datetime as _dt
import importlib
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import rclpy
from rcl_interfaces.msg import ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..bag.cdr import decode_clock
from ..bag.format import qos_profile
from ..bag.writer import COMPRESSIONS, BagWriter
from ..core.errors import ConfigurationError
from ..params import ParameterGuard, node_spec

__all__ = ["CONTRACT_TYPES", "BagRecorder", "main", "qos_to_dict"]

#: topic contract (relative names as the nodes publish them) -> message type
CONTRACT_TYPES: dict[str, str] = {
    "joint_states": "sensor_msgs/msg/JointState",
    "reference": "sensor_msgs/msg/JointState",
    "command": "std_msgs/msg/Float64MultiArray",
    "controller_state": "std_msgs/msg/Float64MultiArray",
    "goal": "std_msgs/msg/Float64",
    "move_start": "std_msgs/msg/Float64MultiArray",
    "/clock": "rosgraph_msgs/msg/Clock",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
    "safe_stop": "diagnostic_msgs/msg/DiagnosticStatus",
}
#: contract topics published transient-local (one event per run): subscribed transient-local
#: even before their publisher exists, so a message published earlier still reaches the bag
LATCHED_TOPICS = frozenset({"move_start", "safe_stop"})

_SPECS = {
    s.name: s
    for s in (
        node_spec("output", "", "bag directory to create ('' = rosbag2_<date>-<time> here)"),
        node_spec("all", False, "record every topic of the graph (except hidden ones)"),
        node_spec("compression", "none", "chunk compression", choices=tuple(COMPRESSIONS)),
        node_spec(
            "chunk_size", 256 * 1024, "MCAP chunk size before compression", unit="B", lo=1024
        ),
        node_spec(
            "chunk_interval_s",
            0.5,
            "longest time a message waits in an open chunk (bounds the loss after SIGKILL)",
            unit="s",
            lo=0.0,
            hi=1.0,
            lo_open=True,
        ),
        node_spec(
            "max_bag_size", 0, "split the bag when a file exceeds this (0 = never)", unit="B", lo=0
        ),
        node_spec(
            "max_bag_duration_s",
            0.0,
            "split the bag after this much log time (0 = never)",
            unit="s",
            lo=0.0,
        ),
        node_spec("qos_depth", 10000, "history depth of every subscription", lo=1),
        node_spec(
            "discovery_period_s",
            0.1,
            "graph poll period for new topics",
            unit="s",
            lo=0.0,
            lo_open=True,
        ),
        node_spec(
            "duration_s",
            0.0,
            "stop recording after this wall time (0 = until SIGINT/SIGTERM)",
            unit="s",
            lo=0.0,
        ),
        node_spec(
            "config_yaml_path",
            "",
            "YAML file stored in the bag as metadata dualstage_config/yaml ('' = none)",
        ),
        node_spec("ready_file", "", "file written (content: bag path) once subscribed ('' = none)"),
    )
}


def qos_to_dict(qos: Any) -> dict[str, Any]:
    """An rclpy ``QoSProfile`` as the rosbag2 v9 QoS mapping."""
    return qos_profile(
        history=qos.history,
        depth=qos.depth,
        reliability=qos.reliability,
        durability=qos.durability,
        deadline=qos.deadline,
        lifespan=qos.lifespan,
        liveliness=qos.liveliness,
        liveliness_lease_duration=qos.liveliness_lease_duration,
        avoid_ros_namespace_conventions=qos.avoid_ros_namespace_conventions,
    )


def _never_called(msg: Any) -> None:  # pragma: no cover - the helper node is never spun
    raise AssertionError("bag_recorder subscriptions are taken by spin_recorder()")


def _msg_class(msgtype: str) -> Any:
    pkg, ns, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.{ns}"), name)


def default_output() -> str:
    """``rosbag2_YYYY_MM_DD-HH_MM_SS`` in the current directory (as ``ros2 bag record``)."""
    return _dt.datetime.now().strftime("rosbag2_%Y_%m_%d-%H_%M_%S")


class BagRecorder(Node):
    """Records raw messages of the selected topics to a rosbag2 MCAP bag (see module doc)."""

    def __init__(self, node_name: str = "bag_recorder", **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self._guard = ParameterGuard(self, _SPECS, dict, read_only=tuple(_SPECS))
        v = self._guard.values
        topics_desc = ParameterDescriptor(
            name="topics",
            type=ParameterType.PARAMETER_STRING_ARRAY,
            description="topics to record (relative names resolve in the node namespace); "
            "default: the topic contract; ['all'] = every topic",
            read_only=True,
        )
        self.declare_parameter("topics", list(CONTRACT_TYPES), topics_desc)
        self.declare_parameter(
            "ready",
            False,
            ParameterDescriptor(
                name="ready",
                type=ParameterType.PARAMETER_BOOL,
                description="true once the subscriptions exist (set by the node)",
            ),
        )
        self._setting_ready = False
        self.add_on_set_parameters_callback(self._on_set_ready)
        topics = [str(t) for t in self.get_parameter("topics").value]
        for t in topics:
            if not t or " " in t:
                raise ConfigurationError(f"{self.get_name()}: topics: {t!r} is not a topic name")
        self.all_topics: bool = bool(v["all"]) or topics == ["all"]
        self.wanted: dict[str, str | None] = {}  # resolved name -> known type (or None)
        if not self.all_topics:
            for t in topics:
                full = self.resolve_topic_name(t)
                self.wanted[full] = CONTRACT_TYPES.get(t)
        out = str(v["output"]) or default_output()
        self.writer = BagWriter(
            out,
            compression=str(v["compression"]),
            chunk_size=int(v["chunk_size"]),
            chunk_interval_s=float(v["chunk_interval_s"]),
            max_bag_size=int(v["max_bag_size"]),
            max_bag_duration_s=float(v["max_bag_duration_s"]),
        )
        cfg = str(v["config_yaml_path"])
        if cfg:
            try:
                self.writer.add_config_yaml(Path(cfg).read_text(encoding="utf-8"))
            except OSError as exc:
                self.writer.close()
                raise ConfigurationError(
                    f"{self.get_name()}: config_yaml_path = {cfg!r}: cannot read ({exc})"
                ) from exc
        self._depth = int(v["qos_depth"])
        self._discovery_ns = int(float(v["discovery_period_s"]) * 1e9)
        self._duration_s = float(v["duration_s"])
        self._subs: dict[str, Any] = {}
        self._types: dict[str, str] = {}
        self._taken: list[tuple[str, Any, Any]] = []  # (topic, subscription, msg class)
        self._waitset: Any = None
        self._pending: list[tuple[int, str, bytes, Mapping[str, Any]]] = []
        self._sim_time = bool(self.get_parameter("use_sim_time").value)
        self._sim_now = 0
        # The subscriptions live on a helper node that no executor spins: spin_recorder() takes
        # their messages in batches with MessageInfo (EventsExecutor cannot deliver MessageInfo
        # for raw subscriptions) and orders each batch by reception time.
        # Its names are already resolved (remapped) by this node, so it takes no global
        # arguments (a global ``__node:=`` remap would otherwise rename it to this node's name).
        self._sub_node = rclpy.create_node(
            self.get_name() + "_subscriptions",
            namespace=self.get_namespace(),
            context=self.context,
            use_global_arguments=False,
            start_parameter_services=False,
            enable_rosout=False,
        )
        if self._sim_time and not self.all_topics and "/clock" not in self.wanted:
            self.wanted["/clock"] = CONTRACT_TYPES["/clock"]  # for the log time, not recorded
            self._clock_only = True
        else:
            self._clock_only = False
        self._start = time.monotonic()
        self._next_discovery = 0
        self.received = 0
        self._clock = self.get_clock()
        for name, tp in self.wanted.items():
            if tp is not None:
                self._subscribe(name, tp, [])
        self.discover()
        self.ready = True
        self._setting_ready = True
        self.set_parameters([Parameter("ready", Parameter.Type.BOOL, True)])
        self._setting_ready = False
        ready_file = str(v["ready_file"])
        if ready_file:
            tmp = ready_file + ".tmp"
            with open(tmp, "w", encoding="utf-8") as fh:
                fh.write(str(self.writer.path.resolve()) + "\n")
            os.replace(tmp, ready_file)
        self.get_logger().info(
            f"ready: recording {'all topics' if self.all_topics else sorted(self.wanted)} "
            f"to {self.writer.path}"
        )

    # ------------------------------------------------------------------ parameters
    def _on_set_ready(self, params: Sequence[Parameter]) -> SetParametersResult:
        for p in params:
            if p.name == "ready" and not self._setting_ready:
                return SetParametersResult(successful=False, reason="ready is set by the node")
            if p.name == "topics":
                return SetParametersResult(successful=False, reason="topics is read-only")
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------ subscriptions
    def _subscribe(self, topic: str, msgtype: str, offers: Sequence[Any]) -> None:
        reliable = all(o.qos_profile.reliability == ReliabilityPolicy.RELIABLE for o in offers)
        transient = bool(offers) and all(
            o.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for o in offers
        )
        if not offers and topic.rsplit("/", 1)[-1] in LATCHED_TOPICS:
            transient = True
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=self._depth,
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if transient else DurabilityPolicy.VOLATILE,
        )
        try:
            cls = _msg_class(msgtype)
        except (ImportError, AttributeError, ValueError):
            self.get_logger().warning(f"topic {topic}: type {msgtype} not importable; skipped")
            self._types[topic] = msgtype
            return
        sub = self._sub_node.create_subscription(cls, topic, _never_called, qos, raw=True)
        self._subs[topic] = sub
        self._taken.append((topic, sub, cls))
        self._types[topic] = msgtype
        self._waitset = None  # rebuilt with the new subscription

    def discover(self) -> None:
        """Subscribe to wanted topics that appeared in the graph since the last poll."""
        for name, types in self.get_topic_names_and_types():
            if name in self._types:
                continue
            if self.all_topics:
                if any(part.startswith("_") for part in name.split("/")):
                    continue
            elif name not in self.wanted:
                continue
            if len(types) != 1:
                self.get_logger().warning(f"topic {name}: several types {types}; skipped")
                self._types[name] = ",".join(types)
                continue
            self._subscribe(name, types[0], self.get_publishers_info_by_topic(name))

    def take(self, timeout_s: float, final: bool = False) -> int:
        """Wait up to ``timeout_s`` for messages, take every available one, write them.

        Messages are written in reception order (``MessageInfo.received_timestamp``, system
        clock) across all topics: a pass takes from every subscription after noting the time
        ``t_pass``; what was received before ``t_pass`` is complete and is written sorted,
        newer messages wait for the next pass (so a message that arrived on one topic just
        after another topic was taken is never written out of order). ``final`` writes all.
        Log time: the reception time, or with ``use_sim_time`` the newest ``/clock`` value
        received before the message (its own value for a ``/clock`` message). Returns the
        number of messages written.
        """
        if not self._taken:
            time.sleep(timeout_s)
            return 0
        pending = self._pending
        if pending:
            timeout_s = min(timeout_s, 0.001)
        if not self._wait(int(timeout_s * 1e9)) and not pending:
            return 0
        t_pass = time.time_ns()
        batch = pending
        for topic, sub, cls in self._taken:
            take = sub.handle.take_message
            while True:
                got = take(cls, True)
                if got is None:
                    break
                data, info = got
                recv = int(info.get("received_timestamp") or 0) or t_pass - 1
                batch.append((recv, topic, data, info))
        batch.sort(key=lambda b: b[0])
        cut = len(batch) if final else bisect.bisect_left(batch, t_pass, key=lambda b: b[0])
        self._pending = batch[cut:]
        self._write_batch(batch[:cut])
        return cut

    def _write_batch(self, batch: Sequence[tuple[int, str, bytes, Mapping[str, Any]]]) -> None:
        writer = self.writer
        sim = self._sim_time
        for recv, topic, data, info in batch:
            if sim:
                if topic == "/clock":
                    self._sim_now = decode_clock(data)
                    if self._clock_only:
                        continue
                log = self._sim_now
            else:
                log = recv
            if not writer.has_topic(topic):
                offers = [
                    qos_to_dict(o.qos_profile) for o in self.get_publishers_info_by_topic(topic)
                ]
                writer.add_topic(topic, self._types[topic], offers)
            writer.write(
                topic,
                data,
                log,
                int(info.get("source_timestamp") or log),
                int(info.get("publication_sequence_number") or 0),
            )
        self.received += len(batch)

    def _wait(self, timeout_ns: int) -> list[tuple[str, Any, Any]]:
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

        if self._waitset is None:
            self._waitset = _rclpy.WaitSet(len(self._taken), 0, 0, 0, 0, 0, self.context.handle)
        ws = self._waitset
        ws.clear_entities()
        for _topic, sub, _cls in self._taken:
            ws.add_subscription(sub.handle)
        ws.wait(timeout_ns)
        ready = ws.get_ready_entities("subscription")
        return [t for t in self._taken if t[1].handle.pointer in ready]

    # ------------------------------------------------------------------ loop and close
    def housekeeping(self) -> None:
        """Chunk flush by age and topic discovery (call often from the spin loop)."""
        self.writer.poll()
        now = time.monotonic_ns()
        if now >= self._next_discovery:
            self._next_discovery = now + self._discovery_ns
            self.discover()

    def done(self) -> bool:
        """True when ``duration_s`` (wall) has elapsed."""
        return self._duration_s > 0.0 and time.monotonic() - self._start >= self._duration_s

    def close(self) -> Path:
        """Take what is still queued (if the context is alive), finalize the bag (idempotent)."""
        if not self.writer.closed:
            try:
                if self.context.ok():
                    while self.take(0.0):
                        pass
                    self.take(0.0, final=True)
            except Exception:  # shutting down: keep what was taken
                pass
            rest, self._pending = self._pending, []
            self._write_batch(rest)
        return self.writer.close()

    def destroy_node(self) -> None:
        """Destroy the helper node of the subscriptions too."""
        self._waitset = None
        self._taken.clear()
        self._sub_node.destroy_node()
        super().destroy_node()


def spin_recorder(node: BagRecorder, executor: Any, ok: Any) -> None:
    """Record until ``ok()`` is false or the recorder is done.

    Each turn: wait (<= 20 ms) for and write the recorded topics' messages, then one
    non-blocking ``spin_once`` of ``executor`` (parameters, graph) and the housekeeping.
    """
    spin_once = executor.spin_once
    housekeeping = node.housekeeping
    done = node.done
    take = node.take
    while ok() and not done():
        take(0.02)
        spin_once(timeout_sec=0.0)
        housekeeping()


def main(args: Sequence[str] | None = None) -> int:
    """Console entry point ``bag_recorder`` (ROS arguments: ``--ros-args -p output:=...``)."""
    import sys

    from rclpy.executors import ExternalShutdownException
    from rclpy.experimental import EventsExecutor

    from . import _shutdown
    from ._common import init_rclpy, running

    # SIGINT / SIGTERM only request the stop (no KeyboardInterrupt in a callback or in the
    # middle of a write): the loop ends, the bag is finalized below, further signals ignored
    init_rclpy(args)
    node: BagRecorder | None = None
    code = 0
    try:
        if _shutdown.requested():  # stopped during the start-up imports: no bag to write
            return code
        node = BagRecorder()
        executor: Any = EventsExecutor()
        executor.add_node(node)
        spin_recorder(node, executor, running)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ConfigurationError as exc:
        print(f"bag_recorder: error: {exc}", file=sys.stderr, flush=True)
        code = 2
    finally:
        if node is not None:
            path = node.close()
            print(f"bag_recorder: wrote {path} ({node.writer.message_count} messages)", flush=True)
            node.destroy_node()
        rclpy.try_shutdown()
        _shutdown.finish()
    return code


if __name__ == "__main__":
    raise SystemExit(main())
