"""ROS-free logic of the ``live_view`` node: channel table, decimation, derived channels.

The node (``nodes/live_view.py``) serves the Foxglove WebSocket protocol with the
``foxglove-sdk`` package; everything here is plain Python (stdlib and the package's message
definitions; struct-based CDR parsing of the hot path), tested without rclpy or a server.

Channels (what a Foxglove client sees):

* every topic of the contract (docs/DESIGN.md) as a channel with encoding ``cdr`` and a
  ``ros2msg`` schema named ``pkg/msg/Type`` whose text is the full concatenated definition
  (:func:`dualstage_ros.bag.msgdefs.full_definition`, what rosbag2 stores and foxglove_bridge
  advertises), so a layout made against foxglove_bridge or a bag works unchanged; the payloads are
  the DDS bytes, forwarded without deserialization;
* derived channels, JSON with a JSON schema, under ``<namespace>/live/``:

  - ``live/error``: end-point error ``e = y - y_r = (y1 + y2) - y_r`` [um] with ``y`` and ``y_r``
    [um]; ``y_r`` is the reference sample of the state's stamp, else the newest reference
    propagated to the stamp (``y_r + v dt + a dt^2 / 2``, as the controller does), flagged by
    ``ref_exact``;
  - ``live/fine_stroke``: fine stage position relative to the carriage ``y2`` [um] and the
    applied inputs ``u1``, ``u2`` (normalized);
  - ``live/perturbation``: the controller's perturbation observer ``psi_hat1``, ``psi_hat2``
    (filtered) and ``psi_raw1``, ``psi_raw2`` (normalized input units, eq 21 / b), read by label
    from ``controller_state``.

  Each derived message has ``header.stamp`` = the sample time (so Foxglove's plot can use
  "header stamp" timing for every series of the layout, the contract's JointState topics too).

Decimation: with ``decimation = N`` every N-th message of each high-rate topic (joint_states,
reference, command, controller_state, /clock) and of each derived channel is forwarded, counted
per channel from the first one; ``N = 1`` (default) forwards every sample. Low-rate topics
(goal, /diagnostics) are never decimated.
"""

from __future__ import annotations

import json
import logging
import math
import struct
import time
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from .bag.msgdefs import full_definition, normalize_type
from .core.errors import ConfigurationError, InputError

__all__ = [
    "CONTRACT_TOPICS",
    "DERIVED_CHANNELS",
    "PRODUCES",
    "ChannelSpec",
    "Decimator",
    "DerivedChannels",
    "LogRateLimit",
    "TopicSpec",
    "coerce_parameter",
    "contract_channels",
    "derived_channels",
    "json_bytes",
    "parse_joint_state",
    "parse_multi_array",
    "qualified_parameter",
    "split_parameter",
    "stamp_ns",
]

_NS = 1_000_000_000
Derived = tuple[str, dict[str, Any], int]  # (derived channel key, message, stamp_ns)
UM = 1e6  # m -> um


@dataclass(frozen=True)
class TopicSpec:
    """One topic of the contract: relative (or absolute) name, type, rate class."""

    name: str
    msgtype: str
    high_rate: bool


#: the topic contract (docs/DESIGN.md "ROS topics")
CONTRACT_TOPICS: tuple[TopicSpec, ...] = (
    TopicSpec("joint_states", "sensor_msgs/msg/JointState", True),
    TopicSpec("reference", "sensor_msgs/msg/JointState", True),
    TopicSpec("command", "std_msgs/msg/Float64MultiArray", True),
    TopicSpec("controller_state", "std_msgs/msg/Float64MultiArray", True),
    TopicSpec("goal", "std_msgs/msg/Float64", False),
    TopicSpec("/clock", "rosgraph_msgs/msg/Clock", True),
    TopicSpec("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", False),
)


@dataclass(frozen=True)
class ChannelSpec:
    """What a Foxglove ``advertise`` carries for one channel."""

    topic: str  # fully resolved name ("/joint_states")
    encoding: str  # message encoding: "cdr" | "json"
    schema_name: str
    schema_encoding: str  # "ros2msg" | "jsonschema"
    schema: bytes
    high_rate: bool = True


def _resolve(name: str, namespace: str) -> str:
    if name.startswith("/"):
        return name
    ns = namespace.rstrip("/")
    return f"{ns}/{name}" if ns else f"/{name}"


def contract_channels(
    namespace: str = "/", topics: Sequence[TopicSpec] = CONTRACT_TOPICS
) -> list[ChannelSpec]:
    """The contract topics as ``cdr`` channels with their ``ros2msg`` schemas (text from the
    installed ``.msg`` files, the ament index); relative names resolved in ``namespace``."""
    return [
        ChannelSpec(
            topic=_resolve(t.name, namespace),
            encoding="cdr",
            schema_name=normalize_type(t.msgtype),
            schema_encoding="ros2msg",
            schema=full_definition(t.msgtype).encode("utf-8"),
            high_rate=t.high_rate,
        )
        for t in CONTRACT_TOPICS
        if t in topics
    ]


def _stamp_schema() -> dict[str, Any]:
    return {
        "type": "object",
        "properties": {
            "stamp": {
                "type": "object",
                "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
            },
            "frame_id": {"type": "string"},
        },
    }


def _schema(title: str, props: dict[str, str]) -> dict[str, Any]:
    properties: dict[str, Any] = {"header": _stamp_schema()}
    for name, desc in props.items():
        kind = "boolean" if desc.startswith("(bool)") else "number"
        properties[name] = {"type": kind, "description": desc}
    return {"title": title, "type": "object", "properties": properties}


#: derived channel key -> (relative topic, JSON schema)
DERIVED_CHANNELS: dict[str, tuple[str, dict[str, Any]]] = {
    "error": (
        "live/error",
        _schema(
            "dualstage_ros/LiveError",
            {
                "e_um": "end-point error y - y_r [um]",
                "y_um": "end point y = y1 + y2 [um]",
                "y_ref_um": "reference y_r at the sample time [um]",
                "ref_exact": "(bool) y_r is the reference sample of this stamp (else propagated)",
            },
        ),
    ),
    "fine_stroke": (
        "live/fine_stroke",
        _schema(
            "dualstage_ros/LiveFineStroke",
            {
                "y2_um": "fine stage position relative to the carriage [um]",
                "y1_um": "coarse stage position [um]",
                "u1": "applied coarse input (normalized, [-1, 1])",
                "u2": "applied fine input (normalized, [-1, 1])",
            },
        ),
    ),
    "perturbation": (
        "live/perturbation",
        _schema(
            "dualstage_ros/LivePerturbation",
            {
                "psi_hat1": "observer estimate, coarse (filtered, normalized input units)",
                "psi_hat2": "observer estimate, fine (filtered, normalized input units)",
                "psi_raw1": "unfiltered estimate, coarse (normalized input units)",
                "psi_raw2": "unfiltered estimate, fine (normalized input units)",
            },
        ),
    ),
}


def derived_channels(namespace: str = "/") -> dict[str, ChannelSpec]:
    """The derived channels (key -> ``json`` channel with a ``jsonschema``)."""
    return {
        key: ChannelSpec(
            topic=_resolve(rel, namespace),
            encoding="json",
            schema_name=str(schema["title"]),
            schema_encoding="jsonschema",
            schema=json.dumps(schema).encode("utf-8"),
        )
        for key, (rel, schema) in DERIVED_CHANNELS.items()
    }


class Decimator:
    """Forward every ``n``-th call of :meth:`take` (the first one included)."""

    __slots__ = ("_count", "n")

    def __init__(self, n: int) -> None:
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ConfigurationError(f"decimation = {n!r}: expected an integer >= 1")
        self.n = n
        self._count = 0

    def take(self) -> bool:
        """True for calls 0, n, 2n, ... (counted since construction)."""
        keep = self._count == 0
        self._count += 1
        if self._count >= self.n:
            self._count = 0
        return keep


class LogRateLimit(logging.Filter):
    """Let through at most ``burst`` records per ``interval_s`` [s] (per logger name); the first
    record after a suppressed stretch says how many were dropped. Bounds the log of a server
    whose library writes one line per malformed client request (a flood of them cannot fill the
    disk or slow the process with logging). ``clock``: seconds, monotonic."""

    def __init__(
        self,
        burst: int = 10,
        interval_s: float = 60.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__()
        if isinstance(burst, bool) or not isinstance(burst, int) or burst < 1:
            raise ConfigurationError(f"log burst = {burst!r}: expected an integer >= 1")
        if not (interval_s > 0.0 and math.isfinite(interval_s)):
            raise ConfigurationError(
                f"log interval_s = {interval_s!r}: expected a finite value > 0 [s]"
            )
        self.burst = burst
        self.interval_s = interval_s
        self._clock = clock
        # logger name -> [window start, records let through, records dropped]
        self._state: dict[str, list[float]] = {}
        self.dropped = 0

    def filter(self, record: logging.LogRecord) -> bool:
        now = self._clock()
        st = self._state.get(record.name)
        if st is None or now - st[0] >= self.interval_s:
            dropped = 0 if st is None else int(st[2])
            self._state[record.name] = [now, 1.0, 0.0]
            if dropped:
                record.msg = f"{record.getMessage()} ({dropped} similar messages suppressed)"
                record.args = ()
            return True
        if st[1] < self.burst:
            st[1] += 1.0
            return True
        st[2] += 1.0
        self.dropped += 1
        return False


_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")
_MAX_SEQ = 1 << 16  # longest sequence accepted (a corrupt count cannot allocate much)


def _u32(data: bytes, pos: int) -> tuple[int, int]:
    """uint32 at ``pos`` aligned to 4 relative to the body (byte 4): (value, next pos)."""
    pos += -(pos - 4) % 4
    return _U32.unpack_from(data, pos)[0], pos + 4


def _skip_string(data: bytes, pos: int) -> int:
    n, pos = _u32(data, pos)
    return pos + n


def _f64_seq(data: bytes, pos: int) -> tuple[tuple[float, ...], int]:
    n, pos = _u32(data, pos)
    if n == 0:
        return (), pos
    if n > _MAX_SEQ:
        raise InputError(f"sequence of {n} doubles: expected at most {_MAX_SEQ}")
    pos += -(pos - 4) % 8
    return struct.unpack_from(f"<{n}d", data, pos), pos + 8 * n


def parse_joint_state(
    data: bytes,
) -> tuple[int, tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    """``sensor_msgs/msg/JointState`` CDR -> (stamp_ns, position, velocity, effort), names
    skipped: the live view's hot path (struct only, ~10x the speed of ``bag.cdr``).
    Raises :class:`InputError` on a truncated or non-little-endian payload."""
    if data[:4] != b"\x00\x01\x00\x00":
        raise InputError("JointState: expected a little-endian CDR payload (header 00 01 00 00)")
    try:
        sec, nsec = _STAMP.unpack_from(data, 4)
        pos = _skip_string(data, 12)
        count, pos = _u32(data, pos)
        if count > _MAX_SEQ:
            raise InputError(f"JointState: {count} names: expected at most {_MAX_SEQ}")
        for _ in range(count):
            pos = _skip_string(data, pos)
        position, pos = _f64_seq(data, pos)
        velocity, pos = _f64_seq(data, pos)
        effort, pos = _f64_seq(data, pos)
    except struct.error as exc:
        raise InputError(f"JointState: payload truncated ({exc})") from None
    if pos > len(data):
        raise InputError("JointState: payload truncated")
    return sec * _NS + nsec, position, velocity, effort


def stamp_ns(data: bytes) -> int:
    """The header stamp of a ``JointState`` CDR payload [ns] (the first 8 bytes of the body)."""
    try:
        sec, nsec = _STAMP.unpack_from(data, 4)
    except struct.error:
        raise InputError("JointState: payload truncated") from None
    return int(sec) * _NS + int(nsec)


#: derived channels each contract topic produces (the node skips the work without a client)
PRODUCES: dict[str, tuple[str, ...]] = {
    "joint_states": ("error", "fine_stroke"),
    "reference": (),
    "command": (),
    "controller_state": ("perturbation",),
}


def parse_multi_array(data: bytes) -> tuple[list[tuple[bytes, int, int]], tuple[float, ...]]:
    """``std_msgs/msg/Float64MultiArray`` CDR -> ([(label bytes, size, stride)], data)."""
    if data[:4] != b"\x00\x01\x00\x00":
        raise InputError("Float64MultiArray: expected a little-endian CDR payload")
    try:
        ndim, pos = _u32(data, 4)
        if ndim > 64:
            raise InputError(f"Float64MultiArray: {ndim} dimensions: expected at most 64")
        dims = []
        for _ in range(ndim):
            n, pos = _u32(data, pos)
            label = data[pos : pos + max(0, n - 1)]
            pos += n
            size, pos = _u32(data, pos)
            stride, pos = _u32(data, pos)
            dims.append((bytes(label), size, stride))
        _, pos = _u32(data, pos)  # data_offset
        values, pos = _f64_seq(data, pos)
    except struct.error as exc:
        raise InputError(f"Float64MultiArray: payload truncated ({exc})") from None
    if pos > len(data):
        raise InputError("Float64MultiArray: payload truncated")
    return dims, values


def _header(stamp_ns: int) -> dict[str, Any]:
    sec, nsec = divmod(int(stamp_ns), _NS)
    return {"stamp": {"sec": sec, "nsec": nsec}, "frame_id": ""}


@dataclass
class DerivedChannels:
    """Computes the derived messages from the contract's raw CDR payloads.

    Feed every payload (before decimation: the reference buffer must see every sample);
    each ``on_*`` returns ``[(key, message dict, stamp_ns)]`` for the derived channels it
    produced. Malformed payloads raise :class:`InputError` (the node counts and drops them).
    """

    reference_window: int = 4000  # reference samples kept by stamp (realtime: ahead of time)
    _refs: OrderedDict[int, tuple[float, float, float]] = field(default_factory=OrderedDict)
    _newest_ref: tuple[int, float, float, float] | None = None
    _command_stamp: int | None = None
    _psi_index: tuple[int, int, int, int] | None = None
    _psi_label: str = ""

    def on_reference(self, data: bytes) -> list[Derived]:
        stamp, position, velocity, effort = parse_joint_state(data)
        if len(position) != 1:
            raise InputError(f"reference.position has {len(position)} values: expected 1")
        pos = position[0]
        vel = velocity[0] if velocity else 0.0
        acc = effort[0] if effort else 0.0
        refs = self._refs
        refs[stamp] = (pos, vel, acc)
        if len(refs) > self.reference_window:
            refs.popitem(last=False)
        if self._newest_ref is None or stamp >= self._newest_ref[0]:
            self._newest_ref = (stamp, pos, vel, acc)
        return []

    def reference_at(self, stamp_ns: int) -> tuple[float, bool] | None:
        """``(y_r [m], exact)`` for ``stamp_ns``: the sample of that stamp, else the newest
        sample propagated to it (second-order Taylor); None before any reference."""
        exact = self._refs.get(stamp_ns)
        if exact is not None:
            return exact[0], True
        if self._newest_ref is None:
            return None
        t, p, v, a = self._newest_ref
        dt = (stamp_ns - t) * 1e-9
        return p + v * dt + 0.5 * a * dt * dt, False

    def on_joint_states(self, data: bytes) -> list[Derived]:
        stamp, position, _, effort = parse_joint_state(data)
        if len(position) != 2:
            raise InputError(f"joint_states.position has {len(position)} values: expected 2")
        y1, y2 = position
        u1, u2 = effort if len(effort) == 2 else (0.0, 0.0)
        out: list[Derived] = [
            (
                "fine_stroke",
                {"header": _header(stamp), "y2_um": y2 * UM, "y1_um": y1 * UM, "u1": u1, "u2": u2},
                stamp,
            )
        ]
        ref = self.reference_at(stamp)
        if ref is not None:
            y = y1 + y2
            yr, exact = ref
            out.append(
                (
                    "error",
                    {
                        "header": _header(stamp),
                        "e_um": (y - yr) * UM,
                        "y_um": y * UM,
                        "y_ref_um": yr * UM,
                        "ref_exact": exact,
                    },
                    stamp,
                )
            )
        return out

    def on_command(self, data: bytes) -> list[Derived]:
        dims, _ = parse_multi_array(data)
        if len(dims) >= 2 and dims[1][0] == b"stamp":
            self._command_stamp = dims[1][1] * _NS + dims[1][2]
        return []

    def on_controller_state(self, data: bytes, now_ns: int = 0) -> list[Derived]:
        """``controller_state`` carries no stamp: the stamp of the newest command (the
        controller publishes both for the same state), else ``now_ns``."""
        dims, d = parse_multi_array(data)
        label = dims[0][0].decode("utf-8", "replace") if dims else ""
        if label != self._psi_label:
            labels = label.split(",")
            try:
                idx = tuple(
                    labels.index(n) for n in ("psi_hat1", "psi_hat2", "psi_raw1", "psi_raw2")
                )
            except ValueError:
                raise InputError(
                    f"controller_state labels {label!r}: expected psi_hat1, psi_hat2, psi_raw1, "
                    "psi_raw2 among them"
                ) from None
            self._psi_index = (idx[0], idx[1], idx[2], idx[3])
            self._psi_label = label
        assert self._psi_index is not None
        if len(d) <= max(self._psi_index):
            raise InputError(f"controller_state has {len(d)} values: fewer than its labels")
        i1, i2, i3, i4 = self._psi_index
        h1, h2, r1, r2 = d[i1], d[i2], d[i3], d[i4]
        stamp = self._command_stamp if self._command_stamp is not None else now_ns
        body = {"header": _header(stamp), "psi_hat1": h1, "psi_hat2": h2}
        body.update({"psi_raw1": r1, "psi_raw2": r2})
        return [("perturbation", body, stamp)]

    def handler(self, topic_rel: str) -> Callable[..., list[Derived]] | None:
        """The ``on_*`` method for a contract topic name (relative), or None."""
        return {
            "joint_states": self.on_joint_states,
            "reference": self.on_reference,
            "command": self.on_command,
            "controller_state": self.on_controller_state,
        }.get(topic_rel)


def _num(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    x = float(v)
    return repr(x) if math.isfinite(x) else "null"


def json_bytes(message: dict[str, Any]) -> bytes:
    """Compact JSON of a derived message (a ``header`` plus numbers and booleans; non-finite
    numbers as null, so it stays valid JSON). Hand-formatted: this runs for every sample."""
    parts = []
    for k, v in message.items():
        if k == "header":
            st = v["stamp"]
            frame = v.get("frame_id", "")
            parts.append(
                f'"header":{{"stamp":{{"sec":{int(st["sec"])},"nsec":{int(st["nsec"])}}},'
                f'"frame_id":{json.dumps(frame) if frame else chr(34) * 2}}}'
            )
        else:
            parts.append(f'"{k}":{_num(v)}')
    return ("{" + ",".join(parts) + "}").encode("utf-8")


# -- parameters ----------------------------------------------------------------------------------


def qualified_parameter(node: str, name: str) -> str:
    """Foxglove parameter name as foxglove_bridge writes it: ``/node.param``."""
    node = node if node.startswith("/") else "/" + node
    return f"{node}.{name}"


def split_parameter(qualified: str, node: str) -> str:
    """``/node.param`` -> ``param``; raises :class:`InputError` for another node's name."""
    prefix = qualified_parameter(node, "")
    if not qualified.startswith(prefix) or len(qualified) == len(prefix):
        raise InputError(f"parameter {qualified!r}: expected a name '{prefix}<parameter>'")
    return qualified[len(prefix) :]


#: ROS parameter kinds (rcl_interfaces/ParameterType names, lower case) this view converts
KINDS = (
    "bool",
    "integer",
    "double",
    "string",
    "bool_array",
    "integer_array",
    "double_array",
    "string_array",
)


def coerce_parameter(kind: str, value: Any, name: str = "value") -> Any:
    """A Foxglove parameter value converted to the declared ROS kind of the parameter.

    JSON cannot tell 100.0 from 100, so an integer is accepted for a double (and lists of them
    for a double array); anything else that does not match the kind raises :class:`InputError`
    naming the parameter (the range checks are the controller's: the set is forwarded)."""

    def bad() -> InputError:
        return InputError(f"parameter {name!r} = {value!r}: expected a {kind.replace('_', ' ')}")

    scalar = kind.removesuffix("_array")
    if kind not in KINDS:
        raise InputError(f"parameter {name!r}: kind {kind!r} cannot be set from Foxglove")

    def one(x: Any) -> Any:
        if scalar == "bool":
            if isinstance(x, bool):
                return x
        elif scalar == "integer":
            if isinstance(x, int) and not isinstance(x, bool):
                return x
            if isinstance(x, float) and x.is_integer():
                return int(x)
        elif scalar == "double":
            if isinstance(x, (int, float)) and not isinstance(x, bool):
                return float(x)
        elif isinstance(x, str):
            return x
        raise bad()

    if kind.endswith("_array"):
        if not isinstance(value, (list, tuple)):
            raise bad()
        return [one(x) for x in value]
    return one(value)
