"""Motion safety envelope (no ROS): travel limits, following-error and loop-health trips.

The checks a servo drive runs (CiA 402 software position limits, following-error window,
ros2_control joint limits), as small pure classes the nodes and the offline simulator share:

- :class:`TravelLimits` -- soft travel limits ``[min_m, max_m]`` of the coarse stage and so of the
  end point. :meth:`TravelLimits.check_target` refuses a target outside them before anything is
  planned; :meth:`TravelLimits.check_position` checks a *measured* position (a hardware driver
  may not be trusted): outside is a latched safe stop at the stage.
- :class:`FollowingErrorMonitor` -- latches when ``|e| = |r - (y1 + y2)|`` stays beyond a window
  for ``time_s``: one window while the reference moves (and for ``settle_s`` after it stops),
  a tighter one at rest; optionally (``coarse_m``) when the coarse error ``|r - y1|`` -- what
  the fine stage absorbs -- nears the fine stroke: the end-point error only grows once the fine
  stage is at its stop, so only this window trips before it gets there.
- :class:`LoopHealthMonitor` -- latches when more than ``max_fraction`` of the last ``window``
  control periods were missed deadlines or overruns.
- :func:`reference_limits` -- the largest velocity and acceleration the time-optimal reference
  can reach: consequences of the model and of ``alpha`` (``v_max = alpha b / a``,
  ``a_max = alpha b``), reported with the move time in the plan and the logs.
- :func:`check_work` -- bounded work: a run of more than ``max_samples`` samples is refused with a
  reason naming the quantity, its value and the limit (memory and time grow with the samples).

Every trip carries a reason text naming the value and the limit; it stays latched until
``reset`` is called *and* the cause is gone (``reset`` returns the reason it refuses).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

from .errors import ConfigurationError
from .model import StageModel
from .spec import param, validate

__all__ = [
    "FollowingErrorConfig",
    "FollowingErrorMonitor",
    "LimitsConfig",
    "LoopHealthConfig",
    "LoopHealthMonitor",
    "MonitorResult",
    "ReferenceLimits",
    "StopConfig",
    "TravelCheck",
    "TravelConfig",
    "TravelLimits",
    "check_work",
    "move_peaks",
    "reference_limits",
    "stop_input",
]


# ---------------------------------------------------------------------------------------------
# configuration


@dataclass(frozen=True)
class TravelConfig:
    """Soft travel limits of the coarse stage and the end point ``y1 + y2`` [m]."""

    min_m: float = param(
        -0.1, "lower soft travel limit of the coarse stage and the end point", unit="m"
    )
    max_m: float = param(
        0.1, "upper soft travel limit of the coarse stage and the end point", unit="m"
    )
    margin_m: float = param(
        0.001,
        "tolerance of the measured-position check beyond the limits (the coarse stage sits up to "
        "the fine stroke off the end point, and may overshoot a target on the limit)",
        unit="m",
        lo=0.0,
        hi=1.0,
    )
    max_speed_mps: float = param(
        10.0,
        "largest plausible measured coarse speed |y1(k) - y1(k-1)| / dt (the reference stays "
        "below alpha b1/a1 = 4.6 m/s): beyond it the measurement is not believed (safe stop)",
        unit="m/s",
        lo=0.0,
        lo_open=True,
    )

    def __post_init__(self) -> None:
        validate(self, "travel.")
        if not self.min_m < self.max_m:
            raise ConfigurationError(
                f"travel.min_m = {self.min_m!r}, travel.max_m = {self.max_m!r}: expected "
                "min_m < max_m [m]"
            )


@dataclass(frozen=True)
class FollowingErrorConfig:
    """Following-error trip: ``|e| > window`` for ``time_s`` latches a safe stop (docs/hardware.md
    sizes the windows from the measured nominal errors)."""

    moving_m: float = param(
        0.002,
        "end-point following-error window while the reference moves (and for settle_s after)",
        unit="m",
        lo=0.0,
        lo_open=True,
    )
    rest_m: float = param(
        0.002,
        "end-point following-error window with the reference at rest (after settle_s, once the "
        "error has stayed within it for settle_s)",
        unit="m",
        lo=0.0,
        lo_open=True,
    )
    coarse_m: float = param(
        0.0,
        "coarse-stage window on |r - y1| (what the fine stage must absorb): set below the fine "
        "stroke to trip before the fine stage reaches its stop; 0 = off",
        unit="m",
        lo=0.0,
    )
    time_s: float = param(
        0.0004,
        "time the error must stay beyond a window before the trip (0 = first sample)",
        unit="s",
        lo=0.0,
        hi=10.0,
    )
    settle_s: float = param(
        0.1,
        "time after the reference stops during which the moving window still applies",
        unit="s",
        lo=0.0,
        hi=60.0,
    )
    enabled: bool = param(True, "trip on a following error")

    def __post_init__(self) -> None:
        validate(self, "following_error.")


@dataclass(frozen=True)
class LoopHealthConfig:
    """Loop-health trip: too many missed deadlines / overruns in a sliding window."""

    window: int = param(
        500, "sliding window of control periods the fraction is taken over", lo=10, hi=1_000_000
    )
    max_fraction: float = param(
        0.5,
        "largest fraction of missed or overrun periods in the window before the trip",
        lo=0.0,
        lo_open=True,
        hi=1.0,
    )
    enabled: bool = param(True, "trip on a broken real-time loop (realtime only)")

    def __post_init__(self) -> None:
        validate(self, "loop_health.")


@dataclass(frozen=True)
class StopConfig:
    """How a latched safe stop drives the stages (:func:`stop_input`).

    ``quick_stop`` (CiA 402 quick stop): the coarse stage is braked to rest and held where the
    stop began, ``u1 = clip(-(coarse_kp (y1 - y1_hold) + coarse_kd v1))`` (velocity only where
    the position is not trusted), and the fine stage is brought to its neutral position relative
    to the carriage and held there, ``u2 = clip(-(fine_kp y2 + fine_kd v2))``; ``zero``: zero
    input (the stages coast: ``v/a`` further, e.g. 47 mm from 0.1 m/s for the coarse stage, and a
    moving fine stage coasts into its stop). Discrete-time bound of the brake:
    ``(a1 + b1 coarse_kd) dt < 2`` and ``sqrt(b2 fine_kp) dt < 1`` (the defaults: 500 Hz and up).
    """

    mode: str = param(
        "quick_stop",
        "safe stop: brake and hold the coarse stage, hold the fine stage at neutral; or zero input",
        choices=("quick_stop", "zero"),
    )
    coarse_kd: float = param(
        20.0, "quick stop: coarse brake gain on the coarse velocity", unit="s/m", lo=0.0, hi=1e4
    )
    coarse_kp: float = param(
        1000.0,
        "quick stop: coarse stiffness toward the hold position (where the stop began; only "
        "where the position is trusted: the controller's stops)",
        unit="1/m",
        lo=0.0,
        hi=1e7,
    )
    fine_kp: float = param(
        1000.0, "quick stop: fine-stage stiffness toward neutral", unit="1/m", lo=0.0, hi=1e7
    )
    fine_kd: float = param(
        7.0, "quick stop: fine-stage damping on the fine velocity", unit="s/m", lo=0.0, hi=1e4
    )

    def __post_init__(self) -> None:
        validate(self, "stop.")


def stop_input(
    cfg: StopConfig,
    v1: float,
    y2: float,
    v2: float,
    limit: float = 1.0,
    hold_error_m: float | None = None,
) -> tuple[float, float]:
    """Input ``(u1, u2)`` of a latched safe stop (:class:`StopConfig`) from the measured coarse
    velocity ``v1`` [m/s] and fine position / velocity ``y2`` [m], ``v2`` [m/s] (relative to the
    carriage), each clipped to ``+-limit``::

        u1 = clip(-(coarse_kp (y1 - y1_hold) + coarse_kd v1))
        u2 = clip(-(fine_kp y2 + fine_kd v2))

    ``hold_error_m = y1 - y1_hold`` [m]; ``None`` (the position is not trusted) brakes on the
    velocity only, which creeps at ``F / (b1 coarse_kd)`` under a constant force ``F``
    (normalized). NaN measurements give zero input."""
    if cfg.mode == "zero":
        return 0.0, 0.0
    u1 = -cfg.coarse_kd * v1
    if hold_error_m is not None:
        u1 -= cfg.coarse_kp * hold_error_m
    u2 = -(cfg.fine_kp * y2 + cfg.fine_kd * v2)
    u1 = 0.0 if u1 != u1 else max(-limit, min(limit, u1))
    u2 = 0.0 if u2 != u2 else max(-limit, min(limit, u2))
    return u1, u2


@dataclass(frozen=True)
class LimitsConfig:
    """The motion safety envelope (``limits.*`` of every node, ``/**`` in the YAML)."""

    travel: TravelConfig = field(default_factory=TravelConfig)
    following_error: FollowingErrorConfig = field(default_factory=FollowingErrorConfig)
    loop_health: LoopHealthConfig = field(default_factory=LoopHealthConfig)
    stop: StopConfig = field(default_factory=StopConfig)
    max_samples: int = param(
        1_000_000,
        "largest number of samples (duration x rate; x plants for a sweep) of an offline run "
        "(simulate, sweep: ~1 kB each in memory)",
        lo=1,
        hi=100_000_000,
    )
    max_recorded_samples: int = param(
        20_000_000,
        "largest number of samples of a recorded run (dualstage run: the bag streams to disk, "
        "the report loads ~0.2 kB per sample)",
        lo=1,
        hi=1_000_000_000,
    )

    def __post_init__(self) -> None:
        validate(self)


# ---------------------------------------------------------------------------------------------
# travel


class TravelCheck(Enum):
    """Outcome of a travel check (``value`` is the text used in reports and counters)."""

    OK = "ok"
    NOT_FINITE = "not finite"
    OVERSPEED = "beyond the speed limit"
    BELOW_MIN = "below the lower travel limit"
    ABOVE_MAX = "above the upper travel limit"

    @property
    def ok(self) -> bool:
        return self is TravelCheck.OK


class TravelLimits:
    """Soft travel limits ``[min_m, max_m]`` [m] (:class:`TravelConfig`)."""

    def __init__(self, config: TravelConfig | None = None) -> None:
        self.config = config if config is not None else TravelConfig()
        self.min_m = self.config.min_m
        self.max_m = self.config.max_m

    def check(self, position_m: float) -> TravelCheck:
        """``min_m <= position_m <= max_m`` (NaN/inf is ``NOT_FINITE``)."""
        p = float(position_m)
        if not math.isfinite(p):
            return TravelCheck.NOT_FINITE
        if p < self.min_m:
            return TravelCheck.BELOW_MIN
        if p > self.max_m:
            return TravelCheck.ABOVE_MAX
        return TravelCheck.OK

    check_target = check

    def check_position(self, y1_m: float, y2_m: float) -> tuple[TravelCheck, str, float]:
        """A measured state: the coarse position ``y1`` and the end point ``y1 + y2`` [m] within
        ``[min_m - margin_m, max_m + margin_m]``.

        Returns ``(result, which, value)``: ``which`` is ``"coarse position"`` or
        ``"end point"``, the first one outside (``value`` its position), or ``(OK, "", 0)``.
        """
        lo = self.min_m - self.config.margin_m
        hi = self.max_m + self.config.margin_m
        for which, value in (("coarse position", y1_m), ("end point", y1_m + y2_m)):
            p = float(value)
            if not math.isfinite(p):
                return TravelCheck.NOT_FINITE, which, p
            if p < lo:
                return TravelCheck.BELOW_MIN, which, p
            if p > hi:
                return TravelCheck.ABOVE_MAX, which, p
        return TravelCheck.OK, "", 0.0

    def inside(self, y1_m: float, y2_m: float) -> bool:
        """Fast path of :meth:`check_position` (the stage host calls it for every sample)."""
        lo = self.min_m - self.config.margin_m
        hi = self.max_m + self.config.margin_m
        return lo <= y1_m <= hi and lo <= y1_m + y2_m <= hi

    def check_speed(self, dy1_m: float, dt_s: float) -> str:
        """``""`` if ``|dy1| / dt <= max_speed_mps``, else the reason (a position jump or a
        runaway the loop cannot have commanded)."""
        if dt_s <= 0.0:
            return ""
        speed = abs(dy1_m) / dt_s
        if speed <= self.config.max_speed_mps:
            return ""
        return (
            f"measured coarse speed {speed:.6g} m/s beyond travel.max_speed_mps = "
            f"{self.config.max_speed_mps:g} m/s (position step {dy1_m:.6g} m in {dt_s:.6g} s)"
        )

    def reason(self, what: str, value: float, result: TravelCheck) -> str:
        """Text naming the quantity, its value and the limit, e.g.
        ``"target 1 m above the upper travel limit travel.max_m = 0.1 m"``."""
        if result is TravelCheck.NOT_FINITE:
            return f"{what} {value!r} is not finite"
        limit = "travel.max_m" if result is TravelCheck.ABOVE_MAX else "travel.min_m"
        lim = self.max_m if result is TravelCheck.ABOVE_MAX else self.min_m
        text = f"{what} {value:.9g} m {result.value} {limit} = {lim:g} m"
        if what.startswith("measured"):
            text += f" (+- travel.margin_m = {self.config.margin_m:g} m)"
        return text

    def require(self, what: str, value: float) -> None:
        """Raise :class:`ConfigurationError` with :meth:`reason` if ``value`` is outside."""
        res = self.check(value)
        if not res.ok:
            raise ConfigurationError(self.reason(what, value, res))


# ---------------------------------------------------------------------------------------------
# reference limits


@dataclass(frozen=True)
class ReferenceLimits:
    """Bounds of the reference: speed [m/s], acceleration [m/s^2] (module doc, eq 1)."""

    max_velocity_mps: float  # alpha b / a: terminal speed of a bang arc (never reached)
    max_acceleration_mps2: float  # 2 alpha b: bound of |b u - a v| with |v| < alpha b / a
    alpha: float


def reference_limits(model: StageModel, alpha: float) -> ReferenceLimits:
    """Bounds of the time-optimal reference of ``y'' + a y' = b u`` with ``|u| <= alpha``::

    |v_r| < alpha b / a                    (terminal speed of an arc)
    |a_r| = |b u - a v_r| < 2 alpha b      (largest right after a switch, at speed |v_r|)

    A rest-to-rest move reaches the peak speed ``|v_s|`` at its switch and the peak
    acceleration ``alpha b + a |v_s|`` just after it (:func:`move_peaks`).
    """
    a, b = float(model.a), float(model.b)
    if not (a > 0.0 and b > 0.0 and math.isfinite(a) and math.isfinite(b)):
        raise ConfigurationError(f"model (a, b) = ({a!r}, {b!r}): expected finite values > 0")
    if not 0.0 < alpha <= 1.0:
        raise ConfigurationError(f"alpha = {alpha!r}: expected a finite value in (0, 1]")
    big_b = alpha * b
    return ReferenceLimits(big_b / a, 2.0 * big_b, float(alpha))


def move_peaks(seg: Any) -> tuple[float, float]:
    """Peak speed [m/s] and peak acceleration [m/s^2] of a planned move (a
    :class:`~dualstage_ros.core.trajectory.BangBangSegment`): the largest of ``|v|`` and
    ``|b u - a v|`` at its start, its switch and the end of its first arc."""
    if seg.t_final <= seg.t_start:
        return 0.0, 0.0
    v_peak = max(abs(seg.v0), abs(seg.v_switch))
    acc = max(
        abs(seg.b * seg.u_first - seg.a * seg.v0),
        abs(seg.b * seg.u_first - seg.a * seg.v_switch),
        abs(seg.b * seg.u_second - seg.a * seg.v_switch),
    )
    return v_peak, acc


# ---------------------------------------------------------------------------------------------
# monitors


class MonitorResult(Enum):
    """Outcome of one monitor update (``value`` is the report text)."""

    OK = "ok"
    BEYOND = "beyond the window"  # counting towards a trip
    TRIPPED = "tripped"  # latched by this update
    LATCHED = "latched"  # latched before


class FollowingErrorMonitor:
    """Following-error window (:class:`FollowingErrorConfig`), latched.

    :meth:`update` takes the sample time ``t_ns`` [ns], the error ``e`` [m] and whether the
    reference moves. The window is ``moving_m`` while it moves and for ``settle_s`` after it
    stopped, else ``rest_m``. ``|e|`` beyond the window at every sample over ``time_s`` latches:
    :attr:`reason` names the value and the limit. :meth:`reset` releases only when the last
    ``|e|`` is within the window that applies then.
    """

    def __init__(self, config: FollowingErrorConfig | None = None) -> None:
        self.config = config if config is not None else FollowingErrorConfig()
        self.latched = False
        self.reason = ""
        self.value_m = 0.0  # |e| at the trip
        self.limit_m = 0.0  # window at the trip
        self.trips = 0
        self.max_abs_m = 0.0  # largest |e| seen (diagnostics: headroom)
        self.max_coarse_m = 0.0  # largest |r - y1| seen
        self._last_c = 0.0
        self._since: int | None = None  # first sample beyond the window of the current run
        self._moved_ns: int | None = None  # last time the reference moved
        self._settled = False  # |e| within rest_m for settle_s since the reference stopped
        self._within_ns: int | None = None  # since when |e| is within rest_m (at rest)
        self._last_e = 0.0
        self._last_window = self.config.rest_m

    def window_at(self, t_ns: int, moving: bool, error_m: float = 0.0) -> float:
        """The window [m] that applies at ``t_ns`` (``moving``: the reference moves): the moving
        window while it moves and for ``settle_s`` after, and from then on until the error has
        stayed within the rest window for ``settle_s`` (the stage has arrived and settled: a
        late stage or an overshoot on arrival is no rest error); the rest window after that."""
        cfg = self.config
        if moving:
            self._moved_ns = t_ns
            self._settled = False
            self._within_ns = None
            return cfg.moving_m
        if self._moved_ns is not None and t_ns - self._moved_ns <= cfg.settle_s * 1e9:
            return cfg.moving_m
        if not self._settled:
            if not abs(error_m) <= cfg.rest_m:
                self._within_ns = None
                return cfg.moving_m
            if self._within_ns is None:
                self._within_ns = t_ns
            if t_ns - self._within_ns < cfg.settle_s * 1e9:
                return cfg.moving_m
            self._settled = True
        return cfg.rest_m

    def update(
        self, t_ns: int, error_m: float, moving: bool, coarse_error_m: float = 0.0
    ) -> MonitorResult:
        """One sample: end-point error ``e = r - (y1 + y2)`` and coarse error ``r - y1`` [m] at
        ``t_ns`` [ns]; see the class doc. A NaN error counts as beyond the window."""
        cfg = self.config
        window = self.window_at(t_ns, moving, error_m)
        ae = abs(error_m)
        ac = abs(coarse_error_m)
        self._last_e = error_m
        self._last_c = coarse_error_m
        self._last_window = window
        if ae > self.max_abs_m:
            self.max_abs_m = ae
        if ac > self.max_coarse_m:
            self.max_coarse_m = ac
        if self.latched:
            return MonitorResult.LATCHED
        if not cfg.enabled:
            return MonitorResult.OK
        coarse_bad = cfg.coarse_m > 0.0 and not ac <= cfg.coarse_m
        if ae <= window and not coarse_bad:  # NaN is not <= : counts as beyond
            self._since = None
            return MonitorResult.OK
        if self._since is None:
            self._since = t_ns
        if t_ns - self._since < cfg.time_s * 1e9:
            return MonitorResult.BEYOND
        self.latched = True
        self.trips += 1
        if not ae <= window:
            what, value, limit = "following error |e|", ae, window
            kind = (
                "following_error.moving_m" if window == cfg.moving_m else "following_error.rest_m"
            )
        else:
            what, value, limit = "coarse following error |r - y1|", ac, cfg.coarse_m
            kind = "following_error.coarse_m"
        self.value_m = value
        self.limit_m = limit
        self.reason = (
            f"{what} = {value:.6g} m beyond {kind} = {limit:g} m for "
            f"{(t_ns - self._since) * 1e-9:.6g} s (following_error.time_s = {cfg.time_s:g} s)"
        )
        return MonitorResult.TRIPPED

    def reset(self) -> str | None:
        """Release the latch if the last ``|e|`` is within the window; else return why not."""
        if not self.latched:
            return None
        ae = abs(self._last_e)
        if not ae <= self._last_window:
            return (
                f"following error |e| = {ae:.6g} m still beyond the window {self._last_window:g} m"
            )
        c = self.config.coarse_m
        if c > 0.0 and not abs(self._last_c) <= c:
            return (
                f"coarse following error |r - y1| = {abs(self._last_c):.6g} m still beyond "
                f"following_error.coarse_m = {c:g} m"
            )
        self.latched = False
        self.reason = ""
        self._since = None
        return None


class LoopHealthMonitor:
    """Sliding-window loop supervision (:class:`LoopHealthConfig`), latched.

    :meth:`update` records one control period: ``bad`` periods (a missed deadline or an
    overrun) count; the trip latches as soon as more than ``max_fraction x window`` of the last
    ``window`` periods are bad -- before the window has filled if the loop is that broken (a
    trip the full window would give anyway: those periods are still in it then; a loop that
    misses every period trips after ``max_fraction x window`` periods, not ``window``). Memory
    is the window (a deque of booleans). :meth:`reset` releases only when the
    fraction over the periods since the trip is back within the limit (at least a full window of
    them: the loop must have run healthily for a window).
    """

    def __init__(self, config: LoopHealthConfig | None = None) -> None:
        self.config = config if config is not None else LoopHealthConfig()
        self._win: deque[bool] = deque(maxlen=self.config.window)
        self._bad = 0
        self.latched = False
        self.reason = ""
        self.value = 0.0  # bad fraction at the trip
        self.trips = 0
        self.worst_fraction = 0.0

    @property
    def fraction(self) -> float:
        """Bad fraction over the periods in the window (0 when empty)."""
        n = len(self._win)
        return self._bad / n if n else 0.0

    @property
    def full(self) -> bool:
        return len(self._win) == self._win.maxlen

    def update(self, bad: int | bool, periods: int = 1) -> MonitorResult:
        """Record ``periods`` control periods of which ``bad`` were missed/overrun."""
        nbad = int(bad)
        for i in range(max(1, periods)):
            b = i < nbad
            win = self._win
            if len(win) == win.maxlen and win[0]:
                self._bad -= 1
            win.append(b)
            if b:
                self._bad += 1
        frac = self.fraction
        if self.full and frac > self.worst_fraction:
            self.worst_fraction = frac
        if self.latched:
            return MonitorResult.LATCHED
        window = self.config.window
        if not self.config.enabled or self._bad <= self.config.max_fraction * window:
            return MonitorResult.OK
        seen = len(self._win)
        frac = self._bad / window  # of the window (the periods not seen yet are not bad)
        self.latched = True
        self.trips += 1
        self.value = frac
        self.reason = (
            f"loop health: {self._bad} of the last {seen} periods missed or overrun, "
            f"{frac:.1%} of the {window}-period window, beyond "
            f"loop_health.max_fraction = {self.config.max_fraction:g}"
        )
        self._win.clear()
        self._bad = 0
        return MonitorResult.TRIPPED

    def reset(self) -> str | None:
        """Release if a full healthy window passed since the trip; else return why not."""
        if not self.latched:
            return None
        if not self.full:
            return (
                f"loop health: only {len(self._win)} of {self.config.window} periods observed "
                "since the trip (a full healthy window is needed)"
            )
        if self.fraction > self.config.max_fraction:
            return (
                f"loop health: still {self.fraction:.1%} missed or overrun, beyond "
                f"loop_health.max_fraction = {self.config.max_fraction:g}"
            )
        self.latched = False
        self.reason = ""
        return None


# ---------------------------------------------------------------------------------------------
# bounded work


def check_work(what: str, samples: float, max_samples: int) -> int:
    """``samples`` as an int if ``0 < samples <= max_samples``, else :class:`ConfigurationError`
    naming ``what`` (e.g. ``"simulate: duration x control rate"``), the value and the limit."""
    if not math.isfinite(samples) or samples > max_samples:
        raise ConfigurationError(
            f"{what} = {samples:.6g} samples: expected at most limits.max_samples = "
            f"{max_samples} (memory and time grow with the samples; shorten the run or the "
            "move, or raise limits.max_samples)"
        )
    return int(samples)
