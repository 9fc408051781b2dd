"""Safe identification experiment: bounded closed-loop excitation of one stage at a time.

The experiment has four phases on the sample clock (``t`` from the first sample)::

    hold (settle_s) | coarse (coarse_s) | hold (settle_s) | fine (fine_s) | end

In every phase each stage runs a PD law on its own measurement (``j = 1`` coarse, ``2`` fine)::

    u_j = sat_umax( kp_j (r_j - y_j) + ki_j I_j - kd_j v_j ),   I_j = sum (r_j - y_j) dt
    kp_j = w_j^2 / b_j,  kd_j = 2 zeta w_j / b_j,  ki_j = kp_j w_j / 5
    (nominal b_j; w_j [rad/s] the loop bandwidth; I_j frozen while the input is clipped)

with ``r_j`` the stage's start position (held) or, in the stage's own phase, a random staircase
about it: a new level drawn uniformly in ``[-amplitude_j, +amplitude_j]`` every ``dwell_j``
seconds (a seeded, reproducible sequence). The held stage keeps its start position, so each
stage is excited with the other held (issue 11). The excitation is bounded three ways: the
staircase amplitude, the input bound ``u_max`` (the PD output is clipped there, far from the
plant's saturation at 1), and a window: a stage farther than ``window_factor * amplitude_j`` from
its start (or the fine stage beyond ``fine_stroke_fraction`` of its stroke) aborts the
experiment (:attr:`ExcitationStatus.ABORTED`, zero input from then on, latched with a reason).
Velocities: the measured ones when given, else the backward difference of the positions.

:func:`simulate_excitation` runs the experiment offline against :class:`~.plant.DualStagePlant`
exactly as the excitation node runs it against the stage node in lockstep.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass
from enum import Enum

import numpy as np

from .errors import ConfigurationError
from .metrics import RunData
from .model import DualStageModel
from .plant import DualStagePlant, PlantConfig
from .spec import param, validate

__all__ = [
    "ExcitationConfig",
    "ExcitationStatus",
    "StageExcitation",
    "simulate_excitation",
]


@dataclass(frozen=True)
class ExcitationConfig:
    """Identification experiment (``dualstage identify --run``); SI units, inputs normalized."""

    settle_s: float = param(0.05, "hold before each stage's excitation", unit="s", lo=0.0, hi=10.0)
    coarse_s: float = param(
        1.6, "duration of the coarse stage's excitation", unit="s", lo=0.0, lo_open=True, hi=600.0
    )
    fine_s: float = param(
        0.6, "duration of the fine stage's excitation", unit="s", lo=0.0, lo_open=True, hi=600.0
    )
    coarse_amplitude_m: float = param(
        3e-3,
        "half-range of the coarse staircase about its start position",
        unit="m",
        lo=0.0,
        lo_open=True,
        hi=1.0,
    )
    fine_stroke_fraction: float = param(
        0.3,
        "half-range of the fine staircase as a fraction of the fine stroke",
        lo=0.0,
        lo_open=True,
        hi=0.8,
    )
    fine_stroke_m: float = param(
        5e-4, "fine stage stroke (+- about neutral)", unit="m", lo=0.0, lo_open=True, hi=1.0
    )
    coarse_dwell_s: float = param(
        0.12, "time between coarse staircase levels", unit="s", lo=0.0, lo_open=True, hi=10.0
    )
    fine_dwell_s: float = param(
        0.03, "time between fine staircase levels", unit="s", lo=0.0, lo_open=True, hi=10.0
    )
    coarse_bandwidth_rad_s: float = param(
        20.0, "PD bandwidth w_1 of the coarse loop", unit="rad/s", lo=0.0, lo_open=True, hi=1e4
    )
    fine_bandwidth_rad_s: float = param(
        400.0, "PD bandwidth w_2 of the fine loop", unit="rad/s", lo=0.0, lo_open=True, hi=1e5
    )
    damping: float = param(0.8, "PD damping ratio zeta", lo=0.0, lo_open=True, hi=5.0)
    u_max: float = param(
        0.6, "bound of the excitation input |u_j| (normalized)", lo=0.0, lo_open=True, hi=1.0
    )
    window_factor: float = param(
        2.0,
        "abort when a stage leaves window_factor x its staircase half-range about its start",
        lo=1.0,
        hi=100.0,
    )
    seed: int = param(1, "seed of the staircase levels", lo=0, hi=2**31 - 1)

    def __post_init__(self) -> None:
        validate(self)

    @property
    def fine_amplitude_m(self) -> float:
        """Half-range of the fine staircase [m]."""
        return self.fine_stroke_fraction * self.fine_stroke_m

    @property
    def duration_s(self) -> float:
        """Whole experiment [s]."""
        return 2.0 * self.settle_s + self.coarse_s + self.fine_s


class ExcitationStatus(Enum):
    """Outcome of one :meth:`StageExcitation.step`."""

    RUNNING = "running"
    DONE = "done"
    ABORTED = "aborted"


def _staircase(seed: int, n: int) -> list[float]:
    rng = random.Random(seed)
    return [rng.uniform(-1.0, 1.0) for _ in range(n)]


class StageExcitation:
    """The experiment's control law, one call per sample (see the module docstring)."""

    def __init__(self, nominal: DualStageModel, config: ExcitationConfig, dt: float) -> None:
        if not (isinstance(dt, float | int) and math.isfinite(dt) and dt > 0.0):
            raise ConfigurationError(f"dt = {dt!r}: expected a finite period > 0 [s]")
        self.config = config
        self.dt = float(dt)
        c = config
        w1, w2, z = c.coarse_bandwidth_rad_s, c.fine_bandwidth_rad_s, c.damping
        self._kp = (w1 * w1 / nominal.coarse.b, w2 * w2 / nominal.fine.b)
        self._kd = (2.0 * z * w1 / nominal.coarse.b, 2.0 * z * w2 / nominal.fine.b)
        self._levels = (
            _staircase(c.seed, int(c.coarse_s / c.coarse_dwell_s) + 2),
            _staircase(c.seed + 7919, int(c.fine_s / c.fine_dwell_s) + 2),
        )
        self._ki = (self._kp[0] * w1 / 5.0, self._kp[1] * w2 / 5.0)
        self._int = [0.0, 0.0]
        self._t0: float | None = None
        self._start = (0.0, 0.0)
        self._prev: tuple[float, float, float] | None = None
        self.status = ExcitationStatus.RUNNING
        self.reason = ""

    def elapsed(self, t: float) -> float:
        """Experiment time [s] of the sample time ``t`` (0 before the first step)."""
        return 0.0 if self._t0 is None else t - self._t0

    def phase(self, t: float) -> str:
        """``"hold"``, ``"coarse"``, ``"fine"`` or ``"done"`` at experiment time ``t`` [s]."""
        c = self.config
        if t < c.settle_s:
            return "hold"
        if t < c.settle_s + c.coarse_s:
            return "coarse"
        if t < 2.0 * c.settle_s + c.coarse_s:
            return "hold"
        if t < c.duration_s:
            return "fine"
        return "done"

    def targets(self, t: float) -> tuple[float, float]:
        """Targets ``(r1, r2)`` [m] at experiment time ``t`` [s] (y1 absolute, y2 relative)."""
        c = self.config
        r1, r2 = self._start[0], 0.0
        ph = self.phase(t)
        if ph == "coarse":
            i = int((t - c.settle_s) / c.coarse_dwell_s)
            r1 += c.coarse_amplitude_m * self._levels[0][i]
        elif ph == "fine":
            i = int((t - 2.0 * c.settle_s - c.coarse_s) / c.fine_dwell_s)
            r2 = c.fine_amplitude_m * self._levels[1][i]
        return r1, r2

    def _abort(self, reason: str) -> tuple[float, float]:
        self.status = ExcitationStatus.ABORTED
        self.reason = reason
        return 0.0, 0.0

    def step(
        self, t: float, y1: float, y2: float, v1: float | None = None, v2: float | None = None
    ) -> tuple[float, float]:
        """Input ``(u1, u2)`` for the sample at ``t`` [s] (any time origin; the first call
        starts the experiment). Zero once :attr:`status` is ``DONE`` or ``ABORTED``."""
        if self.status is not ExcitationStatus.RUNNING:
            return 0.0, 0.0
        vals = (t, y1, y2)
        if not all(math.isfinite(x) for x in vals):
            return self._abort(f"non-finite sample t={t!r}, y1={y1!r}, y2={y2!r}")
        if self._t0 is None:
            self._t0 = t
            self._start = (y1, y2)
        c = self.config
        te = t - self._t0
        if abs(y1 - self._start[0]) > c.window_factor * c.coarse_amplitude_m:
            return self._abort(
                f"coarse stage left its window: |y1 - y1_start| = {abs(y1 - self._start[0]):.3g} m"
                f" > {c.window_factor:g} x coarse_amplitude_m = "
                f"{c.window_factor * c.coarse_amplitude_m:.3g} m"
            )
        if abs(y2) > min(c.window_factor * c.fine_amplitude_m, 0.9 * c.fine_stroke_m):
            return self._abort(
                f"fine stage left its window: |y2| = {abs(y2):.3g} m > "
                f"{min(c.window_factor * c.fine_amplitude_m, 0.9 * c.fine_stroke_m):.3g} m"
            )
        if self.phase(te) == "done":
            self.status = ExcitationStatus.DONE
            return 0.0, 0.0
        if v1 is None or v2 is None:
            if self._prev is None or te <= self._prev[0]:
                ev1 = ev2 = 0.0
            else:
                h = te - self._prev[0]
                ev1, ev2 = (y1 - self._prev[1]) / h, (y2 - self._prev[2]) / h
            v1 = ev1 if v1 is None else v1
            v2 = ev2 if v2 is None else v2
        self._prev = (te, y1, y2)
        r1, r2 = self.targets(te)
        um = c.u_max
        out = []
        for j, (e, v) in enumerate(((r1 - y1, v1), (r2 - y2, v2))):
            u = self._kp[j] * e + self._ki[j] * self._int[j] - self._kd[j] * v
            if -um < u < um:
                self._int[j] += e * self.dt
            out.append(max(-um, min(um, u)))
        return out[0], out[1]


def simulate_excitation(
    plant_config: PlantConfig,
    nominal: DualStageModel,
    config: ExcitationConfig,
    control_rate_hz: float,
    *,
    delay_periods: int = 0,
) -> RunData:
    """Run the experiment offline (the lockstep loop of the nodes) and return its record.

    ``u[k]`` is the command computed from sample ``k``; with ``delay_periods = d`` the plant
    applies it over ``[t_{k+d}, t_{k+d+1})`` (a hardware loop's transport delay; 0 in lockstep).
    ``yr`` holds the end-point target ``r1 + r2``.
    """
    if not (isinstance(delay_periods, int) and 0 <= delay_periods <= 100):
        raise ConfigurationError(
            f"delay_periods = {delay_periods!r}: expected an integer in [0, 100]"
        )
    dt_ns = round(1e9 / control_rate_hz)
    dt = dt_ns * 1e-9
    plant = DualStagePlant(plant_config, dt)
    exc = StageExcitation(nominal, config, dt)
    n = round(config.duration_s / dt) + 1
    queue = [(0.0, 0.0)] * delay_periods
    rec = np.zeros((n, 7))
    for k in range(n):
        t = k * dt_ns * 1e-9
        m = plant.measure()
        u = exc.step(t, m.y1, m.y2, m.v1, m.v2)
        queue.append(u)
        plant.step(*queue.pop(0))
        r1, r2 = exc.targets(t)
        p = plant.perturbation
        rec[k] = (m.y1, m.y2, r1 + r2, u[0], u[1], p[0], p[1])
        if exc.status is ExcitationStatus.ABORTED:
            raise ConfigurationError(f"excitation aborted at t = {t:.4f} s: {exc.reason}")
    t_arr = np.arange(n, dtype=np.int64) * dt_ns * 1e-9
    zeros = np.zeros(n)
    return RunData(
        t=t_arr.astype(np.float64),
        y1=rec[:, 0].copy(),
        y2=rec[:, 1].copy(),
        yr=rec[:, 2].copy(),
        vr=zeros,
        ar=zeros.copy(),
        u=rec[:, 3:5].copy(),
        psi=rec[:, 5:7].copy(),
        info={"control_rate_hz": float(control_rate_hz), "fine_stroke_m": config.fine_stroke_m},
    )
