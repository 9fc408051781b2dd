"""Pure safety checks shared by the nodes (no ROS): command/measurement validation, watchdogs.

Every check here is a plain function or a small state machine over integer nanoseconds, so the
stage host, the controller and any hardware driver can use the same rules, and the rules can be
unit-tested without DDS.

- :func:`check_command` -- a command ``[u1, u2]`` (or ``H`` such pairs, the horizon) is accepted
  only if it has exactly ``2 H`` finite elements with ``|u_j| <= limit`` (normalized input,
  limit <= 1). A refused command never reaches the driver: the host holds zero input and reports
  the reason.
- :func:`check_measurement` -- a ``joint_states`` sample is accepted only if it names
  ``[coarse, fine]`` in that order, has two finite positions, zero or two finite velocities and a
  stamp strictly later than the last accepted one.
- :class:`Watchdog` -- expires after more than ``timeout_periods * period_ns`` without a feed.
- :class:`EStopLatch` -- an emergency stop that stays active until :meth:`EStopLatch.reset`.
- :class:`SampleCounter` -- counts samples lost between stamps (best-effort DDS, dropped samples).
- :func:`clip_into_stop` -- zeroes a fine-stage input that pushes further into its end stop.
- :class:`SafeStops` -- the latched safe stops of the loop's nodes as each one reports them (the
  ``safe_stop`` topic): what holds the trajectory's start gate and refuses goals.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum

from .errors import ConfigurationError
from .spec import param, validate

__all__ = [
    "JOINT_NAMES",
    "CommandCheck",
    "EStopLatch",
    "MeasurementCheck",
    "SafeStopChange",
    "SafeStops",
    "SafetyConfig",
    "SampleCounter",
    "Watchdog",
    "check_command",
    "check_measurement",
    "clip_into_stop",
]

#: joint names of ``joint_states`` in the topic contract, in this order
JOINT_NAMES: tuple[str, str] = ("coarse", "fine")


@dataclass(frozen=True)
class SafetyConfig:
    """Node-side safety limits (declared as node parameters by the stage host and the controller).

    ``watchdog_periods``: the consumer of a periodic input (stage: ``command``; controller:
    ``joint_states``) holds zero input after more than this many control periods without a valid
    one. ``command_limit``: largest accepted ``|u_j|`` of a command (normalized).
    ``stop_margin_m``: the fine stage counts as being at its end stop when ``|y2|`` is within this
    distance of the stroke limit.
    """

    watchdog_periods: int = param(
        3, "control periods without a valid input before output is zeroed", lo=1, hi=1000
    )
    command_limit: float = param(
        1.0, "largest accepted |u| of a command (normalized)", lo=0.0, lo_open=True, hi=1.0
    )
    stop_margin_m: float = param(
        1e-7, "distance from the stroke limit that counts as at the stop", unit="m", lo=0.0
    )

    def __post_init__(self) -> None:
        validate(self)


class CommandCheck(Enum):
    """Outcome of :func:`check_command` (``value`` is the text used in reports)."""

    OK = "ok"
    NOT_FINITE = "not finite"
    WRONG_LENGTH = "wrong length"
    OUT_OF_RANGE = "out of range"


def check_command(data: Sequence[float], limit: float = 1.0, pairs: int = 1) -> CommandCheck:
    """Validate a command ``data = [u1, u2]`` (or ``pairs`` pairs ``[u1, u2, u1', u2', ...]``,
    the horizon of ``conversions``): length ``2 * pairs``, every value finite and within
    ``|u| <= limit``.

    Checks in that order, so ``[nan]`` is ``WRONG_LENGTH`` and ``[nan, 2.0]`` is ``NOT_FINITE``.
    Nothing is clipped: an out-of-range command is refused, not limited (a bad planned pair
    refuses the whole command).
    """
    if pairs < 1 or len(data) != 2 * pairs:
        return CommandCheck.WRONG_LENGTH
    if pairs == 1:
        u1, u2 = float(data[0]), float(data[1])
        if not (math.isfinite(u1) and math.isfinite(u2)):
            return CommandCheck.NOT_FINITE
        if abs(u1) > limit or abs(u2) > limit:
            return CommandCheck.OUT_OF_RANGE
        return CommandCheck.OK
    vals = [float(x) for x in data]
    if not all(math.isfinite(x) for x in vals):
        return CommandCheck.NOT_FINITE
    if any(abs(x) > limit for x in vals):
        return CommandCheck.OUT_OF_RANGE
    return CommandCheck.OK


class MeasurementCheck(Enum):
    """Outcome of :func:`check_measurement` (``value`` is the text used in reports)."""

    OK = "ok"
    WRONG_NAMES = "wrong joint names"
    WRONG_LENGTH = "wrong length"
    NOT_FINITE = "not finite"
    NON_MONOTONIC_STAMP = "non-monotonic stamp"


def check_measurement(
    names: Sequence[str],
    positions: Sequence[float],
    velocities: Sequence[float],
    stamp_ns: int,
    last_stamp_ns: int | None,
) -> MeasurementCheck:
    """Validate one ``joint_states`` sample against the topic contract.

    ``names`` must be exactly :data:`JOINT_NAMES`; ``positions`` [m] two finite values;
    ``velocities`` [m/s] empty (position-only hardware) or two finite values; ``stamp_ns`` strictly
    greater than ``last_stamp_ns`` (the last accepted sample, ``None`` before the first one).
    A repeated stamp is ``NON_MONOTONIC_STAMP`` too: callers that accept re-publications of the
    same sample (lockstep) compare stamps before calling this.
    """
    if tuple(names) != JOINT_NAMES:
        return MeasurementCheck.WRONG_NAMES
    if len(positions) != 2 or len(velocities) not in (0, 2):
        return MeasurementCheck.WRONG_LENGTH
    if not all(math.isfinite(float(v)) for v in positions):
        return MeasurementCheck.NOT_FINITE
    if not all(math.isfinite(float(v)) for v in velocities):
        return MeasurementCheck.NOT_FINITE
    if last_stamp_ns is not None and stamp_ns <= last_stamp_ns:
        return MeasurementCheck.NON_MONOTONIC_STAMP
    return MeasurementCheck.OK


class Watchdog:
    """Expires when more than ``timeout_periods`` periods passed since the last :meth:`feed`.

    Times are integer nanoseconds of any monotonic clock (wall or sim time, as long as feed and
    check use the same one). Before the first feed (and after :meth:`disarm`) the watchdog is
    expired -- a consumer that never got an input holds zero -- but that does not count as a trip.
    ``trips`` counts transitions from fresh to expired, detected by :meth:`expired`.
    """

    def __init__(self, timeout_periods: int, period_ns: int) -> None:
        if isinstance(timeout_periods, bool) or not isinstance(timeout_periods, int):
            raise ConfigurationError(
                f"watchdog timeout_periods = {timeout_periods!r}: expected an integer >= 1"
            )
        if timeout_periods < 1:
            raise ConfigurationError(
                f"watchdog timeout_periods = {timeout_periods}: expected an integer >= 1"
            )
        if isinstance(period_ns, bool) or not isinstance(period_ns, int) or period_ns <= 0:
            raise ConfigurationError(
                f"watchdog period_ns = {period_ns!r}: expected an integer > 0 [ns]"
            )
        self.timeout_periods = timeout_periods
        self.period_ns = period_ns
        self.timeout_ns = timeout_periods * period_ns
        self.trips = 0
        self._last_ns: int | None = None
        self._tripped = False

    @property
    def armed(self) -> bool:
        """True once fed (until :meth:`disarm`)."""
        return self._last_ns is not None

    @property
    def last_feed_ns(self) -> int | None:
        """Time of the last feed [ns], ``None`` if never fed."""
        return self._last_ns

    def feed(self, now_ns: int) -> None:
        """Record a fresh valid input at ``now_ns``."""
        self._last_ns = now_ns
        self._tripped = False

    def expired(self, now_ns: int) -> bool:
        """True if never fed or ``now_ns - last_feed > timeout_periods * period_ns``."""
        if self._last_ns is None:
            return True
        if now_ns - self._last_ns > self.timeout_ns:
            if not self._tripped:
                self._tripped = True
                self.trips += 1
            return True
        return False

    def disarm(self) -> None:
        """Forget the last feed (e.g. on deactivate); the next check is expired without a trip."""
        self._last_ns = None
        self._tripped = False


class EStopLatch:
    """Emergency-stop latch: once tripped, active until :meth:`reset` (never clears by itself)."""

    def __init__(self) -> None:
        self._reason: str | None = None
        self.count = 0

    @property
    def active(self) -> bool:
        """True while latched."""
        return self._reason is not None

    @property
    def reason(self) -> str:
        """Why it was tripped (the first reason since the last reset), ``""`` when inactive."""
        return self._reason or ""

    def trip(self, reason: str) -> bool:
        """Latch with ``reason``; returns True if it was not active before (a new stop)."""
        if self._reason is not None:
            return False
        self._reason = reason or "emergency stop"
        self.count += 1
        return True

    def reset(self) -> bool:
        """Release the latch; returns True if it was active."""
        was = self._reason is not None
        self._reason = None
        return was


class SafeStopChange(Enum):
    """What one report of a node's safe-stop state changed (:meth:`SafeStops.update`)."""

    UNCHANGED = "unchanged"
    LATCHED = "latched"  # this source latched (the first report of its stop)
    RELEASED = "released"  # this source released; others may still be latched
    ALL_RELEASED = "all released"  # this source released and none is latched any more


class SafeStops:
    """The latched safe stops of the loop's nodes, keyed by the reporting node (its name).

    Each node that latches a safe stop (the stage host: travel, speed, loop health, emergency
    stop; the controller: following error, loop health) reports its state on every change: a
    reason while latched, ``""`` when released. A consumer (the trajectory node) holds its start
    gate and refuses goals while :attr:`active`, because a move planned then cannot be executed:
    the stage ignores every command until ``~/reset``.
    """

    def __init__(self) -> None:
        self._latched: dict[str, str] = {}
        self.latches_seen = 0  # reports that latched a source

    @property
    def active(self) -> bool:
        """True while any source reports a latched safe stop."""
        return bool(self._latched)

    @property
    def latched(self) -> dict[str, str]:
        """Source -> reason of every latched stop (a copy)."""
        return dict(self._latched)

    def update(self, source: str, reason: str) -> SafeStopChange:
        """Apply one report of ``source``: ``reason`` non-empty = latched, ``""`` = released."""
        was = source in self._latched
        if reason:
            self._latched[source] = reason
            if was:
                return SafeStopChange.UNCHANGED
            self.latches_seen += 1
            return SafeStopChange.LATCHED
        if not was:
            return SafeStopChange.UNCHANGED
        del self._latched[source]
        return SafeStopChange.RELEASED if self._latched else SafeStopChange.ALL_RELEASED

    def summary(self) -> str:
        """``"<source>: <reason>; ..."`` of the latched stops (``""`` when none)."""
        return "; ".join(f"{src}: {why}" for src, why in sorted(self._latched.items()))


class SampleCounter:
    """Counts received, missing and out-of-order periodic samples from their stamps.

    The stream is expected on a grid of ``period_ns``: from the first and the newest stamp,
    ``round((newest - first) / period) + 1`` samples should have arrived; the shortfall of the
    in-order samples received is the number missing (lost to best-effort QoS, queue overflow, a
    stalled publisher). Being computed from the span, it is not fooled by stamp jitter (a late
    sample followed by an early one). A stamp not after the newest one counts as out of order.
    """

    def __init__(self, period_ns: int) -> None:
        if isinstance(period_ns, bool) or not isinstance(period_ns, int) or period_ns <= 0:
            raise ConfigurationError(
                f"sample counter period_ns = {period_ns!r}: expected an integer > 0 [ns]"
            )
        self.period_ns = period_ns
        self.received = 0  # in order
        self.lost = 0
        self.out_of_order = 0
        self._first: int | None = None
        self._last = 0

    def update(self, stamp_ns: int) -> int:
        """Record a sample stamped ``stamp_ns``; return by how much the missing count grew."""
        if self._first is None:
            self._first = self._last = stamp_ns
            self.received = 1
            return 0
        if stamp_ns <= self._last:
            self.out_of_order += 1
            return 0
        self._last = stamp_ns
        self.received += 1
        span = (stamp_ns - self._first + self.period_ns // 2) // self.period_ns
        lost = max(0, span + 1 - self.received)
        grew = max(0, lost - self.lost)
        self.lost = lost
        return grew

    @property
    def loss_fraction(self) -> float:
        """``lost / (lost + received)``, 0 before any sample."""
        total = self.lost + self.received
        return self.lost / total if total else 0.0


def clip_into_stop(u2: float, y2: float, stroke_m: float, margin_m: float = 0.0) -> float:
    """Fine-stage input with the part that pushes further into an end stop removed.

    With ``|y2| >= stroke_m - margin_m`` [m] (y2 relative to the carriage) an input of the same
    sign as ``y2`` is replaced by 0; an input pulling the stage away from the stop passes
    unchanged. Away from the stops ``u2`` is returned as is.
    """
    if stroke_m <= 0.0 or not math.isfinite(stroke_m):
        raise ConfigurationError(f"stroke_m = {stroke_m!r}: expected a finite value > 0 [m]")
    if abs(y2) >= stroke_m - margin_m and u2 * y2 > 0.0:
        return 0.0
    return u2
