"""Perturbation set of the simulated plant (replaces the paper's missing Fig. 4).

Everything is in *normalized input units* (1.0 = the full actuator, as ``u_j`` in eq. 20), so a
perturbation ``psi_j`` enters the stage exactly like the command::

    y_j'' + a_j y_j' = b_j (sat(u_j) + psi_j),   psi_j = f_j(y_j', F_j) + d_j(t)

with ``F_j = sat(u_j) + d_j(t)`` the drive acting on the stage (see docs/plant.md).

Friction ``f_j`` (per stage)
    sliding (``v != 0``): ``f = -sign(v) (F_c + F_s exp(-(v / v_s)^2)) - k_v v``
    sticking (``v == 0``): ``f = -F`` while ``|F| <= F_c + F_s`` (the stage does not move),
    break-away otherwise with ``-sign(F) (F_c + F_s)``.

    ``F_c`` = ``coulomb``, ``F_s`` = ``stribeck`` (extra break-away friction at zero velocity,
    0 = plain Coulomb), ``v_s`` = ``stribeck_velocity_mps``, ``k_v`` = ``viscous`` [1/(m/s)]
    (viscous friction beyond the nominal damping ``a_j``). The plant integrates the stick phase
    exactly (velocity zero crossings are located inside a sub-step), so it never chatters.

External input disturbance ``d_j(t)`` (per stage)
    step:  ``A_s`` for ``t_s <= t < t_s + T_s`` (``T_s = 0``: for ever after ``t_s``)
    sine:  ``A_w sin(2 pi f_w t + phi_w)``

Defaults are sized for the paper's 5 mm move (reference derated to alpha = 0.9): the coarse
total stays near its 10 % input margin and the fine stage's well inside its authority, yet
without the perturbation observer the end-point error is several micrometres (details and the
reasoning in docs/plant.md). All values are configurable; ``enabled = False`` removes all.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import ConfigurationError
from .spec import param, validate

__all__ = [
    "FrictionConfig",
    "PerturbationConfig",
    "SineDisturbanceConfig",
    "StagePerturbation",
    "StagePerturbationConfig",
    "StepDisturbanceConfig",
]


@dataclass(frozen=True)
class FrictionConfig:
    """Friction of one stage in normalized input units (1.0 = full actuator)."""

    coulomb: float = param(0.0, "Coulomb friction level F_c (normalized input)", lo=0.0, hi=1.0)
    stribeck: float = param(
        0.0,
        "extra break-away (static) friction F_s above Coulomb at zero velocity; 0 = no Stribeck",
        lo=0.0,
        hi=1.0,
    )
    stribeck_velocity_mps: float = param(
        5e-4, "Stribeck velocity v_s of the exp(-(v/v_s)^2) decay", unit="m/s", lo=0.0, lo_open=True
    )
    viscous: float = param(
        0.0,
        "viscous friction k_v beyond the nominal damping a (normalized input per m/s)",
        unit="s/m",
        lo=0.0,
        hi=1e3,
    )

    def __post_init__(self) -> None:
        validate(self)
        if self.coulomb + self.stribeck > 1.0:
            raise ConfigurationError(
                f"coulomb + stribeck = {self.coulomb + self.stribeck:g}: expected a break-away "
                "friction <= 1 (the full actuator)"
            )

    @property
    def breakaway(self) -> float:
        """Static (break-away) friction level ``F_c + F_s`` (normalized)."""
        return self.coulomb + self.stribeck


@dataclass(frozen=True)
class StepDisturbanceConfig:
    """Step (or pulse) input disturbance ``A_s`` on ``[time_s, time_s + duration_s)``."""

    amplitude: float = param(0.0, "step amplitude A_s (normalized input)", lo=-1.0, hi=1.0)
    time_s: float = param(0.0, "time the step starts t_s", unit="s", lo=0.0)
    duration_s: float = param(
        0.0, "how long the step lasts T_s; 0 = for ever (a plain step)", unit="s", lo=0.0
    )

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class SineDisturbanceConfig:
    """Sinusoidal input disturbance ``A_w sin(2 pi f_w t + phi_w)``."""

    amplitude: float = param(0.0, "sine amplitude A_w (normalized input)", lo=-1.0, hi=1.0)
    frequency_hz: float = param(0.0, "sine frequency f_w", unit="Hz", lo=0.0, hi=1e6)
    phase_rad: float = param(0.0, "sine phase phi_w at t = 0", unit="rad", lo=-1e3, hi=1e3)

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class StagePerturbationConfig:
    """Friction and external input disturbances acting on one stage."""

    friction: FrictionConfig = field(default_factory=FrictionConfig)
    step: StepDisturbanceConfig = field(default_factory=StepDisturbanceConfig)
    sine: SineDisturbanceConfig = field(default_factory=SineDisturbanceConfig)


def _coarse_default() -> StagePerturbationConfig:
    return StagePerturbationConfig(
        friction=FrictionConfig(coulomb=0.03, stribeck=0.0, viscous=0.05),
        step=StepDisturbanceConfig(amplitude=0.04, time_s=0.02),
        sine=SineDisturbanceConfig(amplitude=0.02, frequency_hz=15.0),
    )


def _fine_default() -> StagePerturbationConfig:
    return StagePerturbationConfig(
        friction=FrictionConfig(coulomb=0.02, stribeck=0.0, viscous=0.05),
        step=StepDisturbanceConfig(amplitude=-0.08, time_s=0.03),
        sine=SineDisturbanceConfig(amplitude=0.05, frequency_hz=10.0),
    )


@dataclass(frozen=True)
class PerturbationConfig:
    """The perturbation set of both stages (normalized, see the module docstring)."""

    enabled: bool = param(True, "apply the perturbation set (false: ideal plant)")
    coarse: StagePerturbationConfig = field(default_factory=_coarse_default)
    fine: StagePerturbationConfig = field(default_factory=_fine_default)

    def __post_init__(self) -> None:
        validate(self)


class StagePerturbation:
    """Evaluated perturbation of one stage: precomputed floats plus reference evaluators.

    The plant inlines the same formulas in its per-step path; these methods are for plots
    (Fig. 4), tests and documentation. When ``enabled`` is false every term is zero.
    """

    __slots__ = (
        "breakaway",
        "coulomb",
        "omega",
        "sine_amplitude",
        "sine_phase",
        "step_amplitude",
        "step_off",
        "step_on",
        "stribeck",
        "stribeck_inv2",
        "viscous",
    )

    def __init__(self, cfg: StagePerturbationConfig, enabled: bool = True) -> None:
        on = 1.0 if enabled else 0.0
        fr = cfg.friction
        self.coulomb = on * fr.coulomb
        self.stribeck = on * fr.stribeck
        self.breakaway = self.coulomb + self.stribeck
        self.stribeck_inv2 = 1.0 / (fr.stribeck_velocity_mps * fr.stribeck_velocity_mps)
        self.viscous = on * fr.viscous
        self.step_amplitude = on * cfg.step.amplitude
        self.step_on = cfg.step.time_s
        self.step_off = (
            cfg.step.time_s + cfg.step.duration_s if cfg.step.duration_s > 0.0 else math.inf
        )
        self.sine_amplitude = on * cfg.sine.amplitude
        self.omega = 2.0 * math.pi * cfg.sine.frequency_hz
        self.sine_phase = cfg.sine.phase_rad

    @property
    def has_friction(self) -> bool:
        """True when there is Coulomb/Stribeck friction (the stick logic is needed)."""
        return self.breakaway > 0.0

    def disturbance(self, t: float) -> float:
        """External input disturbance ``d(t)`` = step + sine at time ``t`` [s] (normalized)."""
        d = 0.0
        if self.step_amplitude != 0.0 and self.step_on <= t < self.step_off:
            d = self.step_amplitude
        if self.sine_amplitude != 0.0:
            d += self.sine_amplitude * math.sin(self.omega * t + self.sine_phase)
        return d

    def disturbance_array(self, t: ArrayLike) -> NDArray[np.float64]:
        """Vectorized :meth:`disturbance` over an array of times [s]."""
        ta = np.asarray(t, dtype=np.float64)
        on = (ta >= self.step_on) & (ta < self.step_off)
        d = np.where(on, self.step_amplitude, 0.0)
        if self.sine_amplitude != 0.0:
            d = d + self.sine_amplitude * np.sin(self.omega * ta + self.sine_phase)
        return np.asarray(d, dtype=np.float64)

    def sliding_friction(self, v: ArrayLike) -> NDArray[np.float64]:
        """Friction ``f(v)`` while sliding (``v != 0``) [normalized]; at ``v == 0`` it is 0 here
        (the sticking friction depends on the drive, see :meth:`friction`)."""
        va = np.asarray(v, dtype=np.float64)
        level = self.coulomb + self.stribeck * np.exp(-va * va * self.stribeck_inv2)
        return np.asarray(-np.sign(va) * level - self.viscous * va, dtype=np.float64)

    def friction(self, v: float, drive: float) -> float:
        """Friction at velocity ``v`` [m/s] under drive ``F = sat(u) + d`` (normalized).

        Sliding: Coulomb + Stribeck + viscous against ``v``. At rest: ``-F`` while
        ``|F| <= F_c + F_s`` (stuck), else the break-away level against ``F``.
        """
        if v != 0.0:
            level = self.coulomb + self.stribeck * math.exp(-v * v * self.stribeck_inv2)
            return math.copysign(level, -v) - self.viscous * v
        if abs(drive) <= self.breakaway:
            return -drive
        return math.copysign(self.breakaway, -drive)
