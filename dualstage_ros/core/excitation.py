"""Safe identification experiment: bounded excitation of one stage at a time.

The experiment has four phases on the sample clock (``t`` from the first sample)::

    hold (settle_s) | coarse (coarse_s) | hold (settle_s) | fine (fine_s) | end

Each stage runs a PID law on its own measurement (``j = 1`` coarse, ``2`` fine)::

    u_j = sat_umax( f_j + kp_j (r_j - y_j) + ki_j I_j - kd_j (v_j - w_j) )
    I_j = sum (r_j - y_j) dt
    kp_j = W_j^2 / b_j,  kd_j = 2 zeta W_j / b_j,  ki_j = kp_j W_j / 5
    (nominal b_j; W_j [rad/s] the loop bandwidth; I_j frozen while the input is clipped)

- coarse: in its phase ``r_1`` is a random staircase about its start position (a new level drawn
  uniformly in ``[-amplitude_1, +amplitude_1]`` every ``coarse_dwell_s``), ``f_1 = w_1 = 0``:
  a closed-loop staircase at ``W_1 = 20 rad/s``; else it holds its start position;
- fine: in its phase the input is a feedforward ``f_2`` of random **doublets** (``+A`` for
  ``n`` periods, ``-A`` for ``2 n``, ``+A`` for ``n``: a double integrator returns to rest where it
  started; ``|A|`` in ``[0.5, 1] x fine_input``, one random sign for all the doublets of the
  experiment (so where one doublet brings the stage to rest the next one's input continues
  with the same sign: the stage reverses through zero velocity under a steady drive, as in the
  middle of each doublet; a sign change there would stop it and send it back at the instant the
  input steps, a reversal pair within one or two periods that the fit cannot place from the
  positions at a low rate -- measured at 1 kHz: the fine pole biased to 10-17 vs 4.5 1/s),
  ``n dt`` in ``[0.6, 1] x T`` with
  ``fine_input b_2 T^2 = amplitude_2``, the peak excursion; at least 6 periods, with ``|A|``
  lowered to keep the peak at a low rate), ``(r_2, w_2)`` the nominal model's
  response to it, and the PID only a weak hold (``W_2``) of the deviation from that response
  (friction, disturbances, model error); else it holds neutral (``f_2 = r_2 = w_2 = 0``).

The held stage keeps its start position, so each stage is excited with the other held (issue 11).

Loop delay (realtime, a hardware driver): :meth:`StageExcitation.plan` gives the inputs of the
next ``horizon_periods`` periods (the command horizon of ``core.timing``): the same law on the
nominal model's rollout from the sample (the doublets exactly; the integrators' part held). A
late answer or a late tick therefore applies the planned excitation, and only the feedback of
the holds is late: at ``W_2 = 250 rad/s`` (crossover ~425 rad/s, phase margin ~65 deg) 1 ms of
delay costs ~24 deg; a long late tick plays a loop that settles on the nominal model rather
than a held push. A closed-loop staircase of the fine stage at 400 rad/s with a single pair
(the first design) left its window across the realtime loop's round trip and late ticks.

Arming (realtime, ``arm_s > 0``): until the loop has sampled on time (no gap beyond
``arm_max_gap_periods``) with both stages within their windows for ``arm_s``, the law holds
both stages (phase ``hold`` at experiment time 0) and the window does not abort (a Python
loop's first ticks come 10-100 ms apart; the stage host's own limits stay in force); then the
experiment starts (:attr:`StageExcitation.started_at`). Not armed within ``arm_timeout_s``
aborts.

The excitation is bounded three ways: the amplitudes, the input bound ``u_max`` (the output is
clipped there, far from the plant's saturation at 1), and a window: a stage farther than
``window_factor * amplitude_j`` from its start (or the fine stage beyond 0.9 of its stroke)
aborts the experiment (:attr:`ExcitationStatus.ABORTED`, zero input from then on, latched with a
reason). Velocities: the measured ones when given, else the backward difference of the positions.

:func:`simulate_excitation` runs the experiment offline against :class:`~.plant.DualStagePlant`
exactly as the excitation node runs it against the stage node in lockstep; with a loop model
(latency, jitter, late ticks: :class:`LoopModel`) as the realtime stage runs it
(:func:`simulate_excitation_record` also returns the input applied in every period).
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
from .plant import DualStagePlant, PlantConfig, phi1, phi2
from .spec import param, validate
from .timing import AppliedInputs

__all__ = [
    "ExcitationConfig",
    "ExcitationStatus",
    "LoopModel",
    "StageExcitation",
    "simulate_excitation",
    "simulate_excitation_record",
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
        "peak excursion of the fine doublets (nominal model) as a fraction of the fine stroke",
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
    fine_input: float = param(
        0.4,
        "largest feedforward input |A| of the fine doublets (normalized; below u_max: the hold's "
        "feedback needs the rest)",
        lo=0.0,
        lo_open=True,
        hi=1.0,
    )
    coarse_bandwidth_rad_s: float = param(
        20.0, "PID bandwidth W_1 of the coarse loop", unit="rad/s", lo=0.0, lo_open=True, hi=1e4
    )
    fine_bandwidth_rad_s: float = param(
        250.0,
        "PID bandwidth W_2 of the fine stage's hold (about the doublets' nominal response)",
        unit="rad/s",
        lo=0.0,
        lo_open=True,
        hi=1e5,
    )
    damping: float = param(0.8, "PID damping ratio zeta", lo=0.0, lo_open=True, hi=5.0)
    u_max: float = param(
        0.6, "bound of the excitation input |u_j| (normalized)", lo=0.0, lo_open=True, hi=1.0
    )
    window_factor: float = param(
        2.0,
        "abort when a stage leaves window_factor x its excitation half-range about its start",
        lo=1.0,
        hi=100.0,
    )
    horizon_periods: int = param(
        25,
        "pairs per command: the planned inputs of the next periods (the law on the nominal "
        "rollout, doublets exact), so a late answer or a late tick applies the planned excitation",
        lo=1,
        hi=500,
    )
    arm_s: float = param(
        0.0,
        "realtime: hold both stages until the loop has sampled on time (no sample gap beyond "
        "arm_max_gap_periods) for this long, then start the experiment (0 = at the first sample)",
        unit="s",
        lo=0.0,
        hi=60.0,
    )
    arm_max_gap_periods: int = param(
        5, "largest sample gap (periods) of an on-time loop while arming", lo=1, hi=1000
    )
    arm_timeout_s: float = param(
        5.0,
        "abort when the loop has not been on time for arm_s within this time",
        unit="s",
        lo=0.0,
        lo_open=True,
        hi=600.0,
    )
    seed: int = param(1, "seed of the staircase levels and the doublets", lo=0, hi=2**31 - 1)

    def __post_init__(self) -> None:
        validate(self)
        if self.fine_input >= self.u_max:
            raise ConfigurationError(
                f"excitation.fine_input = {self.fine_input:g}: expected below u_max = "
                f"{self.u_max:g} (the fine stage's hold needs the rest of the input range)"
            )

    @property
    def fine_amplitude_m(self) -> float:
        """Peak excursion of the fine doublets (nominal model) [m]."""
        return self.fine_stroke_fraction * self.fine_stroke_m

    @property
    def duration_s(self) -> float:
        """Whole experiment [s]."""
        return 2.0 * self.settle_s + self.coarse_s + self.fine_s


@dataclass(frozen=True)
class LoopModel:
    """Offline model of a realtime loop for :func:`simulate_excitation` (seeded).

    The command answering sample ``k`` is at the stage from period ``k + latency_periods + j``
    on (``j`` uniform in ``0 .. jitter_periods``); each period the stage applies the newest
    command there (pair ``m - k`` of its horizon, the last one held). A tick is late with
    probability ``late_tick_probability``: it integrates ``late_tick_periods`` periods before the
    next sample is published (the samples in between are never seen).
    """

    latency_periods: int = 0
    jitter_periods: int = 0
    late_tick_probability: float = 0.0
    late_tick_periods: int = 3
    seed: int = 0

    def __post_init__(self) -> None:
        ok = (
            0 <= self.latency_periods <= 100
            and 0 <= self.jitter_periods <= 100
            and 0.0 <= self.late_tick_probability < 1.0
            and 2 <= self.late_tick_periods <= 100
        )
        if not ok:
            raise ConfigurationError(
                f"{self!r}: expected latency and jitter in 0..100 periods, a late-tick "
                "probability in [0, 1) and late ticks of 2..100 periods"
            )


class ExcitationStatus(Enum):
    """Outcome of one :meth:`StageExcitation.step`."""

    RUNNING = "running"
    DONE = "done"
    ABORTED = "aborted"


#: shortest doublet step [periods]: the motion reverses at most every ~6 samples (the fit
#: refuses a record that reverses in more than 10 % of its samples)
_MIN_DOUBLET_PERIODS = 6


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
        self._ki = (self._kp[0] * w1 / 5.0, self._kp[1] * w2 / 5.0)
        self._levels = _staircase(c.seed, int(c.coarse_s / c.coarse_dwell_s) + 2)
        self._ff, self._rff, self._vff = self._doublets(nominal)
        n_all = len(self._ff)
        self._r1off = [self._coarse_offset(m * self.dt) for m in range(n_all)]
        self._zoh = tuple(
            (math.exp(-st.a * dt), dt * phi1(st.a * dt), dt * dt * phi2(st.a * dt), st.b)
            for st in (nominal.coarse, nominal.fine)
        )
        self._int = [0.0, 0.0]
        self._t0: float | None = None  # the experiment's start (armed)
        self._first: float | None = None  # the first sample
        self._last_bad = 0.0  # the last sample after a gap beyond arm_max_gap_periods
        self._t_prev: float | None = None
        self.started_at: float | None = None  # sample time [s] the experiment started at
        self._start = (0.0, 0.0)
        self._prev: tuple[float, float, float] | None = None
        self.status = ExcitationStatus.RUNNING
        self.reason = ""

    def _doublets(self, nominal: DualStageModel) -> tuple[list[float], list[float], list[float]]:
        """Feedforward of the fine phase per period and the nominal model's response to it."""
        c, dt = self.config, self.dt
        n_all = round(c.duration_s / dt) + c.horizon_periods + 2
        ff = [0.0] * n_all
        m0 = next(m for m in range(n_all) if self.phase(m * dt) == "fine")
        m_end = round(c.duration_s / dt)
        t_max = math.sqrt(c.fine_amplitude_m / (c.fine_input * nominal.fine.b))
        rng = random.Random(c.seed + 7919)
        m = m0
        sign = 0.0  # one sign for all the doublets of the experiment (the module docstring)
        while True:
            n = round(rng.uniform(0.6, 1.0) * t_max / dt)
            amp = c.fine_input * rng.uniform(0.5, 1.0)
            first = 1.0 if rng.random() < 0.5 else -1.0
            sign = sign or first
            amp *= sign
            if n < _MIN_DOUBLET_PERIODS:  # a low rate: longer and smaller, same peak
                n = _MIN_DOUBLET_PERIODS
                amp = math.copysign(
                    min(abs(amp), c.fine_amplitude_m / (nominal.fine.b * (n * dt) ** 2)), amp
                )
            if m + 4 * n > m_end:
                break
            for i in range(4 * n):
                ff[m + i] = amp if (i < n or i >= 3 * n) else -amp
            m += 4 * n
        a, b = nominal.fine.a, nominal.fine.b
        e, g, h = math.exp(-a * dt), dt * phi1(a * dt), dt * dt * phi2(a * dt)
        r, v = [0.0] * n_all, [0.0] * n_all
        for k in range(n_all - 1):
            r[k + 1] = r[k] + g * v[k] + h * b * ff[k]
            v[k + 1] = e * v[k] + g * b * ff[k]
        return ff, r, v

    def elapsed(self, t: float) -> float:
        """Experiment time [s] of the sample time ``t`` (0 before it started: arming)."""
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

    def _period(self, t: float) -> int:
        return max(0, min(len(self._ff) - 1, round(t / self.dt)))

    def _coarse_offset(self, t: float) -> float:
        c = self.config
        if self.phase(t) != "coarse":
            return 0.0
        return c.coarse_amplitude_m * self._levels[int((t - c.settle_s) / c.coarse_dwell_s)]

    def targets(self, t: float) -> tuple[float, float]:
        """Targets ``(r1, r2)`` [m] at experiment time ``t`` [s] (y1 absolute, y2 relative)."""
        m = self._period(t)
        return self._start[0] + self._r1off[m], self._rff[m]

    def _abort(self, reason: str) -> tuple[float, float]:
        self.status = ExcitationStatus.ABORTED
        self.reason = reason
        return 0.0, 0.0

    def step(
        self, t: float, y1: float, y2: float, v1: float | None = None, v2: float | None = None
    ) -> tuple[float, float]:
        """Input ``(u1, u2)`` for the sample at ``t`` [s] (any time origin; the first call
        starts the experiment). Zero once :attr:`status` is ``DONE`` or ``ABORTED``."""
        p = self.plan(t, y1, y2, v1, v2, 1)
        return p[0], p[1]

    def plan(
        self,
        t: float,
        y1: float,
        y2: float,
        v1: float | None = None,
        v2: float | None = None,
        horizon: int = 1,
    ) -> list[float]:
        """The inputs of the ``horizon`` periods from the sample at ``t`` [s], flat pairs
        ``[u1, u2, u1', u2', ...]`` (the command horizon of ``core.timing``): the fine doublets
        as planned, the feedback on the nominal model's rollout. Zero once done or aborted."""
        if not (isinstance(horizon, int) and 1 <= horizon <= self.config.horizon_periods):
            raise ConfigurationError(
                f"horizon = {horizon!r}: expected an integer in [1, "
                f"{self.config.horizon_periods}] (excitation.horizon_periods)"
            )
        zero = [0.0] * (2 * horizon)
        if self.status is not ExcitationStatus.RUNNING:
            return zero
        if not all(math.isfinite(x) for x in (t, y1, y2)):
            self._abort(f"non-finite sample t={t!r}, y1={y1!r}, y2={y2!r}")
            return zero
        c = self.config
        if self._first is None:
            self._first = self._last_bad = t
            self._start = (y1, y2)
        lim1 = c.window_factor * c.coarse_amplitude_m
        lim2 = min(c.window_factor * c.fine_amplitude_m, 0.9 * c.fine_stroke_m)
        why = ""
        if abs(y1 - self._start[0]) > lim1:
            why = (
                f"coarse stage left its window: |y1 - y1_start| = {abs(y1 - self._start[0]):.3g} m"
                f" > {c.window_factor:g} x coarse_amplitude_m = {lim1:.3g} m"
            )
        elif abs(y2) > lim2:
            why = f"fine stage left its window: |y2| = {abs(y2):.3g} m > {lim2:.3g} m"
        if self._t0 is None:  # arming: hold until the loop samples on time (module doc)
            gap = self._t_prev is not None and t - self._t_prev > (c.arm_max_gap_periods + 0.5) * (
                self.dt
            )
            if gap or why:  # a late tick, or a stage not (yet) within its window
                self._last_bad = t
            self._t_prev = t
            if t - self._last_bad >= c.arm_s - 1e-9 * self.dt and not why:
                self._t0 = self.started_at = t
            elif t - self._first > c.arm_timeout_s:
                self._abort(
                    f"the loop did not sample on time (gaps <= {c.arm_max_gap_periods} periods)"
                    f" with both stages within their windows for arm_s = {c.arm_s:g} s within "
                    f"arm_timeout_s = {c.arm_timeout_s:g} s" + (f" ({why})" if why else "")
                )
                return zero
        elif why:
            self._abort(why)
            return zero
        te = 0.0 if self._t0 is None else t - self._t0
        if self._t0 is not None and self.phase(te) == "done":
            self.status = ExcitationStatus.DONE
            return zero
        if v1 is None or v2 is None:
            if self._prev is None or t <= self._prev[0]:
                ev1 = ev2 = 0.0
            else:
                h = t - self._prev[0]
                ev1, ev2 = (y1 - self._prev[1]) / h, (y2 - self._prev[2]) / h
            v1 = ev1 if v1 is None else v1
            v2 = ev2 if v2 is None else v2
        # the integrators run over the real interval since the last sample (a late tick)
        h_int = self.dt if self._prev is None else max(self.dt, t - self._prev[0])
        self._prev = (t, y1, y2)
        m = self._period(te)
        um = c.u_max
        ff, rff, vff, r1off = self._ff, self._rff, self._vff, self._r1off
        last = len(ff) - 1
        r1 = self._start[0] + r1off[m]
        e1, e2 = r1 - y1, rff[m] - y2
        i1, i2 = self._int
        kp1, kp2 = self._kp
        kd1, kd2 = self._kd
        ki1, ki2 = self._ki
        u10 = kp1 * e1 + ki1 * i1 - kd1 * v1
        u20 = ff[m] + kp2 * e2 + ki2 * i2 - kd2 * (v2 - vff[m])
        if -um < u10 < um:
            self._int[0] += e1 * h_int
        if -um < u20 < um:
            self._int[1] += e2 * h_int
        # the horizon: the same law on the nominal model's rollout from this sample (the
        # doublets as planned; the integrators' part, their estimate of the disturbance, held
        # and not predicted), so a long late tick plays a loop that settles, not a held push
        out: list[float] = []
        (ce1, cg1, ch1, b1), (ce2, cg2, ch2, b2) = self._zoh
        d1, d2 = ki1 * i1, ki2 * i2
        py1, pv1, py2, pv2 = y1, v1, y2, v2
        r0 = self._start[0]
        for i in range(horizon):
            mi = m + i if m + i < last else last
            if i:
                u1 = d1 + kp1 * (r0 + r1off[mi] - py1) - kd1 * pv1
                u2 = ff[mi] + d2 + kp2 * (rff[mi] - py2) - kd2 * (pv2 - vff[mi])
            else:
                u1, u2 = u10, u20
            u1 = um if u1 > um else (-um if u1 < -um else u1)
            u2 = um if u2 > um else (-um if u2 < -um else u2)
            out.append(u1)
            out.append(u2)
            if i + 1 < horizon:
                w1, w2 = u1 - d1, u2 - d2
                py1, pv1 = py1 + cg1 * pv1 + ch1 * b1 * w1, ce1 * pv1 + cg1 * b1 * w1
                py2, pv2 = py2 + cg2 * pv2 + ch2 * b2 * w2, ce2 * pv2 + cg2 * b2 * w2
        return out


def simulate_excitation_record(
    plant_config: PlantConfig,
    nominal: DualStageModel,
    config: ExcitationConfig,
    control_rate_hz: float,
    *,
    delay_periods: int = 0,
    loop: LoopModel | None = None,
) -> tuple[RunData, AppliedInputs, dict[int, list[float]]]:
    """Run the experiment offline: its record, the input applied in each period and the
    commands (horizon pairs) by the period of the sample they answer.

    ``u[k]`` is the command computed from sample ``k`` (its first pair). Without ``loop``: the
    lockstep loop of the nodes, every period sampled; with ``delay_periods = d`` the plant applies
    the command of sample ``k`` from period ``k + d`` on (pair ``d`` of its horizon: a drive that
    plays the horizon). With ``loop`` (:class:`LoopModel`, ``delay_periods`` must be 0): the
    realtime loop, only the samples of its ticks recorded. ``yr`` holds the end-point target
    ``r1 + r2``. Raises :class:`ConfigurationError` when the experiment aborts.
    """
    if not (isinstance(delay_periods, int) and 0 <= delay_periods <= 100):
        raise ConfigurationError(
            f"delay_periods = {delay_periods!r}: expected an integer in [0, 100]"
        )
    if loop is not None and delay_periods:
        raise ConfigurationError("delay_periods: give the delay in the LoopModel (latency)")
    lm = loop if loop is not None else LoopModel(latency_periods=delay_periods)
    rng = random.Random(lm.seed)
    dt_ns = round(1e9 / control_rate_hz)
    dt = dt_ns * 1e-9
    plant = DualStagePlant(plant_config, dt)
    exc = StageExcitation(nominal, config, dt)
    horizon = config.horizon_periods
    n = round(config.duration_s / dt) + 1
    pending: list[tuple[int, int, list[float]]] = []  # (arrival period, sample, pairs)
    active: tuple[int, list[float]] | None = None
    rec: list[tuple[float, ...]] = []
    plans: dict[int, list[float]] = {}
    applied = np.full((n, 2), np.nan)
    delays = np.full(n, -1, dtype=np.int64)
    k = 0
    while k < n:
        m = plant.measure()
        t = k * dt
        pairs = exc.plan(t, m.y1, m.y2, m.v1, m.v2, horizon)
        if exc.status is ExcitationStatus.ABORTED:
            raise ConfigurationError(f"excitation aborted at t = {t:.4f} s: {exc.reason}")
        r1, r2 = exc.targets(t)
        p = plant.perturbation
        rec.append((t, m.y1, m.y2, r1 + r2, pairs[0], pairs[1], p[0], p[1]))
        plans[k] = pairs
        jit = rng.randint(0, lm.jitter_periods) if lm.jitter_periods else 0
        pending.append((k + lm.latency_periods + jit, k, pairs))
        late = lm.late_tick_probability > 0.0 and rng.random() < lm.late_tick_probability
        n_tick = min(lm.late_tick_periods if late else 1, n - k)
        # the tick (at the end of its periods) integrates them all with the newest command
        # at the stage by then
        for arr, ks, pp in pending:
            if arr <= k + n_tick - 1 and (active is None or ks > active[0]):
                active = (ks, pp)
        pending = [x for x in pending if x[0] > k + n_tick - 1]
        for _ in range(n_tick):
            if active is None:
                u1 = u2 = 0.0
            else:
                j = min(k - active[0], horizon - 1)
                u1, u2 = active[1][2 * j], active[1][2 * j + 1]
                delays[k] = k - active[0]
            plant.step(u1, u2)
            applied[k] = plant.applied
            k += 1
    tab = np.array(rec)
    zeros = np.zeros(tab.shape[0])
    run = RunData(
        t=tab[:, 0].copy(),
        y1=tab[:, 1].copy(),
        y2=tab[:, 2].copy(),
        yr=tab[:, 3].copy(),
        vr=zeros,
        ar=zeros.copy(),
        u=tab[:, 4:6].copy(),
        psi=tab[:, 6:8].copy(),
        info={"control_rate_hz": float(control_rate_hz), "fine_stroke_m": config.fine_stroke_m},
    )
    t_p = np.arange(n, dtype=np.float64) * dt
    return run, AppliedInputs(t=t_p, u=applied, delay=delays), plans


def simulate_excitation(
    plant_config: PlantConfig,
    nominal: DualStageModel,
    config: ExcitationConfig,
    control_rate_hz: float,
    *,
    delay_periods: int = 0,
    loop: LoopModel | None = None,
) -> RunData:
    """The record of :func:`simulate_excitation_record` (samples and first command pairs)."""
    return simulate_excitation_record(
        plant_config, nominal, config, control_rate_hz, delay_periods=delay_periods, loop=loop
    )[0]
