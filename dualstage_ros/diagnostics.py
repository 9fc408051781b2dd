"""``/diagnostics`` for every node: loop statistics and one helper that builds the message.

Each node keeps a :class:`LoopStats` (ticks, deadline misses, latency) and fills a
:class:`NodeHealth` from its own state; :func:`health_status` turns that into one
``diagnostic_msgs/DiagnosticStatus`` with a fixed set of keys, and :class:`DiagnosticsPublisher`
publishes a ``DiagnosticArray`` on ``/diagnostics`` (reliable, keep last 10) from a steady-clock
timer at ``rate_hz`` (1 Hz default; wall time, so it also ticks when the node runs on sim time).

Keys of the status (absent when the node does not have the quantity):

======================== =====================================================================
``loop_rate_hz``         loop iterations per second over the last window (wall time) [Hz]
``expected_rate_hz``     the control rate the loop should run at [Hz]
``ticks``                loop iterations since start
``deadline_misses``      periods in which the answer did not arrive in time, since start
``deadline_miss_fraction`` ``deadline_misses / ticks``
``latency_p50_ms``,      state -> command latency over the last window [ms]
``latency_p99_ms``
``watchdog_trips``       input watchdog expirations since start
``watchdog_expired``     ``True`` while the input watchdog holds the output at zero
``saturation_fraction``  fraction of steps with an input at its bound ``|u| >= 1``
``stroke_use``           largest ``|y2| / stroke`` seen (1 = the fine stage hit its stop)
``estop``                the latched emergency-stop reason, ``""`` when released
``refused.<reason>``     refused inputs by reason (e.g. ``refused.not finite``)
``dropped_samples``      samples lost between received stamps (best effort, queue overflow)
``driver.<key>``         the stage driver's own ``status()`` entries
======================== =====================================================================

Level: ERROR while an emergency stop is latched or an error is listed, WARN while the watchdog
holds zero, after refused inputs in the last window or when a warning is listed, else OK.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import IntEnum
from typing import TYPE_CHECKING, Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

if TYPE_CHECKING:  # pragma: no cover
    from rclpy.node import Node

__all__ = [
    "DiagnosticsPublisher",
    "Level",
    "LoopStats",
    "LoopWindow",
    "NodeHealth",
    "build_array",
    "health_status",
    "status_values",
]

DIAGNOSTICS_TOPIC = "/diagnostics"
_MAX_LATENCY_SAMPLES = 20_000  # per window; bounded so a stalled snapshot cannot grow memory


class Level(IntEnum):
    """``DiagnosticStatus.level`` values."""

    OK = 0
    WARN = 1
    ERROR = 2
    STALE = 3


@dataclass(frozen=True)
class LoopWindow:
    """Loop statistics of one window (between two :meth:`LoopStats.snapshot` calls)."""

    rate_hz: float  # ticks in the window / window length [Hz]; nan if the window is empty
    ticks: int  # since start
    misses: int  # since start
    miss_fraction: float  # misses / ticks since start (0 before the first tick)
    window_ticks: int
    window_misses: int
    latency_p50_ms: float  # nan without latency samples in the window
    latency_p99_ms: float
    latency_max_ms: float


class LoopStats:
    """Counts loop ticks, deadline misses and latencies; windowed rate and percentiles.

    Pure bookkeeping on integer nanoseconds of a wall clock (``time.monotonic_ns``); call
    :meth:`tick` once per loop iteration, :meth:`miss` for each missed deadline, :meth:`latency`
    with a measured latency, and :meth:`snapshot` when publishing diagnostics.
    """

    def __init__(self) -> None:
        self.ticks = 0
        self.misses = 0
        self._win_start: int | None = None
        self._win_ticks = 0
        self._win_misses = 0
        self._lat: list[int] = []

    def tick(self, now_ns: int) -> None:
        """One loop iteration at ``now_ns``."""
        if self._win_start is None:
            self._win_start = now_ns
        self.ticks += 1
        self._win_ticks += 1

    def miss(self, count: int = 1) -> None:
        """``count`` missed deadlines."""
        self.misses += count
        self._win_misses += count

    def latency(self, latency_ns: int) -> None:
        """Record one latency sample [ns] (kept until the next snapshot, bounded)."""
        if len(self._lat) < _MAX_LATENCY_SAMPLES:
            self._lat.append(latency_ns)

    def snapshot(self, now_ns: int) -> LoopWindow:
        """Statistics of the window since the previous snapshot; starts a new window."""
        elapsed = (now_ns - self._win_start) if self._win_start is not None else 0
        rate = self._win_ticks / (elapsed * 1e-9) if elapsed > 0 else math.nan
        lat = sorted(self._lat)
        p50 = _percentile(lat, 0.50) * 1e-6
        p99 = _percentile(lat, 0.99) * 1e-6
        mx = lat[-1] * 1e-6 if lat else math.nan
        win = LoopWindow(
            rate_hz=rate,
            ticks=self.ticks,
            misses=self.misses,
            miss_fraction=self.misses / self.ticks if self.ticks else 0.0,
            window_ticks=self._win_ticks,
            window_misses=self._win_misses,
            latency_p50_ms=p50,
            latency_p99_ms=p99,
            latency_max_ms=mx,
        )
        self._win_start = now_ns if self._win_start is not None else None
        self._win_ticks = 0
        self._win_misses = 0
        self._lat = []
        return win


def _percentile(sorted_values: Sequence[int], q: float) -> float:
    """Nearest-rank percentile of already sorted values (nan when empty)."""
    if not sorted_values:
        return math.nan
    k = min(len(sorted_values) - 1, max(0, math.ceil(q * len(sorted_values)) - 1))
    return float(sorted_values[k])


@dataclass
class NodeHealth:
    """What a node reports; leave a field ``None`` (or empty) when the node does not have it."""

    loop: LoopWindow | None = None
    expected_rate_hz: float | None = None
    watchdog_trips: int | None = None
    watchdog_expired: bool | None = None
    saturation_fraction: float | None = None
    stroke_use: float | None = None
    estop: str | None = None
    refused: Mapping[str, int] = field(default_factory=dict)
    refused_in_window: int = 0
    dropped_samples: int | None = None
    driver_status: Mapping[str, str] = field(default_factory=dict)
    extra: Mapping[str, Any] = field(default_factory=dict)
    errors: Sequence[str] = ()
    warnings: Sequence[str] = ()


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "True" if v else "False"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.6g}"
    return str(v)


def health_values(health: NodeHealth) -> dict[str, str]:
    """The key/value pairs of a :class:`NodeHealth` (keys as in the module docstring)."""
    out: dict[str, str] = {}
    if health.loop is not None:
        w = health.loop
        out["loop_rate_hz"] = _fmt(w.rate_hz)
        out["ticks"] = _fmt(w.ticks)
        out["deadline_misses"] = _fmt(w.misses)
        out["deadline_miss_fraction"] = _fmt(w.miss_fraction)
        if not math.isnan(w.latency_p50_ms):
            out["latency_p50_ms"] = _fmt(w.latency_p50_ms)
            out["latency_p99_ms"] = _fmt(w.latency_p99_ms)
            out["latency_max_ms"] = _fmt(w.latency_max_ms)
    if health.expected_rate_hz is not None:
        out["expected_rate_hz"] = _fmt(float(health.expected_rate_hz))
    if health.watchdog_trips is not None:
        out["watchdog_trips"] = _fmt(health.watchdog_trips)
    if health.watchdog_expired is not None:
        out["watchdog_expired"] = _fmt(health.watchdog_expired)
    if health.saturation_fraction is not None:
        out["saturation_fraction"] = _fmt(float(health.saturation_fraction))
    if health.stroke_use is not None:
        out["stroke_use"] = _fmt(float(health.stroke_use))
    if health.estop is not None:
        out["estop"] = health.estop
    for reason, count in health.refused.items():
        out[f"refused.{reason}"] = _fmt(count)
    if health.dropped_samples is not None:
        out["dropped_samples"] = _fmt(health.dropped_samples)
    for k, v in health.driver_status.items():
        out[f"driver.{k}"] = str(v)
    for k, v in health.extra.items():
        out[str(k)] = _fmt(v)
    return out


def health_level(health: NodeHealth) -> tuple[Level, str]:
    """Level and one-line message of a :class:`NodeHealth` (rules in the module docstring)."""
    if health.estop:
        return Level.ERROR, f"emergency stop: {health.estop}"
    if health.errors:
        return Level.ERROR, "; ".join(health.errors)
    warn: list[str] = list(health.warnings)
    if health.watchdog_expired:
        warn.insert(0, "input watchdog expired: output held at zero")
    if health.refused_in_window:
        warn.append(f"{health.refused_in_window} input(s) refused")
    if warn:
        return Level.WARN, "; ".join(warn)
    return Level.OK, "ok"


def health_status(name: str, health: NodeHealth, hardware_id: str = "") -> DiagnosticStatus:
    """One ``DiagnosticStatus`` named ``name`` (use the node's fully qualified name)."""
    level, message = health_level(health)
    return make_status(name, level, message, health_values(health), hardware_id)


def make_status(
    name: str,
    level: Level,
    message: str,
    values: Mapping[str, str],
    hardware_id: str = "",
) -> DiagnosticStatus:
    """A ``DiagnosticStatus`` from plain values (level stored as the message's byte)."""
    st = DiagnosticStatus()
    st.level = bytes([int(level)])
    st.name = name
    st.message = message
    st.hardware_id = hardware_id
    st.values = [KeyValue(key=k, value=v) for k, v in values.items()]
    return st


def build_array(statuses: Sequence[DiagnosticStatus], stamp: Any = None) -> DiagnosticArray:
    """A ``DiagnosticArray`` of ``statuses``; ``stamp`` is a ``builtin_interfaces/Time``."""
    arr = DiagnosticArray()
    if stamp is not None:
        arr.header.stamp = stamp
    arr.status = list(statuses)
    return arr


def status_values(status: DiagnosticStatus) -> dict[str, str]:
    """The key/value pairs of a received status as a dict (for tests, benches, tools)."""
    return {kv.key: kv.value for kv in status.values}


def status_level(status: DiagnosticStatus) -> Level:
    """The level of a received status as :class:`Level`."""
    raw = status.level
    return Level(raw[0] if isinstance(raw, (bytes, bytearray)) else int(raw))


class DiagnosticsPublisher:
    """Publishes ``collect()`` on ``/diagnostics`` every ``1 / rate_hz`` s of wall (steady) time.

    ``collect`` returns the node's statuses (usually ``[health_status(node_name, health)]``).
    The header stamp is the node clock's time (sim time when the node uses sim time). An
    exception raised by ``collect`` is logged and reported as an ERROR status instead of killing
    the node.
    """

    def __init__(
        self,
        node: Node,
        collect: Callable[[], Sequence[DiagnosticStatus]],
        rate_hz: float = 1.0,
    ) -> None:
        from rclpy.clock import Clock
        from rclpy.clock_type import ClockType
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

        if not (math.isfinite(rate_hz) and 0.0 < rate_hz <= 100.0):
            from .core.errors import ConfigurationError

            raise ConfigurationError(
                f"diagnostics rate_hz = {rate_hz!r}: expected a finite value in (0, 100] [Hz]"
            )
        self._node = node
        self._collect = collect
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE
        )
        self._pub = node.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, qos)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._timer = node.create_timer(1.0 / rate_hz, self.publish_now, clock=self._steady)
        self.published = 0

    def publish_now(self) -> None:
        """Collect and publish one ``DiagnosticArray`` now."""
        try:
            statuses = list(self._collect())
        except Exception as exc:  # a diagnostics bug must not stop the node
            self._node.get_logger().error(f"diagnostics collection failed: {exc!r}")
            statuses = [
                make_status(
                    self._node.get_fully_qualified_name(),
                    Level.ERROR,
                    f"diagnostics collection failed: {exc!r}",
                    {},
                )
            ]
        arr = build_array(statuses, self._node.get_clock().now().to_msg())
        self._pub.publish(arr)
        self.published += 1

    def destroy(self) -> None:
        """Remove the timer and the publisher from the node."""
        self._node.destroy_timer(self._timer)
        self._node.destroy_publisher(self._pub)
