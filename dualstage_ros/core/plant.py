"""Simulated dual-stage plant: paper eqs 3 and 20 with saturation, friction, stops and encoder.

Each stage ``j`` (1 = coarse, 2 = fine, mounted on the coarse carriage) obeys::

    y_j'' + a_j y_j' = b_j (sat(u_j) + psi_j),   |sat(u_j)| <= 1,   end point y = y1 + y2

with the *true* ``a_j, b_j`` of :class:`PlantConfig` (they may differ from the controller's
nominal model) and ``psi_j`` the perturbation set of :mod:`.perturbation` (friction + external
input disturbance, normalized). ``y2`` is measured relative to the coarse carriage, and the fine
stage has hard stops at ``|y2| = fine_stroke_m`` (position clamped, velocity zeroed: an
inelastic stop, reported as :attr:`PlantStatus.FINE_AT_LIMIT`).

Integration (per control period ``dt``, ``substeps`` sub-steps of ``h = dt / substeps``)
    The linear part is discretized exactly by zero-order hold. For a constant net input ``w``
    over ``h`` (``E = exp(-a h)``)::

        v+ = E v + b h phi1(a h) w
        y+ = y + h phi1(a h) v + b h^2 phi2(a h) w,
        phi1(x) = (1 - e^-x) / x,   phi2(x) = (x - 1 + e^-x) / x^2

    with the constants precomputed (series for small ``x``, so no cancellation). Viscous
    friction is linear and folded in exactly (``a -> a + b k_v``); Coulomb friction is constant
    between velocity reversals, whose instant is solved in closed form inside the sub-step
    (``t* = -ln(1 + v / (c - v)) / a`` with ``c = b w / a``), after which the stage sticks while
    ``|F| <= F_c + F_s`` (no chattering) or reverses. So without Stribeck friction and with
    constant disturbances the integration is exact; the Stribeck term (evaluated at the
    sub-step's start velocity) and time-varying disturbances (evaluated at the sub-step
    midpoint) are the only approximations. ``test/test_core_plant.py`` checks both against RK4.

The per-step path uses plain floats and :mod:`math` only (no numpy): a few microseconds per
step. :class:`BatchPlant` is the same plant vectorized over a batch of ``B`` independent plants
(for the robustness sweep); it gives the same results as ``B`` :class:`DualStagePlant`.

Encoder (:class:`EncoderConfig`): position quantization to ``resolution_m`` and Gaussian noise
(both off by default). The noise of sample ``k`` is a pure function of ``(seed, k)`` (a
counter-based hash), so a measurement is reproducible, repeatable at the same step, and equal
between the scalar and the batch plant.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import Enum

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import ConfigurationError, InputError
from .model import StageModel
from .perturbation import PerturbationConfig, StagePerturbation
from .spec import param, validate

__all__ = [
    "BatchMeasurement",
    "BatchPlant",
    "DualStagePlant",
    "EncoderConfig",
    "Measurement",
    "PlantConfig",
    "PlantStatus",
    "phi1",
    "phi2",
]

FloatArray = NDArray[np.float64]


def _fine_model() -> StageModel:
    return StageModel(a=2.695, b=40.97)


@dataclass(frozen=True)
class EncoderConfig:
    """Position encoders of both stages (y2 relative to the carriage)."""

    resolution_m: float = param(
        0.0, "position quantization step of both encoders; 0 = ideal", unit="m", lo=0.0, hi=1e-2
    )
    noise_std_m: float = param(
        0.0, "standard deviation of Gaussian position noise; 0 = none", unit="m", lo=0.0, hi=1e-2
    )
    velocity: bool = param(
        True, "the measurement carries velocities (false: position-only hardware, v = None)"
    )
    velocity_noise_std_mps: float = param(
        0.0, "standard deviation of Gaussian velocity noise", unit="m/s", lo=0.0, hi=10.0
    )
    seed: int = param(0, "seed of the measurement noise", lo=0, hi=2**63 - 1)

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class PlantConfig:
    """The true plant (stage_simulator parameters). Defaults: the paper's values (section 6)."""

    coarse: StageModel = field(default_factory=StageModel)
    fine: StageModel = field(default_factory=_fine_model)
    fine_stroke_m: float = param(
        5e-4,
        "fine stage stroke: hard stops at +-fine_stroke_m relative to the carriage",
        unit="m",
        lo=0.0,
        lo_open=True,
        hi=1.0,
    )
    y1_initial_m: float = param(0.0, "initial coarse position", unit="m", lo=-1e3, hi=1e3)
    y2_initial_m: float = param(
        0.0, "initial fine position relative to the carriage", unit="m", lo=-1.0, hi=1.0
    )
    substeps: int = param(
        2, "integration sub-steps per control period (nonlinear terms per sub-step)", lo=1, hi=1000
    )
    perturbation: PerturbationConfig = field(default_factory=PerturbationConfig)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)

    def __post_init__(self) -> None:
        validate(self)
        if abs(self.y2_initial_m) > self.fine_stroke_m:
            raise ConfigurationError(
                f"y2_initial_m = {self.y2_initial_m!r}: expected a value within the fine stroke "
                f"+-fine_stroke_m = +-{self.fine_stroke_m:g} [m]"
            )


class PlantStatus(Enum):
    """Result of one :meth:`DualStagePlant.step` (most severe condition of the step)."""

    OK = 0
    INPUT_SATURATED = 1  # |u_j| > 1 was clipped to the actuator limit
    FINE_AT_LIMIT = 2  # the fine stage hit or rests against a hard stop during the step


@dataclass(frozen=True, slots=True)
class Measurement:
    """Encoder sample at time ``t`` [s]: positions [m] (y2 relative), velocities [m/s] or None."""

    t: float
    y1: float
    y2: float
    v1: float | None
    v2: float | None


@dataclass(frozen=True)
class BatchMeasurement:
    """Encoder samples of a :class:`BatchPlant` at time ``t``: arrays of shape ``(B,)``."""

    t: float
    y1: FloatArray
    y2: FloatArray
    v1: FloatArray | None
    v2: FloatArray | None


# --------------------------------------------------------------------------------------------
# exact ZOH helpers


def phi1(x: float) -> float:
    """``(1 - exp(-x)) / x`` (1 at x = 0), accurate for small ``x``."""
    if x == 0.0:
        return 1.0
    return -math.expm1(-x) / x


def phi2(x: float) -> float:
    """``(x - 1 + exp(-x)) / x^2`` (1/2 at x = 0); power series for ``|x| < 0.5``."""
    if abs(x) < 0.5:
        # sum_{n>=0} (-x)^n / (n + 2)!  (terms fall by >= 1/6 per order; 20 terms << eps)
        term = 0.5
        total = 0.5
        for n in range(1, 20):
            term *= -x / (n + 2)
            total += term
        return total
    return (x + math.expm1(-x)) / (x * x)


# Per-stage constants tuple (see _stage_consts):
# (a, b, E, Fy, Gv, Gy, fric, fc, fs, ds, vsi2, fvh, h)
_StageConsts = tuple[
    float, float, float, float, float, float, bool, float, float, float, float, float, float
]
# Disturbance tuple: (step amplitude, on, off, sine amplitude, omega, phase)
_DistConsts = tuple[float, float, float, float, float, float]


def _stage_consts(model: StageModel, pert: StagePerturbation, h: float) -> _StageConsts:
    a = model.a + model.b * pert.viscous  # viscous friction folded into the linear part
    b = model.b
    x = a * h
    e = math.exp(-x)
    fy = h * phi1(x)
    gv = b * h * phi1(x)
    gy = b * h * h * phi2(x)
    return (
        a,
        b,
        e,
        fy,
        gv,
        gy,
        pert.has_friction,
        pert.coulomb,
        pert.breakaway,
        pert.stribeck,
        pert.stribeck_inv2,
        pert.viscous / h,
        h,
    )


def _dist_consts(pert: StagePerturbation) -> _DistConsts:
    return (
        pert.step_amplitude,
        pert.step_on,
        pert.step_off,
        pert.sine_amplitude,
        pert.omega,
        pert.sine_phase,
    )


def _stribeck_corrected(v: float, vp: float, s: float, fc: float, ds: float, vsi2: float) -> float:
    """Sliding friction ``-s (F_c + F_s exp(-(v_m / v_s)^2))`` at the sub-step's predicted mean
    velocity ``v_m = (v + v_p) / 2`` (predictor-corrector: second order where smooth)."""
    vm = 0.5 * (v + vp)
    return -s * (fc + ds * math.exp(-vm * vm * vsi2))


def _stop(
    y: float, v: float, drive: float, w: float, fr: float, c: _StageConsts
) -> tuple[float, float, float]:
    """Sub-step in which the sliding velocity ``v != 0`` reaches zero (friction reversal).

    Solves ``v(t*) = 0`` exactly for the sliding phase, then sticks for the rest of the
    sub-step if ``|drive| <= F_c + F_s``, else breaks away in the direction of ``drive``.
    Returns ``(y, v, psi_f)`` with ``psi_f`` the sub-step mean friction (normalized).
    """
    a, b, _e, _fy, _gv, _gy, _fric, fc, fs, ds, vsi2, fvh, h = c
    cv = b * w / a  # terminal velocity of the sliding phase (opposite sign to v)
    q = v / (cv - v)
    ts = h if q <= -1.0 else -math.log1p(q) / a
    if ts > h:
        ts = h
    elif ts < 0.0:
        ts = 0.0
    ys = y + cv * ts + v / a  # y(t*): (v - c)(1 - e^{-a t*}) / a = v / a
    rem = h - ts
    if rem <= 0.0 or abs(drive) <= fs:
        return ys, 0.0, (fr * ts - drive * rem) / h - fvh * (ys - y)
    s = 1.0 if drive > 0.0 else -1.0
    x = a * rem
    p1 = b * rem * phi1(x)
    p2 = b * rem * rem * phi2(x)
    fr2 = -s * fs
    if ds != 0.0:
        fr2 = _stribeck_corrected(0.0, p1 * (drive + fr2), s, fc, ds, vsi2)
    w2 = drive + fr2
    vn = p1 * w2
    yn = ys + p2 * w2
    return yn, vn, (fr * ts + fr2 * rem) / h - fvh * (yn - y)


def _advance(y: float, v: float, drive: float, c: _StageConsts) -> tuple[float, float, float]:
    """One sub-step of one stage under ``drive = sat(u) + d`` (normalized, held over ``h``).

    Returns ``(y, v, psi_f)``: the new position [m], velocity [m/s] and the sub-step mean
    friction (normalized, incl. viscous).
    """
    _a, _b, e, fy, gv, gy, fric, fc, fs, ds, vsi2, fvh, _h = c
    if not fric:
        yn = y + fy * v + gy * drive
        return yn, e * v + gv * drive, 0.0 - fvh * (yn - y)
    if v != 0.0:  # sliding
        s = 1.0 if v > 0.0 else -1.0
        fr = -s * (fc + ds * math.exp(-v * v * vsi2)) if ds != 0.0 else -s * fc
    elif drive > fs or drive < -fs:  # break-away from rest
        s = 1.0 if drive > 0.0 else -1.0
        fr = -s * fs
    else:
        return y, 0.0, -drive  # stuck: static friction balances the drive
    if ds != 0.0:
        vp = e * v + gv * (drive + fr)
        if vp * s > 0.0:
            fr = _stribeck_corrected(v, vp, s, fc, ds, vsi2)
    w = drive + fr
    vn = e * v + gv * w
    if (v > 0.0 and vn <= 0.0) or (v < 0.0 and vn >= 0.0):
        return _stop(y, v, drive, w, fr, c)
    yn = y + fy * v + gy * w
    return yn, vn, fr - fvh * (yn - y)


# --------------------------------------------------------------------------------------------
# counter-based Gaussian noise: pure function of (seed, sample index, channel)

_MASK = (1 << 64) - 1
_GOLDEN = 0x9E3779B97F4A7C15
_M1 = 0xBF58476D1CE4E5B9
_M2 = 0x94D049BB133111EB
_TWO_PI = 2.0 * math.pi
_INV53 = 2.0**-53


def _uniform(seed: int, k: int, ch: int) -> float:
    """Uniform in [0, 1) from the splitmix64 finalizer of ``(seed, k, ch)``."""
    z = (seed * _GOLDEN + (k << 2) + ch) & _MASK
    z = ((z ^ (z >> 30)) * _M1) & _MASK
    z = ((z ^ (z >> 27)) * _M2) & _MASK
    z ^= z >> 31
    return (z >> 11) * _INV53


def _gauss_pair(seed: int, k: int, ch: int) -> tuple[float, float]:
    """Two independent standard normals (Box-Muller) for channels ``ch, ch + 1``."""
    r = math.sqrt(-2.0 * math.log(1.0 - _uniform(seed, k, ch)))
    th = _TWO_PI * _uniform(seed, k, ch + 1)
    return r * math.cos(th), r * math.sin(th)


def _uniform_array(seed: NDArray[np.uint64], k: int, ch: int) -> FloatArray:
    z = seed * np.uint64(_GOLDEN) + np.uint64(((k << 2) + ch) & _MASK)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(_M1)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(_M2)
    z = z ^ (z >> np.uint64(31))
    return (z >> np.uint64(11)).astype(np.float64) * _INV53


def _gauss_pair_array(seed: NDArray[np.uint64], k: int, ch: int) -> tuple[FloatArray, FloatArray]:
    r = np.sqrt(-2.0 * np.log(1.0 - _uniform_array(seed, k, ch)))
    th = _TWO_PI * _uniform_array(seed, k, ch + 1)
    return r * np.cos(th), r * np.sin(th)


def _check_dt(dt: float) -> float:
    if not isinstance(dt, (int, float)) or isinstance(dt, bool) or not (0.0 < dt < math.inf):
        raise ConfigurationError(f"dt = {dt!r}: expected a finite value > 0 [s]")
    return float(dt)


def _check_finite(name: str, value: float, unit: str) -> float:
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        raise ConfigurationError(f"{name} = {value!r}: expected a finite value [{unit}]")
    return float(value)


# --------------------------------------------------------------------------------------------


class DualStagePlant:
    """The true dual-stage plant, advanced one control period at a time (scalar fast path).

    ``dt`` [s] is the control period (the input is held over it, ZOH); ``y1``, ``y2`` [m]
    override the configured initial positions (the stages start at rest); ``t0`` [s] is the
    time of the initial state. Sample ``k`` is at ``t = t0 + k dt``.
    """

    def __init__(
        self,
        config: PlantConfig,
        dt: float,
        y1: float | None = None,
        y2: float | None = None,
        t0: float = 0.0,
    ) -> None:
        if not isinstance(config, PlantConfig):
            raise ConfigurationError(f"config = {config!r}: expected a PlantConfig")
        self._config = config
        self._dt = _check_dt(dt)
        n = config.substeps
        self._n = n
        self._h = self._dt / n
        pc = config.perturbation
        self._pert = (
            StagePerturbation(pc.coarse, pc.enabled),
            StagePerturbation(pc.fine, pc.enabled),
        )
        self._c1 = _stage_consts(config.coarse, self._pert[0], self._h)
        self._c2 = _stage_consts(config.fine, self._pert[1], self._h)
        self._d1 = _dist_consts(self._pert[0])
        self._d2 = _dist_consts(self._pert[1])
        self._smax = config.fine_stroke_m
        enc = config.encoder
        self._q = enc.resolution_m
        self._sig = enc.noise_std_m
        self._vsig = enc.velocity_noise_std_mps
        self._vel = enc.velocity
        self._seed = enc.seed
        self.reset(y1, y2, t0)

    # -- state ---------------------------------------------------------------------------------

    def reset(self, y1: float | None = None, y2: float | None = None, t0: float = 0.0) -> None:
        """Put both stages at rest at ``y1``, ``y2`` [m] (default: configured) at time ``t0``."""
        cfg = self._config
        y1v = cfg.y1_initial_m if y1 is None else _check_finite("y1", y1, "m")
        y2v = cfg.y2_initial_m if y2 is None else _check_finite("y2", y2, "m")
        if abs(y2v) > self._smax:
            raise ConfigurationError(
                f"y2 = {y2v!r}: expected a value within the fine stroke +-{self._smax:g} [m]"
            )
        self._t0 = _check_finite("t0", t0, "s")
        self._k = 0
        self._y1, self._v1, self._y2, self._v2 = y1v, 0.0, y2v, 0.0
        self._u1 = self._u2 = 0.0
        self._p1 = self._p2 = 0.0
        self._limit_hits = 0
        self._last_hit = False

    def set_time_origin(self, k: int) -> None:
        """Put ``t = 0`` at step ``k`` (``t = (step - k) dt`` from now on; the state is kept):
        the time axis of the time-dependent perturbations (steps, sines), e.g. the move start
        of a realtime run whose stage ticked at rest before it."""
        if isinstance(k, bool) or not isinstance(k, int):
            raise InputError(f"k = {k!r}: expected an integer step index")
        self._t0 = -k * self._dt

    @property
    def config(self) -> PlantConfig:
        """The configuration the plant was built with."""
        return self._config

    @property
    def dt(self) -> float:
        """Control period [s]."""
        return self._dt

    @property
    def k(self) -> int:
        """Number of steps taken since the last reset (the current sample index)."""
        return self._k

    @property
    def t(self) -> float:
        """Current time ``t0 + k dt`` [s]."""
        return self._t0 + self._k * self._dt

    @property
    def state(self) -> tuple[float, float, float, float]:
        """True state ``(y1, v1, y2, v2)`` [m, m/s] (y2, v2 relative to the carriage)."""
        return self._y1, self._v1, self._y2, self._v2

    @property
    def end_point(self) -> float:
        """True end-point position ``y1 + y2`` [m]."""
        return self._y1 + self._y2

    @property
    def applied(self) -> tuple[float, float]:
        """Saturated inputs ``(u1, u2)`` applied over the last step (normalized)."""
        return self._u1, self._u2

    @property
    def perturbation(self) -> tuple[float, float]:
        """True perturbation ``(psi1, psi2)`` of eq. 20, mean over the last step (normalized):
        friction (holding friction while stuck) plus external disturbance."""
        return self._p1, self._p2

    @property
    def fine_limit_hits(self) -> int:
        """Number of steps (since reset) in which the fine stage was at a hard stop."""
        return self._limit_hits

    @property
    def at_fine_limit(self) -> bool:
        """True if the fine stage was at a hard stop during the last step."""
        return self._last_hit

    @property
    def stage_perturbations(self) -> tuple[StagePerturbation, StagePerturbation]:
        """Evaluators of the coarse and fine perturbation (for plots: Fig. 4)."""
        return self._pert

    # -- I/O ----------------------------------------------------------------------------------

    def measure(self) -> Measurement:
        """Encoder sample of the current state (noise, then quantization, per EncoderConfig)."""
        y1, y2 = self._y1, self._y2
        if self._sig > 0.0:
            n1, n2 = _gauss_pair(self._seed, self._k, 0)
            y1 += self._sig * n1
            y2 += self._sig * n2
        q = self._q
        if q > 0.0:
            y1 = round(y1 / q) * q
            y2 = round(y2 / q) * q
        if not self._vel:
            return Measurement(self.t, y1, y2, None, None)
        v1, v2 = self._v1, self._v2
        if self._vsig > 0.0:
            n1, n2 = _gauss_pair(self._seed, self._k, 2)
            v1 += self._vsig * n1
            v2 += self._vsig * n2
        return Measurement(self.t, y1, y2, v1, v2)

    def step(self, u1: float, u2: float) -> PlantStatus:
        """Apply ``(u1, u2)`` (normalized, saturated to ``[-1, 1]``) for one period ``dt``.

        Raises :class:`InputError` on a non-finite input. Returns the most severe
        :class:`PlantStatus` of the step.
        """
        if not (math.isfinite(u1) and math.isfinite(u2)):
            raise InputError(f"plant input (u1, u2) = ({u1!r}, {u2!r}): expected finite values")
        sat = False
        if u1 > 1.0:
            u1, sat = 1.0, True
        elif u1 < -1.0:
            u1, sat = -1.0, True
        if u2 > 1.0:
            u2, sat = 1.0, True
        elif u2 < -1.0:
            u2, sat = -1.0, True
        sa1, on1, off1, wa1, om1, ph1 = self._d1
        sa2, on2, off2, wa2, om2, ph2 = self._d2
        c1, c2, h, smax = self._c1, self._c2, self._h, self._smax
        y1, v1, y2, v2 = self._y1, self._v1, self._y2, self._v2
        t = self._t0 + self._k * self._dt
        p1 = p2 = 0.0
        hit = False
        for i in range(self._n):
            tm = t + (i + 0.5) * h
            d1 = sa1 if on1 <= tm < off1 else 0.0
            if wa1 != 0.0:
                d1 += wa1 * math.sin(om1 * tm + ph1)
            d2 = sa2 if on2 <= tm < off2 else 0.0
            if wa2 != 0.0:
                d2 += wa2 * math.sin(om2 * tm + ph2)
            y1, v1, f1 = _advance(y1, v1, u1 + d1, c1)
            y2, v2, f2 = _advance(y2, v2, u2 + d2, c2)
            if y2 >= smax:
                y2 = smax
                if v2 > 0.0:
                    v2 = 0.0
                hit = True
            elif y2 <= -smax:
                y2 = -smax
                if v2 < 0.0:
                    v2 = 0.0
                hit = True
            p1 += f1 + d1
            p2 += f2 + d2
        self._y1, self._v1, self._y2, self._v2 = y1, v1, y2, v2
        self._u1, self._u2 = u1, u2
        self._p1, self._p2 = p1 / self._n, p2 / self._n
        self._k += 1
        self._last_hit = hit
        if hit:
            self._limit_hits += 1
            return PlantStatus.FINE_AT_LIMIT
        return PlantStatus.INPUT_SATURATED if sat else PlantStatus.OK


# --------------------------------------------------------------------------------------------


class BatchPlant:
    """``B`` independent dual-stage plants advanced together (numpy arrays of shape ``(B,)``).

    Each member has its own :class:`PlantConfig` (true ``a``, ``b``, friction, disturbances,
    stroke, encoder seed and resolution); ``dt``, ``substeps`` and ``encoder.velocity`` must be
    common. Member ``i`` evolves exactly as ``DualStagePlant(configs[i], dt, ...)`` (the same
    constants and operations; only numpy's ``exp``/``sin``/``log`` may differ from :mod:`math`
    in the last bit). ``y1``, ``y2`` may be scalars or ``(B,)`` arrays.
    """

    def __init__(
        self,
        configs: Sequence[PlantConfig],
        dt: float,
        y1: ArrayLike | None = None,
        y2: ArrayLike | None = None,
        t0: float = 0.0,
    ) -> None:
        cfgs = list(configs)
        if not cfgs:
            raise ConfigurationError("configs: expected at least one PlantConfig, got none")
        for i, c in enumerate(cfgs):
            if not isinstance(c, PlantConfig):
                raise ConfigurationError(f"configs[{i}] = {c!r}: expected a PlantConfig")
        self._dt = _check_dt(dt)
        n = cfgs[0].substeps
        vel = cfgs[0].encoder.velocity
        for i, c in enumerate(cfgs):
            if c.substeps != n:
                raise ConfigurationError(
                    f"configs[{i}].substeps = {c.substeps}: expected the batch's common {n}"
                )
            if c.encoder.velocity != vel:
                raise ConfigurationError(
                    f"configs[{i}].encoder.velocity = {c.encoder.velocity}: expected the "
                    f"batch's common {vel}"
                )
        self._configs = tuple(cfgs)
        self._b = len(cfgs)
        self._n = n
        self._h = self._dt / n
        self._vel = vel

        def col(rows: list[tuple[float, ...]], j: int) -> FloatArray:
            return np.array([r[j] for r in rows], dtype=np.float64)

        per_stage: list[list[FloatArray]] = []
        masks: list[NDArray[np.bool_]] = []
        dists: list[list[FloatArray]] = []
        self._rows: list[list[_StageConsts]] = []
        for stage in ("coarse", "fine"):
            consts: list[_StageConsts] = []
            dcon: list[tuple[float, ...]] = []
            for c in cfgs:
                pc = c.perturbation
                sp = StagePerturbation(getattr(pc, stage), pc.enabled)
                consts.append(_stage_consts(getattr(c, stage), sp, self._h))
                dcon.append(_dist_consts(sp))
            self._rows.append(consts)
            per_stage.append([col(list(consts), j) for j in range(13)])
            masks.append(np.array([bool(r[6]) for r in consts]))
            dists.append([col(dcon, j) for j in range(6)])
        self._cs = per_stage
        self._fric = masks
        self._any_fric = [bool(m.any()) for m in masks]
        self._any_strib = [
            bool((m & (cs[9] != 0.0)).any()) for m, cs in zip(masks, per_stage, strict=True)
        ]
        self._ds = dists
        self._sine = [d[3] != 0.0 for d in dists]
        self._any_sine = [bool(m.any()) for m in self._sine]
        self._smax = np.array([c.fine_stroke_m for c in cfgs], dtype=np.float64)
        self._q = np.array([c.encoder.resolution_m for c in cfgs], dtype=np.float64)
        self._sig = np.array([c.encoder.noise_std_m for c in cfgs], dtype=np.float64)
        self._vsig = np.array([c.encoder.velocity_noise_std_mps for c in cfgs], dtype=np.float64)
        self._seed = np.array([c.encoder.seed for c in cfgs], dtype=np.uint64)
        self.reset(y1, y2, t0)

    def _initial(self, name: str, value: ArrayLike | None, default: FloatArray) -> FloatArray:
        if value is None:
            return default.copy()
        arr = np.asarray(value, dtype=np.float64)
        if arr.ndim == 0:
            arr = np.full(self._b, float(arr))
        if arr.shape != (self._b,):
            raise ConfigurationError(
                f"{name}: expected a scalar or shape ({self._b},), got shape {arr.shape}"
            )
        if not np.all(np.isfinite(arr)):
            raise ConfigurationError(f"{name}: expected finite values [m]")
        return arr.copy()

    def reset(
        self, y1: ArrayLike | None = None, y2: ArrayLike | None = None, t0: float = 0.0
    ) -> None:
        """All members at rest at ``y1``, ``y2`` [m] (default: each config's) at time ``t0``."""
        d1 = np.array([c.y1_initial_m for c in self._configs], dtype=np.float64)
        d2 = np.array([c.y2_initial_m for c in self._configs], dtype=np.float64)
        self._y1 = self._initial("y1", y1, d1)
        self._y2 = self._initial("y2", y2, d2)
        bad = np.nonzero(np.abs(self._y2) > self._smax)[0]
        if bad.size:
            i = int(bad[0])
            raise ConfigurationError(
                f"y2[{i}] = {self._y2[i]!r}: expected a value within the fine stroke "
                f"+-{self._smax[i]:g} [m]"
            )
        self._t0 = _check_finite("t0", t0, "s")
        self._k = 0
        zeros = np.zeros(self._b)
        self._v1, self._v2 = zeros.copy(), zeros.copy()
        self._u1, self._u2 = zeros.copy(), zeros.copy()
        self._p1, self._p2 = zeros.copy(), zeros.copy()
        self._limit_hits = np.zeros(self._b, dtype=np.int64)
        self._last_hit = np.zeros(self._b, dtype=bool)

    @property
    def size(self) -> int:
        """Batch size ``B``."""
        return self._b

    @property
    def configs(self) -> tuple[PlantConfig, ...]:
        """Member configurations."""
        return self._configs

    @property
    def dt(self) -> float:
        """Control period [s]."""
        return self._dt

    @property
    def k(self) -> int:
        """Steps taken since reset."""
        return self._k

    @property
    def t(self) -> float:
        """Current time ``t0 + k dt`` [s]."""
        return self._t0 + self._k * self._dt

    @property
    def state(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """True states ``(y1, v1, y2, v2)``, copies of shape ``(B,)``."""
        return self._y1.copy(), self._v1.copy(), self._y2.copy(), self._v2.copy()

    @property
    def applied(self) -> tuple[FloatArray, FloatArray]:
        """Saturated inputs applied over the last step."""
        return self._u1.copy(), self._u2.copy()

    @property
    def perturbation(self) -> tuple[FloatArray, FloatArray]:
        """Mean true perturbation ``(psi1, psi2)`` over the last step (normalized)."""
        return self._p1.copy(), self._p2.copy()

    @property
    def fine_limit_hits(self) -> NDArray[np.int64]:
        """Per member: steps (since reset) with the fine stage at a hard stop."""
        return self._limit_hits.copy()

    @property
    def at_fine_limit(self) -> NDArray[np.bool_]:
        """Per member: the fine stage was at a hard stop during the last step."""
        return self._last_hit.copy()

    def measure(self) -> BatchMeasurement:
        """Encoder samples of all members (same noise as the scalar plant with the same seed)."""
        y1, y2 = self._y1.copy(), self._y2.copy()
        if np.any(self._sig > 0.0):
            n1, n2 = _gauss_pair_array(self._seed, self._k, 0)
            noisy = self._sig > 0.0
            y1 = np.where(noisy, y1 + self._sig * n1, y1)
            y2 = np.where(noisy, y2 + self._sig * n2, y2)
        if np.any(self._q > 0.0):
            q = self._q
            pos = q > 0.0
            qs = np.where(pos, q, 1.0)
            y1 = np.where(pos, np.rint(y1 / qs) * qs, y1)
            y2 = np.where(pos, np.rint(y2 / qs) * qs, y2)
        if not self._vel:
            return BatchMeasurement(self.t, y1, y2, None, None)
        v1, v2 = self._v1.copy(), self._v2.copy()
        if np.any(self._vsig > 0.0):
            n1, n2 = _gauss_pair_array(self._seed, self._k, 2)
            noisy = self._vsig > 0.0
            v1 = np.where(noisy, v1 + self._vsig * n1, v1)
            v2 = np.where(noisy, v2 + self._vsig * n2, v2)
        return BatchMeasurement(self.t, y1, y2, v1, v2)

    def _input(self, name: str, u: ArrayLike) -> tuple[FloatArray, NDArray[np.bool_]]:
        arr = np.asarray(u, dtype=np.float64)
        if arr.ndim == 0:
            arr = np.full(self._b, float(arr))
        if arr.shape != (self._b,):
            raise InputError(f"{name}: expected a scalar or shape ({self._b},), got {arr.shape}")
        bad = np.nonzero(~np.isfinite(arr))[0]
        if bad.size:
            i = int(bad[0])
            raise InputError(f"{name}[{i}] = {arr[i]!r}: expected finite values")
        sat = np.abs(arr) > 1.0
        return np.clip(arr, -1.0, 1.0), sat

    def _advance(
        self, j: int, y: FloatArray, v: FloatArray, drive: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Vectorized :func:`_advance` for stage ``j`` (0 coarse, 1 fine)."""
        _a, _b, e, fy, gv, gy, _fr, fc, fs, ds, vsi2, fvh, _h = self._cs[j]
        if not self._any_fric[j]:
            yn = y + fy * v + gy * drive
            return yn, e * v + gv * drive, 0.0 - fvh * (yn - y)
        fric = self._fric[j]
        moving = v != 0.0
        s = np.where(moving, np.where(v > 0.0, 1.0, -1.0), np.where(drive > 0.0, 1.0, -1.0))
        stuck = fric & ~moving & (np.abs(drive) <= fs)
        level = fc + ds * np.exp(-v * v * vsi2) if self._any_strib[j] else fc
        fr = np.where(moving, -s * level, -s * fs)
        if self._any_strib[j]:
            strib = fric & ~stuck & (ds != 0.0)
            vp = e * v + gv * (drive + fr)
            vm = 0.5 * (v + vp)
            corr = strib & (vp * s > 0.0)
            fr = np.where(corr, -s * (fc + ds * np.exp(-vm * vm * vsi2)), fr)
        fr = np.where(fric, fr, 0.0)
        w = drive + fr
        vn = e * v + gv * w
        yn = y + fy * v + gy * w
        psi = fr - fvh * (yn - y)
        yn = np.where(stuck, y, yn)
        vn = np.where(stuck, 0.0, vn)
        psi = np.where(stuck, -drive, psi)
        event = fric & (((v > 0.0) & (vn <= 0.0)) | ((v < 0.0) & (vn >= 0.0)))
        idx = np.nonzero(event)[0]
        if idx.size:
            rows = self._rows[j]
            for i in idx.tolist():
                yn[i], vn[i], psi[i] = _stop(
                    float(y[i]), float(v[i]), float(drive[i]), float(w[i]), float(fr[i]), rows[i]
                )
        return yn, vn, psi

    def _disturbance(self, j: int, tm: float) -> FloatArray:
        sa, on, off, wa, om, ph = self._ds[j]
        d = np.where((on <= tm) & (tm < off), sa, 0.0)
        if self._any_sine[j]:
            d = np.where(self._sine[j], d + wa * np.sin(om * tm + ph), d)
        return d

    def step(self, u1: ArrayLike, u2: ArrayLike) -> NDArray[np.int8]:
        """Apply inputs (scalars or ``(B,)`` arrays) for one period to every member.

        Returns the per-member :class:`PlantStatus` values as an ``int8`` array
        (``PlantStatus(code)`` converts one).
        """
        ua, s1 = self._input("u1", u1)
        ub, s2 = self._input("u2", u2)
        y1, v1, y2, v2 = self._y1, self._v1, self._y2, self._v2
        smax = self._smax
        t = self._t0 + self._k * self._dt
        h = self._h
        p1 = np.zeros(self._b)
        p2 = np.zeros(self._b)
        hit = np.zeros(self._b, dtype=bool)
        for i in range(self._n):
            tm = t + (i + 0.5) * h
            d1 = self._disturbance(0, tm)
            d2 = self._disturbance(1, tm)
            y1, v1, f1 = self._advance(0, y1, v1, ua + d1)
            y2, v2, f2 = self._advance(1, y2, v2, ub + d2)
            hi = y2 >= smax
            lo = y2 <= -smax
            y2 = np.where(hi, smax, np.where(lo, -smax, y2))
            v2 = np.where((hi & (v2 > 0.0)) | (lo & (v2 < 0.0)), 0.0, v2)
            hit |= hi | lo
            p1 = p1 + (f1 + d1)
            p2 = p2 + (f2 + d2)
        self._y1, self._v1, self._y2, self._v2 = y1, v1, y2, v2
        self._u1, self._u2 = ua, ub
        self._p1, self._p2 = p1 / self._n, p2 / self._n
        self._k += 1
        self._last_hit = hit
        self._limit_hits += hit
        status = np.where(
            hit,
            PlantStatus.FINE_AT_LIMIT.value,
            np.where(s1 | s2, PlantStatus.INPUT_SATURATED.value, PlantStatus.OK.value),
        )
        return status.astype(np.int8)
