"""``live_view``: the loop's topics and the controller's parameters in Foxglove, live.

Serves the Foxglove WebSocket protocol (subprotocol ``foxglove.sdk.v1``, the ``foxglove-sdk``
package's server) on ``address:port`` (default ``127.0.0.1:8765``, foxglove_bridge's port).
Channels (``dualstage_ros.liveview``): every contract topic as ``cdr`` with its ``ros2msg``
schema (raw DDS bytes forwarded, never deserialized) and the derived JSON channels
``live/error`` (e = y - y_r [um]), ``live/fine_stroke`` (y2 [um], u1, u2) and
``live/perturbation`` (observer estimate). ``decimation = N`` forwards every N-th message of the
high-rate channels (1 = every sample).

Out of the loop's critical path: its own process; its readers are ``best_effort``, keep last
``depth`` (a reliable writer never waits for, nor re-sends to, a best-effort reader), so a slow
live view loses its own samples (counted: ``dropped_samples`` in its ``/diagnostics``), never the
loop's. ``reliability: reliable`` trades that for lossless delivery to the view.

Parameters: the controller's (``controller_node``, default ``pcsmc_controller``) parameters are
offered to Foxglove's parameter panel as ``/<node>.<name>`` (foxglove_bridge's naming). A get
answers from a cache kept current by ``/parameter_events``; a set is forwarded to the controller's
``rcl_interfaces/srv/SetParameters`` service (the same validation as ``ros2 param set``) and its
result returned: on refusal the value stays and the reason is sent to the client as a status.
"""

from __future__ import annotations

import contextlib
import logging
import os
import queue
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import foxglove
from foxglove import Parameter, ParameterType, Schema, StatusLevel
from foxglove.websocket import Capability
from rcl_interfaces.msg import ParameterEvent
from rcl_interfaces.msg import ParameterType as RosType
from rcl_interfaces.msg import ParameterValue as RosValue
from rcl_interfaces.srv import GetParameters, ListParameters, SetParameters
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from .. import diagnostics, liveview
from ..core.errors import ConfigurationError, InputError
from ..core.safety import SampleCounter
from ..params import ParameterGuard, node_spec
from ._common import run_nodes, steady_clock

__all__ = ["LiveView", "main"]

SET_TIMEOUT_S = 3.0  # a Foxglove set waits this long for the controller's answer
DEFAULT_NICE = 10  # niceness of the view's process: the loop's processes run first
LOAD_TIMEOUT_S = 10.0  # gets/sets wait for the first parameter load until this long after start

_SPECS = {
    s.name: s
    for s in (
        node_spec("port", 8765, "WebSocket port (0 = any free port)", lo=0, hi=65535),
        node_spec("address", "127.0.0.1", "address to bind (0.0.0.0: every interface)"),
        node_spec(
            "decimation", 1, "forward every N-th message of the high-rate channels", lo=1, hi=10000
        ),
        node_spec(
            "reliability",
            "best_effort",
            "QoS reliability of the view's readers (best_effort: the loop's writers never wait)",
            choices=("best_effort", "reliable"),
        ),
        node_spec(
            "depth",
            2000,
            "QoS keep-last depth of the view's readers (how long the view may lag, 2 s at 1 kHz)",
            lo=1,
            hi=100000,
        ),
        node_spec("controller_node", "pcsmc_controller", "node whose parameters are offered"),
        node_spec("derived", True, "serve the derived channels (live/error, ...)"),
        node_spec(
            "message_backlog_size",
            1024,
            "messages buffered per client (the oldest dropped when full)",
            lo=16,
            hi=1_000_000,
        ),
        node_spec(
            "nice",
            DEFAULT_NICE,
            "niceness added to every thread of the view at start (0 = leave as is)",
            lo=0,
            hi=19,
        ),
        node_spec(
            "sdk_log_level",
            "error",
            "log level of the foxglove-sdk server (warning: one line per malformed client request)",
            choices=("debug", "info", "warning", "error"),
        ),
        node_spec("ready_file", "", "written once the server listens and the readers exist"),
        node_spec(
            "control_rate_hz", 1000.0, "loop rate (counts lost joint_states samples)", lo=1.0
        ),
    )
}

_KIND = {
    RosType.PARAMETER_BOOL: "bool",
    RosType.PARAMETER_INTEGER: "integer",
    RosType.PARAMETER_DOUBLE: "double",
    RosType.PARAMETER_STRING: "string",
    RosType.PARAMETER_BOOL_ARRAY: "bool_array",
    RosType.PARAMETER_INTEGER_ARRAY: "integer_array",
    RosType.PARAMETER_DOUBLE_ARRAY: "double_array",
    RosType.PARAMETER_STRING_ARRAY: "string_array",
}
_FIELD = {
    "bool": "bool_value",
    "integer": "integer_value",
    "double": "double_value",
    "string": "string_value",
    "bool_array": "bool_array_value",
    "integer_array": "integer_array_value",
    "double_array": "double_array_value",
    "string_array": "string_array_value",
}


def _from_ros(v: RosValue) -> tuple[str, Any] | None:
    kind = _KIND.get(v.type)
    if kind is None:
        return None
    raw = getattr(v, _FIELD[kind])
    return kind, (list(raw) if kind.endswith("_array") else raw)


def _to_ros(kind: str, value: Any) -> RosValue:
    v = RosValue()
    v.type = next(k for k, name in _KIND.items() if name == kind)
    setattr(v, _FIELD[kind], value)
    return v


def _fox_param(name: str, kind: str, value: Any) -> Parameter:
    if kind == "double":
        return Parameter(name, value=float(value), type=ParameterType.Float64)
    if kind == "double_array":
        return Parameter(name, value=[float(x) for x in value], type=ParameterType.Float64Array)
    return Parameter(name, value=value)


@dataclass
class _SetJob:
    names: list[str]
    values: list[RosValue]
    done: threading.Event
    results: list[tuple[bool, str]] | None = None


class _Listener:
    """foxglove-sdk server listener; runs on the server's threads (never touches rclpy)."""

    def __init__(self, view: LiveView) -> None:
        self.view = view
        self.set_requests = 0
        self.get_requests = 0

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self.view.subscribed[channel.topic] = self.view.subscribed.get(channel.topic, 0) + 1

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        self.view.subscribed[channel.topic] = max(0, self.view.subscribed.get(channel.topic, 1) - 1)

    def on_get_parameters(
        self, client: Any, param_names: list[str], request_id: str | None = None
    ) -> list[Parameter]:
        self.get_requests += 1
        return self.view.parameters(param_names)

    def on_set_parameters(
        self, client: Any, parameters: list[Parameter], request_id: str | None = None
    ) -> list[Parameter]:
        self.set_requests += 1
        return self.view.set_parameters(parameters)


def _bound_sdk_log() -> None:
    """The SDK logs through Python ``logging`` (one line per malformed client request at some
    levels): a handler with :class:`liveview.LogRateLimit` (10 lines per logger per minute, then
    a count) bounds what a flooding client can write to the log."""
    root = logging.getLogger()
    if not root.handlers:
        handler = logging.StreamHandler()
        handler.setFormatter(logging.Formatter("[%(levelname)s] [%(name)s]: %(message)s"))
        root.addHandler(handler)
    for handler in root.handlers:
        if not any(isinstance(f, liveview.LogRateLimit) for f in handler.filters):
            handler.addFilter(liveview.LogRateLimit())


class LiveView(Node):
    """Foxglove WebSocket server of the loop (see module doc)."""

    def __init__(self, node_name: str = "live_view", **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self._guard = ParameterGuard(self, _SPECS, dict, read_only=tuple(_SPECS))
        v = self._guard.values
        self.decimation = int(v["decimation"])
        ctrl = str(v["controller_node"])
        ns = self.get_namespace()
        self._ctrl_fq = ctrl if ctrl.startswith("/") else ns.rstrip("/") + "/" + ctrl
        self.subscribed: dict[str, int] = {}
        self.received: dict[str, int] = {}
        self.forwarded: dict[str, int] = {}
        self.refused = 0
        self._counter = SampleCounter(round(1e9 / float(v["control_rate_hz"])))
        self._ctx = foxglove.Context()
        self._listener = _Listener(self)
        _bound_sdk_log()
        foxglove.set_log_level(str(v["sdk_log_level"]).upper())  # before the server starts
        try:
            self.server = foxglove.start_server(
                name=f"dualstage_ros {self.get_fully_qualified_name()}",
                host=str(v["address"]),
                port=int(v["port"]),
                capabilities=[Capability.Parameters],
                server_listener=self._listener,
                supported_encodings=["cdr", "json"],
                context=self._ctx,
                message_backlog_size=int(v["message_backlog_size"]),
            )
        except Exception as exc:  # port in use, bad address: a clear start-up error
            raise ConfigurationError(
                f"{node_name}: cannot serve on {v['address']}:{v['port']}: {exc}"
            ) from exc
        self.port = int(self.server.port)
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=int(v["depth"]),
            reliability=(
                ReliabilityPolicy.BEST_EFFORT
                if v["reliability"] == "best_effort"
                else ReliabilityPolicy.RELIABLE
            ),
            durability=DurabilityPolicy.VOLATILE,
        )
        self._derived = liveview.DerivedChannels()
        self._dchan: dict[str, Any] = {}
        self._ddec: dict[str, liveview.Decimator] = {}
        if v["derived"]:
            for key, spec in liveview.derived_channels(ns).items():
                self._dchan[key] = self._channel(spec)
                self._ddec[key] = liveview.Decimator(self.decimation)
        self.channels: dict[str, Any] = {}
        specs = liveview.contract_channels(ns)
        for topic, spec in zip(liveview.CONTRACT_TOPICS, specs, strict=True):
            ch = self._channel(spec)
            self.channels[spec.topic] = ch
            msg_cls = _msg_class(topic.msgtype)
            dec = liveview.Decimator(self.decimation if spec.high_rate else 1)
            self.create_subscription(
                msg_cls, topic.name, self._forwarder(spec.topic, ch, dec, topic.name), qos, raw=True
            )
        # parameters of the controller: cache + services
        self._params: dict[str, tuple[str, Any]] = {}  # name -> (kind, value)
        self._params_lock = threading.Lock()
        self._loaded = False
        self._loaded_evt = threading.Event()  # server threads wait on it (start-up race)
        self._load_deadline = time.monotonic() + LOAD_TIMEOUT_S
        self._loading = False
        base = self._ctrl_fq
        self._list = self.create_client(ListParameters, f"{base}/list_parameters")
        self._get = self.create_client(GetParameters, f"{base}/get_parameters")
        self._set = self.create_client(SetParameters, f"{base}/set_parameters")
        self._jobs: queue.Queue[_SetJob] = queue.Queue(maxsize=64)
        self.create_subscription(
            ParameterEvent,
            "/parameter_events",
            self._on_param_event,
            QoSProfile(
                history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE
            ),
        )
        self.create_timer(0.02, self._service_jobs, clock=steady_clock())
        self._diag = diagnostics.DiagnosticsPublisher(self, self._collect)
        _lower_priority(int(v["nice"]))
        if v["ready_file"]:
            Path(str(v["ready_file"])).write_text(f"{self.port}\n")
        self.get_logger().info(
            f"Foxglove WebSocket (foxglove.sdk.v1) on ws://{v['address']}:{self.port}, "
            f"{len(self.channels) + len(self._dchan)} channels, decimation {self.decimation}, "
            f"readers {v['reliability']} depth {v['depth']}"
        )

    def _channel(self, spec: liveview.ChannelSpec) -> Any:
        return foxglove.Channel(
            spec.topic,
            schema=Schema(name=spec.schema_name, encoding=spec.schema_encoding, data=spec.schema),
            message_encoding=spec.encoding,
            context=self._ctx,
        )

    def _forwarder(self, topic: str, ch: Any, dec: liveview.Decimator, rel: str) -> Any:
        """The raw subscription callback of one contract topic: forward the CDR bytes (every
        ``decimation``-th), feed the derived channels (only the work a subscribed client needs;
        the reference buffer always), count lost joint_states samples."""
        received = self.received
        forwarded = self.forwarded
        received[topic] = forwarded[topic] = 0
        dchan = self._dchan
        ddec = self._ddec
        handler = self._derived.handler(rel) if dchan else None
        produces = [dchan[k] for k in liveview.PRODUCES.get(rel, ())] if dchan else []
        counter = self._counter if rel == "joint_states" else None
        json_bytes = liveview.json_bytes

        def cb(data: bytes) -> None:
            now = time.time_ns()
            received[topic] += 1
            if dec.take():
                ch.log(data, log_time=now)
                forwarded[topic] += 1
            try:
                if counter is not None:
                    counter.update(liveview.stamp_ns(data))
                if handler is None or (produces and not any(c.has_sinks() for c in produces)):
                    return
                out = handler(data)
            except InputError:
                self.refused += 1
                return
            for key, body, _stamp in out:
                if ddec[key].take():
                    dchan[key].log(json_bytes(body), log_time=now)

        return cb

    # -- parameters (server threads call parameters() / set_parameters()) ---------------------

    def parameters(self, names: Sequence[str]) -> list[Parameter]:
        """The cached parameters ``names`` (all when empty); before the first load completes,
        waits for it, until ``LOAD_TIMEOUT_S`` after the node started (a client that connects at
        start-up; without a controller, e.g. beside a bag player, nothing waits after that)."""
        self._wait_loaded()
        with self._params_lock:
            items = dict(self._params)
        out = []
        for name, (kind, value) in sorted(items.items()):
            q = liveview.qualified_parameter(self._ctrl_fq, name)
            if names and q not in names:
                continue
            out.append(_fox_param(q, kind, value))
        return out

    def _wait_loaded(self) -> None:
        self._loaded_evt.wait(max(0.0, self._load_deadline - time.monotonic()))

    def set_parameters(self, parameters: Sequence[Parameter]) -> list[Parameter]:
        names: list[str] = []
        values: list[RosValue] = []
        asked: list[str] = []
        self._wait_loaded()
        for p in parameters:
            asked.append(p.name)
            try:
                name = liveview.split_parameter(p.name, self._ctrl_fq)
                with self._params_lock:
                    known = self._params.get(name)
                if known is None:
                    raise InputError(f"parameter {p.name!r}: not a parameter of {self._ctrl_fq}")
                value = liveview.coerce_parameter(known[0], p.get_value(), p.name)
            except InputError as exc:
                self.server.publish_status(str(exc), StatusLevel.Error)
                continue
            names.append(name)
            values.append(_to_ros(known[0], value))
        if names:
            job = _SetJob(names, values, threading.Event())
            try:
                self._jobs.put_nowait(job)
            except queue.Full:
                self.server.publish_status("live_view: too many parameter sets", StatusLevel.Error)
            else:
                if not job.done.wait(SET_TIMEOUT_S) or job.results is None:
                    self.server.publish_status(
                        f"{self._ctrl_fq}: no answer to set_parameters within {SET_TIMEOUT_S} s",
                        StatusLevel.Error,
                    )
                else:
                    for n, (ok, reason) in zip(job.names, job.results, strict=True):
                        q = liveview.qualified_parameter(self._ctrl_fq, n)
                        if not ok:
                            self.server.publish_status(f"{q}: refused: {reason}", StatusLevel.Error)
        return self.parameters(asked) if asked else []

    def _service_jobs(self) -> None:
        """Timer (executor thread): start the parameter load; send queued sets."""
        if not self._loaded and not self._loading and self._list.service_is_ready():
            self._loading = True
            req = ListParameters.Request()
            self._list.call_async(req).add_done_callback(self._on_list)
        while True:
            try:
                job = self._jobs.get_nowait()
            except queue.Empty:
                return
            if not self._set.service_is_ready():
                job.results = None
                job.done.set()
                continue
            req = SetParameters.Request()
            req.parameters = [_ros_param(n, v) for n, v in zip(job.names, job.values, strict=True)]

            def done(fut: Any, job: _SetJob = job) -> None:
                try:
                    res = fut.result()
                    job.results = [(bool(r.successful), str(r.reason)) for r in res.results]
                    with self._params_lock:
                        for n, val, (ok, _) in zip(job.names, job.values, job.results, strict=True):
                            conv = _from_ros(val)
                            if ok and conv is not None:
                                self._params[n] = conv
                except Exception:  # the context is going down: the waiter times out
                    job.results = None
                job.done.set()

            self._set.call_async(req).add_done_callback(done)

    def _on_list(self, fut: Any) -> None:
        try:
            names = list(fut.result().result.names)
        except Exception:
            self._loading = False
            return
        req = GetParameters.Request()
        req.names = names

        def got(f: Any) -> None:
            try:
                vals = f.result().values
            except Exception:
                self._loading = False
                return
            with self._params_lock:
                for n, val in zip(names, vals, strict=False):
                    conv = _from_ros(val)
                    if conv is not None:
                        self._params[n] = conv
            self._loaded = True
            self._loading = False
            self._loaded_evt.set()
            self.get_logger().info(f"{len(self._params)} parameters of {self._ctrl_fq} offered")

        self._get.call_async(req).add_done_callback(got)

    def _on_param_event(self, ev: ParameterEvent) -> None:
        if ev.node != self._ctrl_fq:
            return
        changed = []
        with self._params_lock:
            for p in list(ev.new_parameters) + list(ev.changed_parameters):
                conv = _from_ros(p.value)
                if conv is not None:
                    self._params[p.name] = conv
                    changed.append(
                        _fox_param(liveview.qualified_parameter(self._ctrl_fq, p.name), *conv)
                    )
            for p in ev.deleted_parameters:
                self._params.pop(p.name, None)
        if changed:
            self.server.publish_parameter_values(changed)

    # -- health ---------------------------------------------------------------------------------

    def _collect(self) -> list[Any]:
        extra = {f"received.{k}": v for k, v in self.received.items()}
        extra.update({f"forwarded.{k}": v for k, v in self.forwarded.items()})
        extra["port"] = self.port
        extra["decimation"] = self.decimation
        extra["clients_subscribed_channels"] = sum(1 for n in self.subscribed.values() if n > 0)
        extra["parameter_sets"] = self._listener.set_requests
        health = diagnostics.NodeHealth(
            dropped_samples=self._counter.lost,
            refused={"malformed": self.refused} if self.refused else {},
            extra=extra,
        )
        return [diagnostics.health_status(self.get_fully_qualified_name(), health)]

    def destroy_node(self) -> None:
        try:
            self.server.stop()
        finally:
            super().destroy_node()


def _lower_priority(nice: int) -> int:
    """Add ``nice`` to the niceness of every thread of this process (DDS, executor, the server's
    threads; threads started later inherit it), so the view yields the CPU to the loop's
    processes. Returns the number of threads changed."""
    if nice <= 0:
        return 0
    n = 0
    for tid in os.listdir("/proc/self/task"):
        with contextlib.suppress(OSError, ValueError):
            t = int(tid)
            os.setpriority(os.PRIO_PROCESS, t, min(19, os.getpriority(os.PRIO_PROCESS, t) + nice))
            n += 1
    return n


def _ros_param(name: str, value: RosValue) -> Any:
    from rcl_interfaces.msg import Parameter as RosParameter

    p = RosParameter()
    p.name = name
    p.value = value
    return p


def _msg_class(msgtype: str) -> Any:
    import importlib

    pkg, ns, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.{ns}"), name)


def main(args: Sequence[str] | None = None) -> int:
    """Console entry point ``live_view`` (``--ros-args -p port:=8765 -p decimation:=10 ...``).

    SIGINT / SIGTERM request a shutdown (:func:`run_nodes`, ``nodes/_shutdown.py``): the spin
    loop ends between callbacks (a KeyboardInterrupt raised inside a callback that the executor
    runs from C++ would abort the process)."""
    return run_nodes("live_view", lambda: [LiveView()], args)


if __name__ == "__main__":
    raise SystemExit(main())
