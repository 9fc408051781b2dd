"""PCSMC dual-stage controller: sliding mode + perturbation observer + null motion (eqs 20-29).

Plant model (eq 20, normalized inputs, SI units)::

    y_j'' + a_j y_j' = b_j (u_j + psi_j),   |u_j| <= 1,   j = 1 (coarse), 2 (fine, relative)

In the coordinates ``q = (y1, y)`` with the end point ``y = y1 + y2`` (eq 22, ERRATA: the second
row is the end point, so ``B = [[b1, 0], [b1, b2]]``)::

    q'' = f + B (u + psi),   f = (-a1 v1, -a1 v1 - a2 v2)

Control law (eqs 24-27 and 29 with ERRATA fixed: ``e = y - y_r``, the observer estimate is in
normalized units and eq 29 uses the filtered estimate)::

    e  = (y1 - y1_r, y - y_r),    y1_r = y_r - y2_ref     (coarse carries the reference)
    s  = e' + Lambda e,           Lambda = diag(lambda_coarse, lambda_end)              [rad/s]
    u_smc = B^-1 (-f + y_r'' - Lambda e' - P s),   P = diag(p_coarse, p_end)           (eq 26)
    u  = sat(u_smc - Psi_hat + u_n)                                              (eqs 27, 29)
    u_n = [-b2, b1]^T / (b1 + b2) * gamma,  gamma = kp (y2_ref - y2) - kd y2'   (ERRATA, null)

so that the nominal closed loop is eq 28, ``e'' + (P + Lambda) e' + P Lambda e = B Psi_tilde``:
with ``P = Lambda`` a double pole at ``-lambda`` for each of the two coordinates. The null motion
gives zero nominal end-point acceleration (``b1 u_n1 + b2 u_n2 = 0``).

Discrete time. Step ``k`` reads the measurement at ``t_k`` and returns ``u_k``, applied by a
zero-order hold over ``[t_k, t_k + dt]``. For one stage with ``phi = exp(-a dt)``,
``g = (1 - phi) / a`` and ``h = (dt - g) / a`` the exact ZOH solution with a constant ``psi`` is::

    v_k = phi v_{k-1} + g b (u_{k-1} + psi)                                          (V)
    y_k = y_{k-1} + g v_{k-1} + h b (u_{k-1} + psi)                                   (Y)

Perturbation observer (eq 21, one sample delay, exact discrete form, using the *applied*
(saturated) inputs so it does not wind up):

- measured velocity, from (V): ``psi_raw_k = (v_k - phi v_{k-1}) / (g b) - u_{k-1}``
- positions only, eliminating the velocity from (V, Y) over two periods (constant psi)::

      y_k - (1 + phi) y_{k-1} + phi y_{k-2} = b (h w_{k-1} + d w_{k-2}),  d = g^2 - phi h
      psi_raw_k = [D2 / b - h u_{k-1} - d u_{k-2}] / (h + d)

  and the velocity estimate (from Y and V, exact for the nominal plant and constant psi; for
  ``a -> 0`` it is the second-order backward difference ``(3 y_k - 4 y_{k-1} + y_{k-2})/(2 dt)``)::

      v_k = [phi (y_k - y_{k-1}) + b d (u_{k-1} + psi_raw_k)] / g

``psi_raw`` is then low-pass filtered by ``Q(s) = (w_c / (s + w_c))^n`` (``w_c = 2 pi
q_cutoff_hz``), each first-order section discretized exactly for its input held over the last
period: ``x_k = beta x_{k-1} + (1 - beta) in_k``, ``beta = exp(-w_c dt)`` (unit DC gain, no extra
delay). ``q_order = 0`` uses the raw estimate.

Options: ``gain_design = "discrete"`` replaces ``K_p = lambda P``, ``K_d = lambda + P`` by the
gains that put the sampled poles at ``exp(-lambda dt)``, ``exp(-P dt)`` (:func:`_pd_gains`);
``step(..., ref_next=...)`` feeds forward the period-average reference acceleration.

Stability: :func:`check_stability` builds the linear closed-loop transition matrix of the exact
ZOH plant and *this* controller code (by probing it with unit states) and returns its spectral
radius. The controller refuses (``on_unstable = "error"``), warns about (``"warn"``) or accepts
(``"ignore"``) gains outside the bound when it is built. See docs/controller.md for the table.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import Enum
from typing import Protocol

import numpy as np
import numpy.typing as npt

from .errors import ConfigurationError, InputError, StabilityError
from .model import DualStageModel, StageModel
from .spec import param, validate

__all__ = [
    "INTERNAL_LABELS",
    "BatchControlOutput",
    "BatchPCSMCController",
    "ControlOutput",
    "ControlStatus",
    "ControllerConfig",
    "NullMotionConfig",
    "ObserverConfig",
    "PCSMCController",
    "ReferenceLike",
    "StabilityReport",
    "check_stability",
    "max_stable_gain",
    "zoh_coefficients",
]

FloatArray = npt.NDArray[np.float64]


# ----------------------------------------------------------------------------- configuration


@dataclass(frozen=True)
class ObserverConfig:
    """Perturbation observer (eq 21) with the low-pass filter ``Q(s)`` of eq 27.

    ``q_cutoff_hz`` is the corner of each first-order section; ``q_order`` sections are cascaded
    (0 = no filter: the raw one-sample-delayed estimate, as with a clean velocity measurement).
    """

    enabled: bool = param(True, "compensate the estimated perturbation Psi_hat (eq 27)")
    q_cutoff_hz: float = param(
        100.0,
        "corner frequency of each first-order section of the observer low-pass Q(s)",
        unit="Hz",
        lo=0.0,
        lo_open=True,
        hi=1.0e5,
    )
    q_order: int = param(1, "number of cascaded first-order sections of Q(s); 0 = none", lo=0, hi=4)

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class NullMotionConfig:
    """Dynamically consistent null motion ``u_n = [-b2, b1]^T/(b1+b2) gamma`` (ERRATA, eq 19).

    ``gamma = kp (y2_ref - y2) - kd y2'`` is a normalized input. With the end point held
    (``y2 - y2_ref = -e1``) it adds the stiffness ``c kp`` [1/s^2] and damping ``c kd`` [1/s] to
    the coarse error dynamics, ``c = b1 b2 / (b1 + b2)`` (8.63 m/s^2 for the paper's values)::

        e1'' + (lambda_1 + P_1 + c kd) e1' + (lambda_1 P_1 + c kp) e1 = 0

    so the fine stage returns to neutral with that bandwidth instead of ``lambda_1``. The
    defaults give, for the paper's values, a double root at about -200 rad/s (``2 lambda_1``;
    damping ratio 0.99), twice the coarse bandwidth and well below the end-point bandwidth of
    500 rad/s, with a small input (``gamma`` = 0.035 per 10 um of fine offset).
    """

    enabled: bool = param(True, "add the dynamically consistent null motion u_n (eq 29)")
    kp: float = param(
        3500.0, "null-motion stiffness on the fine position", unit="1/m", lo=0.0, hi=1.0e9
    )
    kd: float = param(23.0, "null-motion damping on the fine velocity", unit="s/m", lo=0.0, hi=1e7)
    y2_ref_m: float = param(
        0.0, "neutral position of the fine stage (relative to the carriage)", unit="m", lo=-1, hi=1
    )

    def __post_init__(self) -> None:
        validate(self)


def _gain(default: float, description: str) -> float:
    """A positive gain field in (0, 1e5] rad/s."""
    value: float = param(default, description, unit="rad/s", lo=0.0, lo_open=True, hi=1.0e5)
    return value


@dataclass(frozen=True)
class ControllerConfig:
    """PCSMC gains and switches (paper values: 100/100 coarse, 500/500 end point [rad/s]).

    ``mode``: ``"dual"`` (the paper's PCSMC) or ``"coarse_only"`` (baseline: the coarse loop
    tracks the end-point reference and the fine stage is held at ``null_motion.y2_ref_m`` by its
    own PD with the end-point gains; null motion is not used). ``velocity_source``: ``"auto"``
    uses the measured velocities when given and estimates them from positions otherwise.
    ``on_unstable``: what building a controller does when :func:`check_stability` finds the
    discrete closed loop unstable at the control period.
    """

    lambda_coarse: float = _gain(100.0, "coarse sliding-surface bandwidth lambda_1")
    p_coarse: float = _gain(100.0, "coarse reaching gain P_1")
    lambda_end: float = _gain(500.0, "end-point sliding-surface bandwidth lambda")
    p_end: float = _gain(500.0, "end-point reaching gain P")
    mode: str = param("dual", "controller structure", choices=("dual", "coarse_only"))
    velocity_source: str = param(
        "auto",
        "velocity used by the controller: measured if present, measured (required) or estimated",
        choices=("auto", "measured", "estimated"),
    )
    gain_design: str = param(
        "continuous",
        "continuous: the gains of eq 26 as printed (K = lambda P, lambda + P); discrete: "
        "equivalent gains that put the sampled closed-loop poles at exp(-lambda dt), exp(-P dt)",
        choices=("continuous", "discrete"),
    )
    on_unstable: str = param(
        "error",
        "gains outside the discrete-time stability bound: refuse, warn loudly, or accept",
        choices=("error", "warn", "ignore"),
    )
    stability_gain_tolerance: float = param(
        0.3,
        "relative error of the plant gains b_j the stability check must tolerate "
        "(checked at b_j * (1 +- tol), both stages)",
        lo=0.0,
        hi=0.9,
    )
    stability_delay_periods: float = param(
        0.0,
        "input delay the stability check assumes, in control periods: 0 = the command of sample k "
        "applied from t_k (lockstep), 1 = from t_k+1; fractional = computation/transport latency",
        lo=0.0,
        hi=4.0,
    )
    horizon_periods: int = param(
        1,
        "periods of input each command carries: the command pair + planned pairs (feedback held, "
        "reference feedforward) the stage applies when the next answer is late; 1 = [u1, u2] only",
        lo=1,
        hi=32,
    )
    observer: ObserverConfig = field(default_factory=ObserverConfig)
    null_motion: NullMotionConfig = field(default_factory=NullMotionConfig)

    def __post_init__(self) -> None:
        validate(self)
        if not isinstance(self.observer, ObserverConfig):
            raise ConfigurationError(f"observer = {self.observer!r}: expected an ObserverConfig")
        if not isinstance(self.null_motion, NullMotionConfig):
            raise ConfigurationError(
                f"null_motion = {self.null_motion!r}: expected a NullMotionConfig"
            )


# ----------------------------------------------------------------------------- outputs


class ControlStatus(Enum):
    """Outcome of one controller step."""

    OK = "ok"
    SATURATED = "saturated"  # at least one input was limited to |u_j| <= 1


INTERNAL_LABELS: tuple[str, ...] = (
    "e",  # end-point error y - y_r [m]
    "e1",  # coarse error y1 - (y_r - y2_ref) [m]
    "s1",  # coarse sliding surface [m/s]
    "s2",  # end-point sliding surface [m/s]
    "v1_hat",  # coarse velocity used (measured or estimated) [m/s]
    "v2_hat",  # fine velocity used [m/s]
    "psi_raw1",  # unfiltered perturbation estimate, eq 21 / b1 (normalized)
    "psi_raw2",
    "psi_hat1",  # filtered estimate Q psi_raw compensated in eq 27 (0 when disabled)
    "psi_hat2",
    "u_smc1",  # sliding-mode law eq 26 (equivalent + continuous switching), normalized
    "u_smc2",
    "u_n1",  # null motion (normalized)
    "u_n2",
    "u_unsat1",  # u_smc - psi_hat + u_n before saturation
    "u_unsat2",
)


@dataclass(frozen=True, slots=True)
class ControlOutput:
    """One step's result: saturated command, status, internals in ``INTERNAL_LABELS`` order."""

    u: tuple[float, float]
    status: ControlStatus
    internals: tuple[float, ...]


@dataclass(frozen=True)
class BatchControlOutput:
    """Batch step result: ``u`` (B, 2) saturated, ``saturated`` (B,), ``internals`` (B, K)."""

    u: FloatArray
    saturated: npt.NDArray[np.bool_]
    internals: FloatArray


class ReferenceLike(Protocol):
    """End-point reference sample (``trajectory.RefSample``): m, m/s, m/s^2."""

    @property
    def position(self) -> float: ...
    @property
    def velocity(self) -> float: ...
    @property
    def acceleration(self) -> float: ...


# ----------------------------------------------------------------------------- discretization


def zoh_coefficients(a: float, dt: float) -> tuple[float, float, float]:
    """Exact ZOH coefficients ``(phi, g, h)`` of ``y'' + a y' = b w`` over one period ``dt``.

    ``phi = exp(-a dt)``, ``g = (1 - phi)/a``, ``h = (dt - g)/a`` [s, s, s^2] so that
    ``v+ = phi v + g b w`` and ``y+ = y + g v + h b w`` (w held constant). Evaluated without
    cancellation for small ``a dt`` (series of ``(x - 1 + e^-x)/x^2``).
    """
    x = a * dt
    phi = math.exp(-x)
    g = -math.expm1(-x) / a
    if x < 1.0e-4:
        f = 0.5 - x / 6.0 + x * x / 24.0 - x * x * x / 120.0
    else:
        f = (math.expm1(-x) + x) / (x * x)
    return phi, g, f * dt * dt


@dataclass(frozen=True)
class _StageCoef:
    a: float
    b: float
    phi: float
    g: float
    h: float
    d: float  # g^2 - phi h

    @staticmethod
    def make(stage: StageModel, dt: float) -> _StageCoef:
        phi, g, h = zoh_coefficients(stage.a, dt)
        return _StageCoef(stage.a, stage.b, phi, g, h, g * g - phi * h)


def _pd_gains(lam: float, p: float, dt: float, discrete: bool) -> tuple[float, float]:
    """Stiffness and damping ``(K_p [1/s^2], K_d [1/s])`` of ``w = a_r - K_d e' - K_p e``.

    Continuous (eq 26): ``-Lambda e' - P s`` gives ``K_p = lambda P``, ``K_d = lambda + P``.
    Discrete: for the ZOH double integrator ``e+ = e + dt e' + dt^2/2 w``, ``e'+ = e' + dt w``
    the characteristic polynomial of the sampled loop is
    ``z^2 + (K_p dt^2/2 + K_d dt - 2) z + (1 - K_d dt + K_p dt^2/2)``; equating it with
    ``(z - p1)(z - p2)``, ``p1 = exp(-lambda dt)``, ``p2 = exp(-P dt)`` gives
    ``K_p = (1 - p1)(1 - p2)/dt^2`` and ``K_d = (3 - p1 - p2 - p1 p2)/(2 dt)`` (-> the
    continuous values as ``dt -> 0``): eq 28 then holds at the samples for any rate.
    """
    if not discrete:
        return lam * p, lam + p
    p1, p2 = math.exp(-lam * dt), math.exp(-p * dt)
    return (1.0 - p1) * (1.0 - p2) / (dt * dt), (3.0 - p1 - p2 - p1 * p2) / (2.0 * dt)


def _check_dt(dt: object) -> float:
    if (
        not isinstance(dt, (int, float))
        or isinstance(dt, bool)
        or not math.isfinite(dt)
        or not 0.0 < dt <= 1.0
    ):
        raise ConfigurationError(f"dt = {dt!r}: expected a finite control period in (0, 1] [s]")
    return float(dt)


def _check_model(nominal: object) -> DualStageModel:
    if not isinstance(nominal, DualStageModel):
        raise ConfigurationError(f"nominal = {nominal!r}: expected a DualStageModel")
    return nominal


def _check_config(config: object) -> ControllerConfig:
    if not isinstance(config, ControllerConfig):
        raise ConfigurationError(f"config = {config!r}: expected a ControllerConfig")
    return config


def _finite(name: str, v: object) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise InputError(f"{name} = {v!r}: expected a finite number")
    if not math.isfinite(v):
        raise InputError(f"{name} = {v!r}: expected a finite number")
    return float(v)


# ----------------------------------------------------------------------------- scalar controller


class PCSMCController:
    """PCSMC of the paper for one dual-stage axis, one ``step`` per control period ``dt`` [s].

    ``step`` works in plain Python floats (no numpy) and is the reference implementation;
    :class:`BatchPCSMCController` is the same algorithm over arrays. Not thread-safe.
    """

    INTERNAL_LABELS: tuple[str, ...] = INTERNAL_LABELS

    def __init__(self, nominal: DualStageModel, config: ControllerConfig, dt: float) -> None:
        self._setup(nominal, config, dt)
        self.stability: StabilityReport | None = None
        if config.on_unstable != "ignore":
            self.stability = check_stability(nominal, config, dt, stacklevel=3)

    def _setup(self, nominal: DualStageModel, config: ControllerConfig, dt: float) -> None:
        self.nominal = _check_model(nominal)
        self.config = _check_config(config)
        self.dt = _check_dt(dt)
        c1 = _StageCoef.make(nominal.coarse, self.dt)
        c2 = _StageCoef.make(nominal.fine, self.dt)
        self._c = (c1, c2)
        obs = config.observer
        self._obs_on = obs.enabled
        self._q_order = obs.q_order
        self._beta = math.exp(-2.0 * math.pi * obs.q_cutoff_hz * self.dt)
        nm = config.null_motion
        self._nm_on = nm.enabled and config.mode == "dual"
        self._coarse_only = config.mode == "coarse_only"
        self._y2ref = nm.y2_ref_m
        self._kp, self._kd = nm.kp, nm.kd
        b1, b2 = nominal.coarse.b, nominal.fine.b
        self._n1, self._n2 = -b2 / (b1 + b2), b1 / (b1 + b2)
        self._vsrc = config.velocity_source
        disc = config.gain_design == "discrete"
        self._k1 = _pd_gains(config.lambda_coarse, config.p_coarse, self.dt, disc)
        self._k2 = _pd_gains(config.lambda_end, config.p_end, self.dt, disc)
        self._initialized = False
        self.reset(0.0, 0.0)
        self._initialized = False

    # -- state ---------------------------------------------------------------------------------

    def reset(self, y1: float, y2: float, u1: float = 0.0, u2: float = 0.0) -> None:
        """Bumpless (re)start at measured positions ``y1, y2`` [m] with the stage at rest.

        ``u1, u2`` is the (normalized) input being applied at the restart, e.g. a holding
        command. The stage at rest under ``u`` means ``psi = -u`` (eq 20), so the observer
        starts from ``Psi_hat = -u`` and the first command equals ``u`` when the reference starts
        at the measured end point: no bump. Before the first ``reset``, the first ``step`` calls
        ``reset(y1, y2)``.
        """
        y1 = _finite("y1", y1)
        y2 = _finite("y2", y2)
        u1 = min(1.0, max(-1.0, _finite("u1", u1)))
        u2 = min(1.0, max(-1.0, _finite("u2", u2)))
        self._y1p = self._y1pp = y1
        self._y2p = self._y2pp = y2
        self._v1p = self._v2p = 0.0
        self._u1p = self._u1pp = u1
        self._u2p = self._u2pp = u2
        self._ph = (-u1, -u2) if self._obs_on else (0.0, 0.0)
        self._plan: list[float] | None = None
        n = self._q_order if self._obs_on else 0
        self._q1 = [-u1 if self._obs_on else 0.0] * n
        self._q2 = [-u2 if self._obs_on else 0.0] * n
        self._initialized = True

    def _state_vector(self) -> list[float]:
        """Internal memory as a flat list (used by :func:`check_stability`)."""
        s = [
            self._y1p,
            self._y1pp,
            self._y2p,
            self._y2pp,
            self._v1p,
            self._v2p,
            self._u1p,
            self._u1pp,
            self._u2p,
            self._u2pp,
        ]
        if self._obs_on:
            s += self._q1 + self._q2
        return s

    def _load_state(self, s: list[float]) -> None:
        (
            self._y1p,
            self._y1pp,
            self._y2p,
            self._y2pp,
            self._v1p,
            self._v2p,
            self._u1p,
            self._u1pp,
            self._u2p,
            self._u2pp,
        ) = s[:10]
        if self._obs_on:
            n = self._q_order
            self._q1 = list(s[10 : 10 + n])
            self._q2 = list(s[10 + n : 10 + 2 * n])
        self._initialized = True

    # -- step ----------------------------------------------------------------------------------

    def step(
        self,
        y1: float,
        y2: float,
        v1: float | None,
        v2: float | None,
        ref: ReferenceLike,
        applied: tuple[float, float] | None = None,
        ref_next: ReferenceLike | None = None,
        periods: int = 1,
    ) -> ControlOutput:
        """One control period: measurement at ``t_k`` + reference at ``t_k`` -> ``u_k``.

        ``periods``: the real sample interval since the last step, in control periods (from the
        stamps; 1 = on time). For ``periods = n > 1`` (a late tick) the observer and the velocity
        estimate are propagated over the ``n`` periods with the inputs the stage applied (the
        pairs of the last :meth:`plan`, the last pair held past its end, and ``applied`` for the
        last period): the perturbation estimate is the constant ``psi`` that explains the
        measurement after ``n`` periods, and ``Q`` advances by ``beta^n``, so a late sample does
        not read as a perturbation (:meth:`_gap`).

        ``y1, y2`` [m] (``y2`` relative to the carriage), ``v1, v2`` [m/s] or ``None`` (both or
        neither), ``ref`` the end-point reference. ``applied``: the input actually applied over
        the last period if it differs from the previous output (e.g. a lost command); the
        observer uses it instead of the stored command. ``ref_next``: the reference at
        ``t_k + dt``; when given, the feedforward acceleration is the period average
        ``(v_r(t_k + dt) - v_r(t_k)) / dt`` instead of ``a_r(t_k)``: for the input held over the
        period that is what the reference needs, and it removes the error a bang-bang switch
        inside a period otherwise causes (docs/controller.md).
        """
        try:
            if not (-math.inf < y1 < math.inf) or not (-math.inf < y2 < math.inf):
                _finite("y1", y1)
                _finite("y2", y2)
            rp, rv, ra = ref.position, ref.velocity, ref.acceleration
            if not (-math.inf < rp + rv + ra < math.inf):
                _finite("ref.position", rp)
                _finite("ref.velocity", rv)
                _finite("ref.acceleration", ra)
                raise InputError(f"ref = {ref!r}: expected finite position, velocity, acceleration")
            if ref_next is not None:
                vn = ref_next.velocity
                if not (-math.inf < vn < math.inf):
                    _finite("ref_next.velocity", vn)
                ra = (vn - rv) / self.dt
        except (TypeError, AttributeError):
            _finite("y1", y1)
            _finite("y2", y2)
            for name, obj in (("ref", ref), ("ref_next", ref_next)):
                if obj is None and name == "ref_next":
                    continue
                for f in ("position", "velocity", "acceleration"):
                    if not hasattr(obj, f):
                        raise InputError(
                            f"{name} = {obj!r}: expected a reference sample with position, "
                            "velocity, acceleration"
                        ) from None
                    _finite(f"{name}.{f}", getattr(obj, f))
            raise
        if not self._initialized:
            self.reset(y1, y2)
        if applied is not None:
            if len(applied) != 2:
                raise InputError(f"applied = {applied!r}: expected two normalized inputs")
            self._u1p = min(1.0, max(-1.0, _finite("applied[0]", applied[0])))
            self._u2p = min(1.0, max(-1.0, _finite("applied[1]", applied[1])))
        vsrc = self._vsrc
        if vsrc == "estimated" or (vsrc == "auto" and v1 is None and v2 is None):
            measured = False
        elif v1 is None or v2 is None:
            raise InputError(
                f"v1, v2 = {v1!r}, {v2!r}: expected both measured velocities "
                f"(velocity_source = {vsrc!r})"
            )
        else:
            measured = True
            try:
                if not (-math.inf < v1 < math.inf) or not (-math.inf < v2 < math.inf):
                    raise TypeError
            except TypeError:
                _finite("v1", v1)
                _finite("v2", v2)
        c1, c2 = self._c
        u1p, u2p = self._u1p, self._u2p
        gap = periods != 1
        if gap:
            if isinstance(periods, bool) or not isinstance(periods, int) or periods < 1:
                raise InputError(f"periods = {periods!r}: expected an integer >= 1")
            last = (u1p, u2p) if applied is not None else None
            p1, p2, v1, v2, hist = self._gap(periods, y1, y2, v1, v2, measured, last)
        # perturbation estimate psi_raw over the last period and the velocity (exact ZOH forms)
        elif measured:
            assert v1 is not None and v2 is not None
            p1 = (v1 - c1.phi * self._v1p) / (c1.g * c1.b) - u1p
            p2 = (v2 - c2.phi * self._v2p) / (c2.g * c2.b) - u2p
        else:
            dy1 = y1 - self._y1p
            dy2 = y2 - self._y2p
            d21 = dy1 - c1.phi * (self._y1p - self._y1pp)
            d22 = dy2 - c2.phi * (self._y2p - self._y2pp)
            p1 = (d21 / c1.b - c1.h * u1p - c1.d * self._u1pp) / (c1.h + c1.d)
            p2 = (d22 / c2.b - c2.h * u2p - c2.d * self._u2pp) / (c2.h + c2.d)
            v1 = (c1.phi * dy1 + c1.b * c1.d * (u1p + p1)) / c1.g
            v2 = (c2.phi * dy2 + c2.b * c2.d * (u2p + p2)) / c2.g
        # low-pass Q(s): cascade of exact first-order sections
        if self._obs_on:
            beta = self._beta**periods if gap else self._beta
            x1, x2 = p1, p2
            q1, q2 = self._q1, self._q2
            for i in range(self._q_order):
                x1 = q1[i] = beta * q1[i] + (1.0 - beta) * x1
                x2 = q2[i] = beta * q2[i] + (1.0 - beta) * x2
            ph1, ph2 = x1, x2
        else:
            ph1 = ph2 = 0.0
        # sliding mode law (eq 26)
        cfg = self.config
        a1, b1, a2, b2 = c1.a, c1.b, c2.a, c2.b
        y2ref = self._y2ref
        e1 = y1 - (rp - y2ref)
        de1 = v1 - rv
        e = y1 + y2 - rp
        de = v1 + v2 - rv
        s1 = de1 + cfg.lambda_coarse * e1
        s2 = de + cfg.lambda_end * e
        kp1, kd1 = self._k1
        kp2, kd2 = self._k2
        w1 = a1 * v1 + ra - kd1 * de1 - kp1 * e1
        us1 = w1 / b1
        if self._coarse_only:
            us2 = (a2 * v2 - kd2 * v2 - kp2 * (y2 - y2ref)) / b2
        else:
            w2 = a1 * v1 + a2 * v2 + ra - kd2 * de - kp2 * e
            us2 = (w2 - w1) / b2
        if self._nm_on:
            gam = self._kp * (y2ref - y2) - self._kd * v2
            un1 = self._n1 * gam
            un2 = self._n2 * gam
        else:
            un1 = un2 = 0.0
        r1 = us1 - ph1 + un1
        r2 = us2 - ph2 + un2
        u1 = 1.0 if r1 > 1.0 else (-1.0 if r1 < -1.0 else r1)
        u2 = 1.0 if r2 > 1.0 else (-1.0 if r2 < -1.0 else r2)
        # memory for the next period (the applied, saturated input: no observer wind-up)
        self._y1pp, self._y1p = self._y1p, y1
        self._y2pp, self._y2p = self._y2p, y2
        self._v1p, self._v2p = v1, v2
        self._u1pp, self._u1p = u1p, u1
        self._u2pp, self._u2p = u2p, u2
        if gap:  # one-period history consistent with the propagated state (position form)
            self._y1pp, self._y2pp, self._u1pp, self._u2pp = hist
        self._ph, self._plan = (ph1, ph2), None
        status = ControlStatus.OK if (u1 == r1 and u2 == r2) else ControlStatus.SATURATED
        return ControlOutput(
            (u1, u2),
            status,
            (e, e1, s1, s2, v1, v2, p1, p2, ph1, ph2, us1, us2, un1, un2, r1, r2),
        )

    def plan(self, refs: Sequence[ReferenceLike]) -> list[float]:
        """The command over a horizon: ``[u1_k, u2_k, u1_k+1, u2_k+1, ...]`` (flat pairs).

        Call after :meth:`step`; ``refs`` are the reference samples of the periods ``k+1, k+2,
        ...`` (``len = H - 1``; position, velocity and the period-average acceleration, as the
        trajectory node publishes them ahead). The first pair is the step's output; the later
        pairs are this controller's own law applied to its nominal prediction (a rollout): from
        the state used at ``t_k`` the exact ZOH model with the pair and the held estimate
        ``Psi_hat`` gives the state one period later, where eqs 26, 27, 29 give the next pair
        (saturated). A late answer or a late tick then applies what the loop would have
        commanded, not the held feedback (docs/controller.md, "Command horizon"). The plan is
        kept: a late next sample is propagated with it (``step(periods=n)``).
        """
        c1, c2 = self._c
        y1, y2, v1, v2 = self._y1p, self._y2p, self._v1p, self._v2p
        u1, u2 = self._u1p, self._u2p
        ph1, ph2 = self._ph
        out = [u1, u2]
        for ref in refs:
            w1 = u1 + ph1
            w2 = u2 + ph2
            y1, v1 = y1 + c1.g * v1 + c1.h * c1.b * w1, c1.phi * v1 + c1.g * c1.b * w1
            y2, v2 = y2 + c2.g * v2 + c2.h * c2.b * w2, c2.phi * v2 + c2.g * c2.b * w2
            r1, r2 = self._law(y1, y2, v1, v2, ref.position, ref.velocity, ref.acceleration)
            u1 = 1.0 if r1 > 1.0 else (-1.0 if r1 < -1.0 else r1)
            u2 = 1.0 if r2 > 1.0 else (-1.0 if r2 < -1.0 else r2)
            out.append(u1)
            out.append(u2)
        self._plan = out
        return out

    def _law(
        self, y1: float, y2: float, v1: float, v2: float, rp: float, rv: float, ra: float
    ) -> tuple[float, float]:
        """Unsaturated ``u_smc - Psi_hat + u_n`` (eqs 26, 27, 29) at a state, with the estimate
        of the last step (the same arithmetic as :meth:`step`)."""
        c1, c2 = self._c
        a1, b1, a2, b2 = c1.a, c1.b, c2.a, c2.b
        y2ref = self._y2ref
        e1 = y1 - (rp - y2ref)
        de1 = v1 - rv
        e = y1 + y2 - rp
        de = v1 + v2 - rv
        kp1, kd1 = self._k1
        kp2, kd2 = self._k2
        w1 = a1 * v1 + ra - kd1 * de1 - kp1 * e1
        us1 = w1 / b1
        if self._coarse_only:
            us2 = (a2 * v2 - kd2 * v2 - kp2 * (y2 - y2ref)) / b2
        else:
            w2 = a1 * v1 + a2 * v2 + ra - kd2 * de - kp2 * e
            us2 = (w2 - w1) / b2
        if self._nm_on:
            gam = self._kp * (y2ref - y2) - self._kd * v2
            un1 = self._n1 * gam
            un2 = self._n2 * gam
        else:
            un1 = un2 = 0.0
        ph1, ph2 = self._ph
        return us1 - ph1 + un1, us2 - ph2 + un2

    def _gap(
        self,
        n: int,
        y1: float,
        y2: float,
        v1: float | None,
        v2: float | None,
        measured: bool,
        last: tuple[float, float] | None,
    ) -> tuple[float, float, float, float, tuple[float, float, float, float]]:
        """Observer + velocity over a sample interval of ``n > 1`` periods.

        Inputs: pair ``min(j, H-1)`` of the last plan in period ``j`` (the stage's horizon rule;
        the last output held when there is no plan), the last period's replaced by ``last``
        (``applied``, when the stage reported it). For each stage the nominal ZOH solution from the
        previous sample ``(y_p, v_p)`` is linear in a constant ``psi``; ``psi_raw`` is the value
        that reproduces the measured velocity (or, positions only, the measured position; the
        velocity estimate then follows from it). Returns ``(psi1, psi2, v1, v2, history)``,
        ``history`` = the position one period before the sample (back-propagated) and the input
        of the last period, for the next step's second difference.
        """
        plan = self._plan
        if plan is None:
            plan = [self._u1p, self._u2p]
        h = len(plan) // 2
        seq = [(plan[2 * min(j, h - 1)], plan[2 * min(j, h - 1) + 1]) for j in range(n)]
        if last is not None:
            seq[-1] = last
        out: list[float] = []
        hist: list[float] = []
        for idx, (c, y, v_meas, yp, vp) in enumerate(
            ((self._c[0], y1, v1, self._y1p, self._v1p), (self._c[1], y2, v2, self._y2p, self._v2p))
        ):
            ends = []
            for psi in (0.0, 1.0):
                yy, vv = yp, vp
                for pair in seq:
                    w = pair[idx] + psi
                    yy, vv = yy + c.g * vv + c.h * c.b * w, c.phi * vv + c.g * c.b * w
                ends.append((yy, vv))
            (ya, va), (yb, vb) = ends
            if measured:
                assert v_meas is not None
                psi_raw = (v_meas - va) / (vb - va)
                v_est = float(v_meas)
            else:
                psi_raw = (y - ya) / (yb - ya)
                v_est = va + psi_raw * (vb - va)
            w = seq[-1][idx] + psi_raw
            v_prev = (v_est - c.g * c.b * w) / c.phi
            hist.append(y - c.g * v_prev - c.h * c.b * w)
            out += [psi_raw, v_est]
        return (
            out[0],
            out[2],
            out[1],
            out[3],
            (hist[0], hist[1], seq[-1][0], seq[-1][1]),
        )


# ----------------------------------------------------------------------------- batch controller


class BatchPCSMCController:
    """The PCSMC of :class:`PCSMCController` over a batch of ``batch_size`` independent axes.

    Same nominal model, configuration and period for every element; every measurement argument is
    an array of shape ``(batch_size,)``; the reference may be scalar (shared) or per element.
    Semantics are identical to the scalar controller (tested element by element).
    """

    INTERNAL_LABELS: tuple[str, ...] = INTERNAL_LABELS

    def __init__(
        self, nominal: DualStageModel, config: ControllerConfig, dt: float, batch_size: int
    ) -> None:
        if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
            raise ConfigurationError(f"batch_size = {batch_size!r}: expected an integer >= 1")
        self._ref = PCSMCController.__new__(PCSMCController)
        self._ref._setup(nominal, config, dt)
        self.nominal, self.config, self.dt = nominal, config, self._ref.dt
        self.batch_size = batch_size
        self.stability: StabilityReport | None = None
        if config.on_unstable != "ignore":
            self.stability = check_stability(nominal, config, dt, stacklevel=3)
        self._initialized = False
        z = np.zeros(batch_size)
        self.reset(z, z)
        self._initialized = False

    def _arr(self, name: str, v: object) -> FloatArray:
        a = np.asarray(v, dtype=np.float64)
        if a.shape != (self.batch_size,):
            raise InputError(
                f"{name}: shape {a.shape}: expected an array of shape ({self.batch_size},)"
            )
        if not np.isfinite(a).all():
            raise InputError(f"{name}: expected finite values (got {a[~np.isfinite(a)][:3]})")
        return a

    def _ref_val(self, name: str, v: object) -> float | FloatArray:
        """A reference field: a finite scalar (fast path, no numpy) or an array of shape (B,)."""
        if isinstance(v, float) or (isinstance(v, int) and not isinstance(v, bool)):
            if not math.isfinite(v):
                raise InputError(f"{name} = {v!r}: expected a finite number")
            return float(v)
        return self._ref_arr(name, v)

    def _ref_arr(self, name: str, v: object) -> FloatArray:
        a = np.asarray(v, dtype=np.float64)
        if a.shape not in ((), (self.batch_size,)):
            raise InputError(
                f"{name}: shape {a.shape}: expected a scalar or shape ({self.batch_size},)"
            )
        if not np.all(np.isfinite(a)):
            raise InputError(f"{name}: expected finite values")
        return np.broadcast_to(a, (self.batch_size,))

    def reset(self, y1: object, y2: object, u1: object = 0.0, u2: object = 0.0) -> None:
        """Bumpless (re)start of every element (see :meth:`PCSMCController.reset`)."""
        y1a = self._arr("y1", y1).copy()
        y2a = self._arr("y2", y2).copy()
        u1a = np.clip(self._ref_arr("u1", u1), -1.0, 1.0)
        u2a = np.clip(self._ref_arr("u2", u2), -1.0, 1.0)
        r = self._ref
        self._y1p, self._y1pp = y1a.copy(), y1a.copy()
        self._y2p, self._y2pp = y2a.copy(), y2a.copy()
        self._v1p = np.zeros(self.batch_size)
        self._v2p = np.zeros(self.batch_size)
        self._u1p, self._u1pp = u1a.copy(), u1a.copy()
        self._u2p, self._u2pp = u2a.copy(), u2a.copy()
        n = r._q_order if r._obs_on else 0
        self._q1 = np.tile(-u1a, (n, 1))
        self._q2 = np.tile(-u2a, (n, 1))
        self._initialized = True

    def step(
        self,
        y1: object,
        y2: object,
        v1: object | None,
        v2: object | None,
        ref: ReferenceLike,
        ref_next: ReferenceLike | None = None,
    ) -> BatchControlOutput:
        """One control period for the whole batch (see :meth:`PCSMCController.step`)."""
        y1a = self._arr("y1", y1)
        y2a = self._arr("y2", y2)
        rp = self._ref_val("ref.position", ref.position)
        rv = self._ref_val("ref.velocity", ref.velocity)
        ra = self._ref_val("ref.acceleration", ref.acceleration)
        if ref_next is not None:
            ra = (self._ref_val("ref_next.velocity", ref_next.velocity) - rv) / self.dt
        if not self._initialized:
            self.reset(y1a, y2a)
        r = self._ref
        vsrc = r._vsrc
        if vsrc == "estimated" or (vsrc == "auto" and v1 is None and v2 is None):
            measured = False
        elif v1 is None or v2 is None:
            raise InputError(
                f"v1, v2: expected both measured velocities (velocity_source = {vsrc!r})"
            )
        else:
            measured = True
            v1a = self._arr("v1", v1)
            v2a = self._arr("v2", v2)
        c1, c2 = r._c
        u1p, u2p = self._u1p, self._u2p
        if measured:
            p1 = (v1a - c1.phi * self._v1p) / (c1.g * c1.b) - u1p
            p2 = (v2a - c2.phi * self._v2p) / (c2.g * c2.b) - u2p
        else:
            dy1 = y1a - self._y1p
            dy2 = y2a - self._y2p
            d21 = dy1 - c1.phi * (self._y1p - self._y1pp)
            d22 = dy2 - c2.phi * (self._y2p - self._y2pp)
            p1 = (d21 / c1.b - c1.h * u1p - c1.d * self._u1pp) / (c1.h + c1.d)
            p2 = (d22 / c2.b - c2.h * u2p - c2.d * self._u2pp) / (c2.h + c2.d)
            v1a = (c1.phi * dy1 + c1.b * c1.d * (u1p + p1)) / c1.g
            v2a = (c2.phi * dy2 + c2.b * c2.d * (u2p + p2)) / c2.g
        if r._obs_on:
            beta = r._beta
            x1, x2 = p1, p2
            for i in range(r._q_order):
                self._q1[i] = beta * self._q1[i] + (1.0 - beta) * x1
                self._q2[i] = beta * self._q2[i] + (1.0 - beta) * x2
                x1, x2 = self._q1[i].copy(), self._q2[i].copy()
            ph1, ph2 = x1, x2
        else:
            ph1 = ph2 = np.zeros(self.batch_size)
        cfg = self.config
        a1, b1, a2, b2 = c1.a, c1.b, c2.a, c2.b
        y2ref = r._y2ref
        e1 = y1a - (rp - y2ref)
        de1 = v1a - rv
        e = y1a + y2a - rp
        de = v1a + v2a - rv
        s1 = de1 + cfg.lambda_coarse * e1
        s2 = de + cfg.lambda_end * e
        kp1, kd1 = r._k1
        kp2, kd2 = r._k2
        w1 = a1 * v1a + ra - kd1 * de1 - kp1 * e1
        us1 = w1 / b1
        if r._coarse_only:
            us2 = (a2 * v2a - kd2 * v2a - kp2 * (y2a - y2ref)) / b2
        else:
            w2 = a1 * v1a + a2 * v2a + ra - kd2 * de - kp2 * e
            us2 = (w2 - w1) / b2
        if r._nm_on:
            gam = r._kp * (y2ref - y2a) - r._kd * v2a
            un1 = r._n1 * gam
            un2 = r._n2 * gam
        else:
            un1 = un2 = np.zeros(self.batch_size)
        r1 = us1 - ph1 + un1
        r2 = us2 - ph2 + un2
        u1 = np.clip(r1, -1.0, 1.0)
        u2 = np.clip(r2, -1.0, 1.0)
        self._y1pp, self._y1p = self._y1p, y1a.copy()
        self._y2pp, self._y2p = self._y2p, y2a.copy()
        self._v1p, self._v2p = np.array(v1a, dtype=np.float64), np.array(v2a, dtype=np.float64)
        self._u1pp, self._u1p = u1p, u1
        self._u2pp, self._u2p = u2p, u2
        sat = (u1 != r1) | (u2 != r2)
        internals = np.empty((len(INTERNAL_LABELS), self.batch_size))
        for i, col in enumerate(
            (e, e1, s1, s2, v1a, v2a, p1, p2, ph1, ph2, us1, us2, un1, un2, r1, r2)
        ):
            internals[i] = col
        u = np.empty((2, self.batch_size))
        u[0] = u1
        u[1] = u2
        return BatchControlOutput(u.T, sat, internals.T)


# ----------------------------------------------------------------------------- stability


@dataclass(frozen=True)
class StabilityReport:
    """Discrete closed-loop stability of nominal plant + controller at period ``dt``.

    ``spectral_radius`` is the largest eigenvalue modulus of the linear closed-loop transition
    matrix (exact ZOH plant, controller code, observer, velocity estimator), worst over the
    velocity sources the configuration can use and the plants checked (``cases``: label ->
    radius).
    ``lambda_dt`` = ``lambda_end * dt`` [rad per sample]: the rule of thumb (PD with measured
    velocity and no observer: stable iff ``lambda dt < 1`` for ``P = lambda``).
    """

    dt: float
    spectral_radius: float
    stable: bool
    cases: dict[str, float]
    lambda_dt: float
    q_dt: float  # 2 pi q_cutoff_hz dt [rad per sample]
    message: str


def _scale_b(model: DualStageModel, k1: float, k2: float) -> DualStageModel:
    return DualStageModel(
        StageModel(model.coarse.a, model.coarse.b * k1), StageModel(model.fine.a, model.fine.b * k2)
    )


def _plant_coefs(model: DualStageModel, dt: float) -> tuple[_StageCoef, _StageCoef]:
    return _StageCoef.make(model.coarse, dt), _StageCoef.make(model.fine, dt)


class _Ref:
    __slots__ = ()
    position = 0.0
    velocity = 0.0
    acceleration = 0.0


def _transition_matrix(
    nominal: DualStageModel,
    config: ControllerConfig,
    dt: float,
    plant: DualStageModel,
    measured: bool,
    delay_periods: float = 0.0,
) -> FloatArray:
    """Closed-loop matrix of (plant y1, v1, y2, v2; controller memory; delay line) over a period.

    The controller is linear (no saturation at these amplitudes, ``y2_ref = 0``, zero reference),
    so the columns are the responses to scaled unit states; floating point is scale invariant,
    so the tiny probe amplitude costs no accuracy.

    Input delay ``D = m + f`` periods (``m`` integer, ``0 <= f < 1``): over period ``k`` the plant
    gets ``u_{k-m-1}`` on ``[t_k, t_k + f dt)`` and ``u_{k-m}`` on ``[t_k + f dt, t_k+1)``, each
    segment integrated exactly; the delay line holds the outputs not yet applied. For ``m >= 1``
    the controller is told the input in effect at the end of the last period (the stage's
    ``applied`` echo, ``joint_states.effort``), as the realtime node does.
    """
    m = math.floor(delay_periods + 1e-12)
    frac = max(0.0, delay_periods - m)
    if frac < 1e-9:
        frac = 0.0
    nq = m + 1 if (m >= 1 or frac > 0.0) else 0  # stored outputs u_{k-1} .. u_{k-nq}
    cfg = dataclasses.replace(
        config,
        velocity_source="measured" if measured else "estimated",
        null_motion=dataclasses.replace(config.null_motion, y2_ref_m=0.0),
    )
    ctrl = PCSMCController.__new__(PCSMCController)
    ctrl._setup(nominal, cfg, dt)
    p1, p2 = _plant_coefs(plant, dt)
    mc = len(ctrl._state_vector())
    n = 4 + mc + 2 * nq
    eps = 1.0e-12
    ref = _Ref()
    mat = np.zeros((n, n))
    segs: list[tuple[int, tuple[_StageCoef, _StageCoef]]] = []  # (input age, coefficients)
    if nq == 0:
        segs = [(0, (p1, p2))]
    else:
        if frac > 0.0:
            segs.append((m + 1, _plant_coefs(plant, frac * dt)))
        segs.append((m, _plant_coefs(plant, (1.0 - frac) * dt)))
    for i in range(n):
        x = [0.0] * n
        x[i] = eps
        ctrl._load_state(x[4 : 4 + mc])
        q = x[4 + mc :]
        past = [(q[2 * j], q[2 * j + 1]) for j in range(nq)]  # past[j] = u_{k-1-j}
        y1, v1, y2, v2 = x[:4]
        applied = past[m] if m >= 1 else None
        out = ctrl.step(y1, y2, v1 if measured else None, v2 if measured else None, ref, applied)
        if out.status is not ControlStatus.OK:  # pragma: no cover - amplitudes are tiny
            raise RuntimeError("stability probe saturated")
        for age, (c1, c2) in segs:
            w1, w2 = out.u if age == 0 else past[age - 1]
            y1, v1 = y1 + c1.g * v1 + c1.h * c1.b * w1, c1.phi * v1 + c1.g * c1.b * w1
            y2, v2 = y2 + c2.g * v2 + c2.h * c2.b * w2, c2.phi * v2 + c2.g * c2.b * w2
        line = [out.u, *past[:-1]] if nq else []
        flat = [z for pair in line for z in pair]
        mat[:, i] = np.array([y1, v1, y2, v2, *ctrl._state_vector(), *flat]) / eps
    return mat


def check_stability(
    nominal: DualStageModel,
    config: ControllerConfig,
    dt: float,
    *,
    plant: DualStageModel | None = None,
    on_unstable: str | None = None,
    delay_periods: float | None = None,
    stacklevel: int = 2,
) -> StabilityReport:
    """Spectral radius of the discrete closed loop; refuse, warn or accept when it is >= 1.

    ``delay_periods`` (default ``config.stability_delay_periods``): the input delay ``D`` the
    loop must tolerate, in control periods (0 = the command of sample ``k`` applied from
    ``t_k``, lockstep; 1 = from ``t_k+1``; fractional = latency inside the period). For
    ``D > 0`` the delays ``0, D/2, D`` are all checked (jitter between on-time and late
    answers; a necessary condition for the switched loop, the realtime runs are the evidence).

    ``plant`` is the true plant. By default the nominal model and the four corners
    ``b_j * (1 +- config.stability_gain_tolerance)`` are checked (robust stability; with the exact
    discretization the observer is invisible for the nominal plant, so its bound shows only
    under gain error).
    ``on_unstable`` overrides ``config.on_unstable``: ``"error"`` raises :class:`StabilityError`,
    ``"warn"`` issues a ``RuntimeWarning``, ``"ignore"`` only returns the report. The velocity
    sources checked are those the configuration can use (``"auto"``: measured and estimated).
    """
    nominal = _check_model(nominal)
    config = _check_config(config)
    dt = _check_dt(dt)
    action = config.on_unstable if on_unstable is None else on_unstable
    if action not in ("error", "warn", "ignore"):
        raise ConfigurationError(
            f"on_unstable = {action!r}: expected one of 'error', 'warn', 'ignore'"
        )
    delay = config.stability_delay_periods if delay_periods is None else delay_periods
    if (
        isinstance(delay, bool)
        or not isinstance(delay, (int, float))
        or not math.isfinite(delay)
        or not 0.0 <= delay <= 4.0
    ):
        raise ConfigurationError(
            f"delay_periods = {delay!r}: expected a finite input delay in [0, 4] control periods"
        )
    delays = (0.0,) if delay == 0.0 else (0.0, 0.5 * delay, float(delay))
    kinds = {"auto": (True, False), "measured": (True,), "estimated": (False,)}
    if plant is None:
        tol = config.stability_gain_tolerance
        factors = [(1.0, 1.0)]
        if tol > 0.0:
            factors += [(1.0 + i * tol, 1.0 + j * tol) for i in (-1, 1) for j in (-1, 1)]
        plants = [(f"b x ({k1:g}, {k2:g})", _scale_b(nominal, k1, k2)) for k1, k2 in factors]
    else:
        plants = [("given plant", _check_model(plant))]
    cases: dict[str, float] = {}
    for dly in delays:
        for measured in kinds[config.velocity_source]:
            for label, pl in plants:
                mat = _transition_matrix(nominal, config, dt, pl, measured, dly)
                rho_i = float(np.max(np.abs(np.linalg.eigvals(mat))))
                key = f"{'measured' if measured else 'estimated'} velocity, {label}"
                if delay != 0.0:
                    key += f", delay {dly:g} periods"
                cases[key] = rho_i
    worst = max(cases, key=lambda k: cases[k])
    rho = cases[worst]
    stable = rho < 1.0
    lam_dt = config.lambda_end * dt
    q_dt = 2.0 * math.pi * config.observer.q_cutoff_hz * dt
    msg = (
        f"closed loop at dt = {dt:g} s ({1.0 / dt:g} Hz), input delay up to {delay:g} periods: "
        f"spectral radius {rho:.4f} "
        f"(worst case: {worst}); lambda_end*dt = {lam_dt:.3f} rad/sample, lambda_coarse*dt = "
        f"{config.lambda_coarse * dt:.3f}, observer 2*pi*q_cutoff*dt = {q_dt:.3f}"
    )
    report = StabilityReport(dt, rho, stable, cases, lam_dt, q_dt, msg)
    if not stable:
        text = (
            f"controller gains are outside the discrete-time stability bound: {msg}; "
            "raise control_rate_hz or lower lambda_end/p_end, observer.q_cutoff_hz or "
            "null_motion.kp/kd (or the delay the loop must tolerate, stability_delay_periods) "
            "(see docs/controller.md; `dualstage tune --rate HZ` writes gains for a rate), "
            "or set on_unstable to 'warn'/'ignore'"
        )
        if action == "error":
            raise StabilityError(text)
        if action == "warn":
            warnings.warn("UNSTABLE CONTROLLER: " + text, RuntimeWarning, stacklevel=stacklevel)
    return report


def max_stable_gain(
    nominal: DualStageModel,
    config: ControllerConfig,
    dt: float,
    *,
    plant: DualStageModel | None = None,
    rho_max: float = 1.0,
    tol: float = 1.0e-3,
    delay_periods: float | None = None,
) -> float:
    """Largest end-point gain ``lambda_end = p_end`` [rad/s] with spectral radius < ``rho_max``.

    ``delay_periods``: the input delay checked (default ``config.stability_delay_periods``,
    see :func:`check_stability`).

    Bisection (relative tolerance ``tol``) with the other settings of ``config`` kept; returns 0
    if even the smallest end-point gain tried (1 rad/s) is not stable (e.g. the coarse loop or the
    observer alone is unstable at this ``dt``).
    """

    def rho(lam: float) -> float:
        cfg = dataclasses.replace(config, lambda_end=lam, p_end=lam, on_unstable="ignore")
        return check_stability(
            nominal, cfg, dt, plant=plant, on_unstable="ignore", delay_periods=delay_periods
        ).spectral_radius

    lo, hi = 1.0, 1.0e5
    if rho(lo) >= rho_max:
        return 0.0
    if rho(hi) < rho_max:
        return hi
    while hi / lo > 1.0 + tol:
        mid = math.sqrt(lo * hi)
        if rho(mid) < rho_max:
            lo = mid
        else:
            hi = mid
    return lo
