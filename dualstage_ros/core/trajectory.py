"""Time-optimal bang-bang reference for ``y'' + a y' = b u``, ``|u| <= alpha`` (paper section 3).

Notation: ``B = alpha * b`` is the derated acceleration bound [m/s^2], ``x = y - target`` the
position relative to the target [m], ``v = y'`` [m/s]. Under a constant input ``u`` (``c = b u``)
the exact solution over an interval ``tau`` is

    v(tau) = c/a + (v_i - c/a) e^{-a tau}
    y(tau) = y_i + (c/a) tau - (v_i - c/a) expm1(-a tau) / a

Switching function (eq 7 with ``b`` replaced by ``B``; ``u = -alpha sgn(s)``)::

    s(x, v) = x + v/a - sgn(v) (B/a^2) ln(1 + a|v|/B)

``s = 0`` is the set of states that reach ``(x, v) = (0, 0)`` with one arc ``u = -alpha sgn(v)``.
From any state the time-optimal input has at most one switch (real poles 0 and -a): first
``u = sigma alpha`` with ``sigma = -sgn(s)``, then ``u = -sigma alpha`` along ``s = 0``.
Eliminating time on both arcs gives the switch speed ``w = |v_s|`` in closed form::

    p = sigma a v0 / B,   z = sigma a (a x0 + v0) / B
    q = a w / B = sqrt(1 - (1 - p) e^z) = sqrt(-expm1(z) + p e^z)
    t_1 = (ln(1 + q) - z) / a        (first arc),   t_2 = ln(1 + q) / a   (second arc)

For a rest-to-rest move of length ``x_f`` (``x0 = -x_f``, ``v0 = 0``) this is eq 8 corrected
(ERRATA.md) ``t_s = -(1/a) ln(1 - sqrt(1 - exp(-(a^2/B) x_f)))``, eq 12
``t_f = t_s + (1/a) ln(1 + (a/B) v(t_s))`` and the identity ``t_f = 2 t_s - a x_f / B``.
The second arc is evaluated backward from the target, so the reference ends exactly on it:
``x(r) = (c_2/a^2)(expm1(a r) - a r)``, ``v(r) = -(c_2/a) expm1(a r)`` with ``r = t_f - t``.

See docs/trajectory.md for the derivation.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import ConfigurationError, InputError
from .limits import TravelLimits
from .model import StageModel
from .spec import param, validate

__all__ = [
    "BangBangSegment",
    "RefSample",
    "ReferenceGenerator",
    "ReplanResult",
    "TrajectoryConfig",
    "final_time",
    "plan_move",
    "switching_function",
    "switching_time",
]

FloatArray = NDArray[np.float64]
_EPS = 2.220446049250313e-16  # float64 machine epsilon


@dataclass(frozen=True)
class TrajectoryConfig:
    """Reference generator configuration (ROS node ``trajectory_generator``)."""

    alpha: float = param(
        0.9,
        "derating of the input bound for the reference: |u| <= alpha (1 = time-optimal)",
        lo=0.0,
        hi=1.0,
        lo_open=True,
    )
    start_position_m: float = param(
        0.0, "reference position at rest before the first move", unit="m"
    )
    targets_m: tuple[float, ...] = param(
        (0.005,), "targets reached one after the other (each rest-to-rest)", unit="m"
    )
    dwell_s: float = param(0.0, "rest between consecutive queued moves", unit="s", lo=0.0)

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True, slots=True)
class RefSample:
    """Reference at one time: position [m], velocity [m/s], acceleration [m/s^2]."""

    position: float
    velocity: float
    acceleration: float


class ReplanResult(Enum):
    """Outcome of :meth:`ReferenceGenerator.set_goal`."""

    ACCEPTED = "accepted"  # a new time-optimal move was planned from the reference state at t
    ON_COURSE = "on_course"  # the move under way already ends at the target (later moves dropped)
    ALREADY_THERE = "already_there"  # reference at rest at the target at t (later moves dropped)
    REJECTED_NOT_FINITE = "rejected_not_finite"  # target or time NaN/inf: nothing changed
    REJECTED_IN_PAST = "rejected_in_past"  # t before t0 or before the last set_goal: unchanged
    REJECTED_OUT_OF_TRAVEL = "rejected_out_of_travel"  # outside the travel limits: unchanged

    @property
    def ok(self) -> bool:
        """True when the goal is now the reference's final target."""
        return self in (ReplanResult.ACCEPTED, ReplanResult.ON_COURSE, ReplanResult.ALREADY_THERE)


# ---------------------------------------------------------------------------------------------
# input checks


def _real(name: str, value: Any, unit: str = "", err: type[Exception] = InputError) -> float:
    """``value`` as a finite Python float, else ``err`` naming ``name``."""
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
        value, (bool, np.bool_)
    )
    if ok:
        f = float(value)
        if math.isfinite(f):
            return f
    u = f" [{unit}]" if unit else ""
    raise err(f"{name} = {value!r}: expected a finite real scalar{u}")


def _alpha(alpha: Any) -> float:
    f = _real("alpha", alpha)
    if not 0.0 < f <= 1.0:
        raise InputError(f"alpha = {alpha!r}: expected a finite value in (0, 1]")
    return f


def _model(model: Any) -> tuple[float, float]:
    """``(a, b)`` of a stage model, checked finite and > 0."""
    out = []
    for name, unit in (("a", "1/s"), ("b", "m/s^2")):
        v = getattr(model, name, None)
        try:
            f = _real(f"model.{name}", v, unit)
        except InputError:
            f = math.nan
        if not f > 0.0:
            raise ConfigurationError(f"model.{name} = {v!r}: expected a finite value > 0 [{unit}]")
        out.append(f)
    return out[0], out[1]


def _times(t: ArrayLike, name: str = "t") -> FloatArray:
    """Array of finite real times (any shape)."""
    arr = np.asarray(t)
    if arr.dtype == np.bool_ or not (
        np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)
    ):
        raise InputError(f"{name}: expected an array of real times [s], got dtype {arr.dtype}")
    out = arr.astype(np.float64)
    if not np.all(np.isfinite(out)):
        raise InputError(f"{name}: expected finite times [s], got NaN or inf")
    return out


# ---------------------------------------------------------------------------------------------
# closed-form times


def switching_function(model: StageModel, x: float, v: float, alpha: float = 1.0) -> float:
    """Eq 7 with derating: ``s = x + v/a - sgn(v) (B/a^2) ln(1 + a|v|/B)``, ``B = alpha b`` [m].

    ``x`` [m] is the position relative to the target, ``v`` [m/s] the velocity. The time-optimal
    input is ``u = -alpha sgn(s)``; on ``s = 0`` it is ``u = -alpha sgn(v)`` until the target.
    """
    a, b = _model(model)
    big_b = _alpha(alpha) * b
    return _s(a, big_b, _real("x", x, "m"), _real("v", v, "m/s"))


def _s(a: float, big_b: float, x: float, v: float) -> float:
    """Eq 7 as ``s = x + sgn(v) (B/a^2) h(a|v|/B)``, ``h(r) = r - ln(1 + r)`` (series near 0)."""
    return _s2(a, big_b, x, v)[0]


def _s2(a: float, big_b: float, x: float, v: float) -> tuple[float, float]:
    """``(s, |x| + |second term|)``: the switching function and the size of its terms."""
    r = a * abs(v) / big_b
    if r >= 0.25:
        h = r - math.log1p(r)
    else:
        term = -r
        h = 0.0
        for n in range(2, 40):
            term *= -r  # (-r)^n
            h += term / n  # sum_{n>=2} (-1)^n r^n / n
    second = math.copysign(big_b / (a * a), v) * h
    return x + second, abs(x) + abs(second)


def switching_time(model: StageModel, distance_m: float, alpha: float = 1.0) -> float:
    """Switching time [s] of a rest-to-rest move of ``|distance_m|`` (eq 8 corrected, ERRATA)::

    t_s = -(1/a) ln(1 - sqrt(1 - exp(-(a^2/B) x_f))),   B = alpha b

    computed as ``t_s = ln(1 + q)/a + a x_f/B`` with ``q = sqrt(-expm1(-(a^2/B) x_f))``
    (the same value, without cancellation for short moves or overflow for long ones).
    """
    a, b = _model(model)
    big_b = _alpha(alpha) * b
    xf = abs(_real("distance_m", distance_m, "m"))
    q = math.sqrt(-math.expm1(-a * a * xf / big_b))
    return math.log1p(q) / a + a * xf / big_b


def final_time(model: StageModel, distance_m: float, alpha: float = 1.0) -> float:
    """Duration [s] of a rest-to-rest move of ``|distance_m|`` (eq 12)::

    t_f = t_s + (1/a) ln(1 + (a/B) v(t_s)) = 2 t_s - a x_f / B
    """
    a, b = _model(model)
    big_b = _alpha(alpha) * b
    xf = abs(_real("distance_m", distance_m, "m"))
    q = math.sqrt(-math.expm1(-a * a * xf / big_b))  # q = a v(t_s) / B
    return 2.0 * math.log1p(q) / a + a * xf / big_b


# ---------------------------------------------------------------------------------------------
# one move


@dataclass(frozen=True, slots=True)
class BangBangSegment:
    """One time-optimal move in absolute time [s] (build it with :func:`plan_move`).

    Input ``u_first`` on ``[t_start, t_switch)``, ``u_second`` on ``[t_switch, t_final)``
    (normalized, ``+-alpha``; both 0 for a zero-length move; equal for a single-arc move, which
    has ``t_switch == t_start``). Before ``t_start`` the sample holds the start state
    ``(y0, v0, 0)``; from ``t_final`` on it holds ``(target, 0, 0)``.
    """

    t_start: float
    t_switch: float
    t_final: float
    y0: float  # start position [m]
    v0: float  # start velocity [m/s]
    target: float  # final position [m], reached at rest
    u_first: float
    u_second: float
    a: float  # model pole [1/s]
    b: float  # model gain [m/s^2] (not derated)
    alpha: float
    y_switch: float  # state at t_switch [m], [m/s]
    v_switch: float

    @property
    def duration(self) -> float:
        """``t_final - t_start`` [s]."""
        return self.t_final - self.t_start

    def state_at(self, t: float) -> RefSample:
        """Scalar sample at absolute time ``t`` [s] (math only)."""
        p, v, acc = _sample_scalar(self, _real("t", t, "s"))
        return RefSample(p, v, acc)

    def sample(self, t: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Position [m], velocity [m/s], acceleration [m/s^2] at absolute times ``t`` (any shape).

        Arc 1 forward from ``(y0, v0)`` with ``c1 = b u_first``; arc 2 backward from
        ``(target, 0)`` at ``t_final`` with ``c2 = b u_second`` (module docstring).
        """
        tt = _times(t)
        a = self.a
        c1 = self.b * self.u_first
        c2 = self.b * self.u_second
        tau = np.clip(tt - self.t_start, 0.0, self.t_switch - self.t_start)
        e1 = np.expm1(-a * tau)
        p1 = self.y0 + (c1 / a) * tau - (self.v0 - c1 / a) * e1 / a
        v1 = self.v0 + (self.v0 - c1 / a) * e1  # exact v0 at tau = 0
        r = np.clip(self.t_final - tt, 0.0, self.t_final - self.t_switch)
        e2 = np.expm1(a * r)
        p2 = self.target + (c2 / (a * a)) * (e2 - a * r)
        v2 = -(c2 / a) * e2
        in1 = (tt >= self.t_start) & (tt < self.t_switch)
        in2 = (tt >= self.t_switch) & (tt < self.t_final)
        before = tt < self.t_start
        pos = np.where(in1, p1, np.where(in2, p2, np.where(before, self.y0, self.target)))
        vel = np.where(in1, v1, np.where(in2, v2, np.where(before, self.v0, 0.0)))
        acc = np.where(in1, c1 - a * v1, np.where(in2, c2 - a * v2, 0.0))
        return pos, vel, acc

    def input(self, t: ArrayLike) -> FloatArray:
        """Normalized bang-bang input ``u(t)`` (``acceleration = b u - a velocity``)."""
        tt = _times(t)
        in1 = (tt >= self.t_start) & (tt < self.t_switch)
        in2 = (tt >= self.t_switch) & (tt < self.t_final)
        return np.where(in1, self.u_first, np.where(in2, self.u_second, 0.0))


def _sample_scalar(seg: BangBangSegment, t: float) -> tuple[float, float, float]:
    """Scalar version of :meth:`BangBangSegment.sample` (the control-period fast path)."""
    if t >= seg.t_final:
        return seg.target, 0.0, 0.0
    a = seg.a
    if t >= seg.t_switch:
        c = seg.b * seg.u_second
        r = seg.t_final - t
        e = math.expm1(a * r)
        v = -(c / a) * e
        return seg.target + (c / (a * a)) * (e - a * r), v, c - a * v
    if t < seg.t_start:
        return seg.y0, seg.v0, 0.0
    c = seg.b * seg.u_first
    tau = t - seg.t_start
    e = math.expm1(-a * tau)
    d = seg.v0 - c / a
    v = seg.v0 + d * e  # exact v0 at tau = 0
    return seg.y0 + (c / a) * tau - d * e / a, v, c - a * v


def _g(p: float) -> float:
    """``g(p) = 1 - (1 - p) e^p = sum_{n>=2} (n - 1) p^n / n!`` without cancellation near 0."""
    if abs(p) >= 0.25:
        return -math.expm1(p) + p * math.exp(p)
    term = p
    total = 0.0
    for n in range(2, 24):
        term *= p / n  # p^n / n!
        total += (n - 1) * term
    return total


def plan_move(
    model: StageModel,
    y0: float,
    v0: float,
    target: float,
    t_start: float = 0.0,
    alpha: float = 1.0,
) -> BangBangSegment:
    """Time-optimal move from any state ``(y0 [m], v0 [m/s])`` at ``t_start`` [s] to ``target``
    at rest, with ``|u| <= alpha`` on ``y'' + a y' = b u`` (eq 7, closed form; module docstring).

    Handles either direction, non-zero start velocity (including states that must brake and
    overshoot, or start faster than the terminal speed ``B/a``) and zero-length moves.
    """
    a, b = _model(model)
    al = _alpha(alpha)
    y0 = _real("y0", y0, "m")
    v0 = _real("v0", v0, "m/s")
    target = _real("target", target, "m")
    t_start = _real("t_start", t_start, "s")
    big_b = al * b
    x0 = y0 - target
    if x0 == 0.0 and v0 == 0.0:
        return BangBangSegment(
            t_start, t_start, t_start, y0, v0, target, 0.0, 0.0, a, b, al, target, 0.0
        )
    s, s_mag = _s2(a, big_b, x0, v0)
    # sigma: sign of the first arc's input. On the switching curve (|s| within rounding of its
    # terms) the first arc is empty: without this snap a rounding error in s of the wrong sign
    # would give a spurious overshoot arc whose speed grows like sqrt(|s|).
    # (x0 = y0 - target carries the rounding of y0 and target, hence their magnitudes.)
    on_curve = abs(s) <= 32.0 * _EPS * (s_mag + abs(y0) + abs(target))
    sigma = math.copysign(1.0, v0) if on_curve else -math.copysign(1.0, s)
    p = sigma * a * v0 / big_b
    zeta = sigma * a * a * x0 / big_b
    z = p + zeta
    q = math.sqrt(max(0.0, -math.expm1(zeta) + _g(p) * math.exp(zeta)))
    lq = math.log1p(q)
    t1 = 0.0 if on_curve else max(0.0, (lq - z) / a)
    t2 = lq / a
    c2 = -sigma * big_b
    v_sw = sigma * q * big_b / a
    e2 = math.expm1(a * t2)
    y_sw = target + (c2 / (a * a)) * (e2 - a * t2)
    u2 = -sigma * al
    u1 = sigma * al if t1 > 0.0 else u2
    t_switch = t_start + t1
    return BangBangSegment(
        t_start, t_switch, t_switch + t2, y0, v0, target, u1, u2, a, b, al, y_sw, v_sw
    )


# ---------------------------------------------------------------------------------------------
# generator


@dataclass
class _Timeline:
    segments: list[BangBangSegment] = field(default_factory=list)
    valid_from: list[float] = field(default_factory=list)


class ReferenceGenerator:
    """Reference of one stage model: a queue of time-optimal moves with dwell, re-plannable.

    The timeline is a list of segments, segment ``i`` being in use from ``valid_from[i]`` until
    ``valid_from[i + 1]`` (after its ``t_final`` it rests at its target, which gives the dwell).
    Before the first segment the reference rests at ``config.start_position_m``.
    :meth:`sample` is a pure function of ``t`` and of the calls made so far (never of how often
    or in which order it was sampled).

    ``average_period_s = T`` [s] selects the acceleration of the samples: ``T = 0`` (default)
    the instantaneous bang-bang acceleration ``a_r(t) = b u(t) - a v_r(t)``; ``T > 0`` (pass
    the control period) its exact average over the zero-order-hold interval ``[t, t + T]``::

        a_k = (1/T) integral_t^{t+T} a_r(tau) dtau = (v_r(t + T) - v_r(t)) / T

    which is the acceleration an input held over that period must deliver (a switch or the
    start or end of a move inside the period is then fed forward with the right weight;
    docs/trajectory.md). Position and velocity are always the values at ``t``.
    """

    def __init__(
        self,
        model: StageModel,
        config: TrajectoryConfig,
        t0: float = 0.0,
        *,
        average_period_s: float = 0.0,
        travel: TravelLimits | None = None,
    ) -> None:
        if not isinstance(config, TrajectoryConfig):
            raise ConfigurationError(f"config = {config!r}: expected a TrajectoryConfig")
        self.a, self.b = _model(model)
        self.model = model
        self.config = config
        self.alpha = config.alpha
        self.t0 = _real("t0", t0, "s", ConfigurationError)
        avg = _real("average_period_s", average_period_s, "s", ConfigurationError)
        if avg < 0.0:
            raise ConfigurationError(
                f"average_period_s = {average_period_s!r}: expected a finite value >= 0 [s] "
                "(0 = instantaneous acceleration)"
            )
        self.average_period_s = avg
        self.travel = travel
        self.last_refusal = ""  # reason of the last REJECTED_OUT_OF_TRAVEL
        if travel is not None:
            for i, target in enumerate(config.targets_m):
                travel.require(f"trajectory.targets_m[{i}]", target)
        self.start_position = config.start_position_m
        self._tl = _Timeline()
        self._frozen_until = self.t0  # time of the last set_goal: history before it is fixed
        self._rest = RefSample(self.start_position, 0.0, 0.0)
        self._last_target = self.start_position
        for i, target in enumerate(config.targets_m):
            self._append(target, config.dwell_s if i > 0 else 0.0)

    # -- queries ---------------------------------------------------------------------------

    @property
    def segments(self) -> list[BangBangSegment]:
        """Segments of the timeline in order (a copy); see :attr:`valid_from`."""
        return list(self._tl.segments)

    @property
    def valid_from(self) -> list[float]:
        """Time [s] from which each segment is in use (a copy)."""
        return list(self._tl.valid_from)

    @property
    def end_time(self) -> float:
        """Time [s] at which the last planned move ends (the reference rests from then on)."""
        return self._tl.segments[-1].t_final if self._tl.segments else self.t0

    @property
    def final_target(self) -> float:
        """Position [m] the reference rests at after :attr:`end_time`."""
        return self._last_target

    def sample(self, t: float) -> RefSample:
        """Reference at time ``t`` [s] (scalar fast path: math and bisect only)."""
        if type(t) is not float or t - t != 0.0:  # not a float, NaN or inf
            t = _real("t", t, "s")
        tl = self._tl
        vf = tl.valid_from
        i = bisect.bisect_right(vf, t) - 1
        avg = self.average_period_s
        if avg == 0.0:  # instantaneous acceleration
            if i < 0:
                return self._rest
            p, v, acc = _sample_scalar(tl.segments[i], t)
            return RefSample(p, v, acc)
        if i < 0:
            rest = self._rest
            p, v = rest.position, rest.velocity
        else:
            p, v, _ = _sample_scalar(tl.segments[i], t)
        t2 = t + avg  # a_k = (v_r(t + T) - v_r(t)) / T
        j = i
        if i + 1 < len(vf) and t2 >= vf[i + 1]:
            j = bisect.bisect_right(vf, t2) - 1
        v2 = self._rest.velocity if j < 0 else _sample_scalar(tl.segments[j], t2)[1]
        return RefSample(p, v, (v2 - v) / avg)

    def sample_array(self, t: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Position [m], velocity [m/s], acceleration [m/s^2] at times ``t`` (any shape); with
        ``average_period_s = T > 0`` the acceleration is ``(v_r(t + T) - v_r(t)) / T`` (as
        :meth:`sample`, to the rounding of ``expm1``)."""
        tt = _times(t)
        pos, vel, acc = self._sample_array(tt)
        avg = self.average_period_s
        if avg > 0.0:
            vel2 = self._sample_array(tt + avg)[1]
            acc = (vel2 - vel) / avg
        return pos, vel, acc

    def _sample_array(self, tt: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Instantaneous position, velocity and acceleration at the checked times ``tt``."""
        pos = np.full(tt.shape, self._rest.position)
        vel = np.full(tt.shape, self._rest.velocity)
        acc = np.zeros(tt.shape)
        tl = self._tl
        if not tl.segments:
            return pos, vel, acc
        idx = np.searchsorted(np.asarray(tl.valid_from), tt, side="right") - 1
        for i in np.unique(idx):
            if i < 0:
                continue
            m = idx == i
            p, v, a = tl.segments[int(i)].sample(tt[m])
            pos[m], vel[m], acc[m] = p, v, a
        return pos, vel, acc

    # -- changes ---------------------------------------------------------------------------

    def queue_target(self, target_m: float, dwell_s: float = 0.0) -> None:
        """Append a rest-to-rest move to ``target_m`` [m], starting ``dwell_s`` [s] after the end
        of the plan (and not before the last :meth:`set_goal` time)."""
        target = _real("target_m", target_m, "m")
        dwell = _real("dwell_s", dwell_s, "s")
        if self.travel is not None:
            self.travel.require("target_m", target)
        if dwell < 0.0:
            raise InputError(f"dwell_s = {dwell_s!r}: expected a finite value >= 0 [s]")
        self._append(target, dwell)

    def _append(self, target: float, dwell: float) -> None:
        t_start = max(self.end_time + dwell, self._frozen_until)
        seg = plan_move(self.model, self._last_target, 0.0, target, t_start, self.alpha)
        self._tl.segments.append(seg)
        self._tl.valid_from.append(t_start)
        self._last_target = target

    def set_goal(self, target_m: float, t: float) -> ReplanResult:
        """Replace the plan from time ``t`` [s] on by a time-optimal move to ``target_m`` [m]
        from the reference state (position and velocity) at ``t``; queued moves are dropped.

        Position and velocity stay continuous at ``t``. Never raises on a bad goal: returns a
        ``REJECTED_*`` result and leaves the plan unchanged; a target outside the travel limits
        (``travel``) is ``REJECTED_OUT_OF_TRAVEL`` with the reason in :attr:`last_refusal`.
        """
        try:
            target = _real("target_m", target_m, "m")
            t = _real("t", t, "s")
        except InputError:
            return ReplanResult.REJECTED_NOT_FINITE
        if self.travel is not None:
            check = self.travel.check_target(target)
            if not check.ok:
                self.last_refusal = self.travel.reason("goal", target, check)
                return ReplanResult.REJECTED_OUT_OF_TRAVEL
        if t < self._frozen_until:
            return ReplanResult.REJECTED_IN_PAST
        tl = self._tl
        i = bisect.bisect_right(tl.valid_from, t) - 1
        self._frozen_until = t
        if i >= 0:
            seg = tl.segments[i]
            if seg.target == target and t < seg.t_final and tl.valid_from[i] < t:
                self._truncate(i + 1)
                return ReplanResult.ON_COURSE
        now = self.sample(t)
        k = bisect.bisect_left(tl.valid_from, t)  # drop every segment in use from t on
        self._truncate(k)
        if now.position == target and now.velocity == 0.0:
            return ReplanResult.ALREADY_THERE
        seg = plan_move(self.model, now.position, now.velocity, target, t, self.alpha)
        tl.segments.append(seg)
        tl.valid_from.append(t)
        self._last_target = target
        return ReplanResult.ACCEPTED

    def restart_from(
        self, position_m: float, velocity_m_s: float, t: float, hold: bool = False
    ) -> None:
        """Drop the plan and move time-optimally from a measured state at time ``t`` [s] to the
        current final target (eq 7, any start state); ``hold``: to the measured position instead
        (the final target becomes it: after a safe stop, a reset must not start a motion). For a
        bumpless resume after the loop was broken (the stage coasted away from the reference):
        the reference at ``t`` equals the measured position [m] and velocity [m/s]. Raises
        :class:`InputError` on non-finite input.
        """
        y0 = _real("position_m", position_m, "m")
        v0 = _real("velocity_m_s", velocity_m_s, "m/s")
        t = _real("t", t, "s")
        target = y0 if hold else self._last_target
        self._last_target = target
        seg = plan_move(self.model, y0, v0, target, t, self.alpha)
        self._tl = _Timeline([seg], [t])
        self._frozen_until = t
        self._rest = RefSample(y0, v0, 0.0)

    def _truncate(self, k: int) -> None:
        del self._tl.segments[k:]
        del self._tl.valid_from[k:]
        segs = self._tl.segments
        self._last_target = segs[-1].target if segs else self.start_position
