"""Offline closed loop: time-optimal reference + PCSMC controller + dual-stage plant, one rate.

The loop is the one the ROS lockstep nodes run, so a ROS run equals :func:`simulate` to 1e-9 m:

- sample times ``t_k = k * period_ns * 1e-9`` with ``period_ns = round(1e9 / control_rate_hz)``
  (integer nanoseconds, as ROS stamps), ``k = 0 .. N-1`` with
  ``N = floor(duration_ns / period_ns) + 1`` (the last sample is at or before ``duration_s``);
- at every ``k``, in this order: ``m_k = plant.measure()`` (the stage publishes ``joint_states``
  stamped ``t_k``) -> ``r_k = reference.sample(t_k)`` (the trajectory node answers ``/clock``)
  -> ``out_k = controller.step(m_k, r_k)`` -> ``plant.step(*out_k.u)`` (the stage applies the
  command over ``[t_k, t_k+1)``);
- the reference acceleration fed forward is the period average over the interval the command is
  held on, ``a_k = (v_r(t_k + dt) - v_r(t_k)) / dt`` (``ReferenceGenerator(...,
  average_period_s=dt)``, built the same way by the sweep and the trajectory node), not the
  instantaneous bang-bang value at ``t_k`` (docs/controller.md, ``ref_next``).

Initial state: the plant's ``y1_initial_m``, ``y2_initial_m`` at rest (as the stage node's
simulated driver; to start elsewhere set them and the trajectory's ``start_position_m``
together); the controller is constructed fresh and initializes itself on its first step (as the
controller node does). The run is deterministic (encoder noise, if enabled, is a pure function
of the plant's seed and the sample index).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .controller import ControllerConfig, PCSMCController
from .errors import ConfigurationError
from .limits import (
    FollowingErrorMonitor,
    LimitsConfig,
    MonitorResult,
    TravelLimits,
    check_work,
    move_peaks,
    reference_limits,
)
from .metrics import RunData
from .model import DualStageModel
from .plant import DualStagePlant, PlantConfig
from .spec import param, validate
from .timing import DelayConfig, InputSchedule, LateTicks
from .trajectory import ReferenceGenerator, RefSample, TrajectoryConfig

__all__ = [
    "RunData",
    "SafetyVerdict",
    "SimConfig",
    "period_ns",
    "safety_report",
    "safety_verdict",
    "sample_count",
    "simulate",
]


def period_ns(control_rate_hz: float) -> int:
    """Control period in integer nanoseconds, ``round(1e9 / rate)``."""
    return round(1e9 / control_rate_hz)


@dataclass(frozen=True)
class SimConfig:
    """One offline run: shared rate and nominal model, the three node configs, run options."""

    control_rate_hz: float = param(
        5000.0, "control rate of the whole loop (docs/simulation.md)", unit="Hz", lo=1.0, hi=1e6
    )
    nominal: DualStageModel = field(default_factory=DualStageModel)
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    plant: PlantConfig = field(default_factory=PlantConfig)
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    delay: DelayConfig = field(default_factory=DelayConfig)
    duration_s: float = param(
        0.0, "simulated duration (0 = end of the reference + tail_s)", unit="s", lo=0.0, hi=3600.0
    )
    tail_s: float = param(
        0.1, "time simulated after the reference ends when duration_s = 0", unit="s", lo=0.0
    )
    settle_tolerance_m: float = param(
        1e-6, "end-point error band for the settle time", unit="m", lo=0.0, lo_open=True
    )
    reference: str = param(
        "time_optimal",
        "reference shape: the time-optimal profile, or a step to the first target at t=0",
        choices=("time_optimal", "step"),
    )

    def __post_init__(self) -> None:
        validate(self)
        travel = TravelLimits(self.limits.travel)  # every target checked where it enters
        for i, target in enumerate(self.trajectory.targets_m):
            travel.require(f"trajectory.targets_m[{i}]", target)
        travel.require("trajectory.start_position_m", self.trajectory.start_position_m)

    @property
    def period_ns(self) -> int:
        """Control period [ns]."""
        return period_ns(self.control_rate_hz)

    @property
    def dt(self) -> float:
        """Control period [s] as the nodes use it, ``period_ns * 1e-9``."""
        return self.period_ns * 1e-9


class _StepReference:
    """Step reference: the first target at every ``t >= 0`` (velocity, acceleration 0)."""

    def __init__(self, target: float) -> None:
        self._sample = RefSample(position=target, velocity=0.0, acceleration=0.0)
        self.end_time = 0.0

    def sample(self, t: float) -> RefSample:
        return self._sample


def sample_count(cfg: SimConfig, end_time_s: float) -> int:
    """Number of samples ``N`` for ``cfg`` when the reference ends at ``end_time_s``.

    Bounded work: more than ``cfg.limits.max_samples`` raises :class:`ConfigurationError` naming
    the duration, the rate and the limit (checked before anything is allocated).
    """
    duration = cfg.duration_s if cfg.duration_s > 0.0 else end_time_s + cfg.tail_s
    n = duration * 1e9 / cfg.period_ns + 1
    check_work(f"run of {duration:.6g} s at {cfg.control_rate_hz:g} Hz", n, cfg.limits.max_samples)
    return round(duration * 1e9) // cfg.period_ns + 1


def simulate(cfg: SimConfig) -> RunData:
    """Run the closed loop of ``cfg`` and return its time series (deterministic).

    Building the controller checks its gains against the discrete-time stability bound for the
    period (:func:`~dualstage_ros.core.controller.check_stability`): outside it, it raises
    :class:`StabilityError` (``controller.on_unstable = "error"``, the default) or warns loudly
    (``"warn"``) before the run goes ahead.
    """
    dt_ns = cfg.period_ns
    dt = dt_ns * 1e-9

    ref: ReferenceGenerator | _StepReference
    if cfg.reference == "step":
        if not cfg.trajectory.targets_m:
            raise ConfigurationError("trajectory.targets_m: a step reference needs a target [m]")
        ref = _StepReference(cfg.trajectory.targets_m[0])
    else:
        ref = ReferenceGenerator(
            cfg.nominal.coarse,
            cfg.trajectory,
            t0=0.0,
            average_period_s=dt,
            travel=TravelLimits(cfg.limits.travel),
        )
    n = sample_count(cfg, ref.end_time)
    plant = DualStagePlant(cfg.plant, dt)
    ctrl = PCSMCController(cfg.nominal, cfg.controller, dt)
    labels = tuple(ctrl.INTERNAL_LABELS)

    if cfg.delay.active:
        return _simulate_delayed(cfg, ref, n, plant, ctrl)
    # one flat record list per run (list.extend + one numpy conversion is the cheapest way to
    # collect per-step Python floats): y1, y2, yr, vr, ar, u1, u2, psi1, psi2 per step
    rec: list[float] = []
    flat: list[float] = []
    rec_add, flat_add = rec.extend, flat.extend
    measure, sample, step, plant_step = plant.measure, ref.sample, ctrl.step, plant.step
    for k in range(n):
        m = measure()  # 1. stage state at t_k (joint_states stamped t_k)
        r = sample(k * dt_ns * 1e-9)  # 2. reference at t_k
        out = step(m.y1, m.y2, m.v1, m.v2, r)  # 3. controller -> u_k
        u = out.u
        plant_step(u[0], u[1])  # 4. u_k applied over [t_k, t_k+1)
        p = plant.perturbation  # true psi, mean over [t_k, t_k+1), like u_k
        rec_add((m.y1, m.y2, r.position, r.velocity, r.acceleration, u[0], u[1], p[0], p[1]))
        flat_add(out.internals)

    return _run_data(rec, flat, n, labels, dt_ns, _run_info(cfg, ref))


def _simulate_delayed(
    cfg: SimConfig,
    ref: ReferenceGenerator | _StepReference,
    n: int,
    plant: DualStagePlant,
    ctrl: PCSMCController,
) -> RunData:
    """The loop with the delay model ``cfg.delay`` (core.timing): the stage applies the horizon
    rule with ``D = delay.periods``; a late tick (seeded) integrates ``late_tick_periods``
    periods before the next sample. The controller steps at the samples only (``periods`` = the
    real interval), is told the input applied over the last period (``joint_states.effort``, as
    the realtime node is) and plans ``horizon_periods`` pairs from the reference samples ahead
    (the trajectory node's ``lead_periods``). Every period is recorded: state, reference, ``u`` =
    the command at a sample (as without the model), the input applied at a period without a
    sample (a late tick); ``internals`` are those of the last controller step."""
    dt_ns = cfg.period_ns
    labels = tuple(ctrl.INTERNAL_LABELS)
    horizon = cfg.controller.horizon_periods
    sched = InputSchedule(cfg.delay.periods)
    late = LateTicks(cfg.delay)
    rec: list[float] = []
    flat: list[float] = []
    sample = ref.sample
    k = 0
    last = -1
    internals: tuple[float, ...] = ()
    while k < n:
        m = plant.measure()
        r = sample(k * dt_ns * 1e-9)
        applied = plant.applied if last >= 0 else None
        out = ctrl.step(m.y1, m.y2, m.v1, m.v2, r, applied, periods=1 if last < 0 else k - last)
        internals = out.internals
        if horizon > 1:
            ahead = [sample((k + j) * dt_ns * 1e-9) for j in range(1, horizon)]
            pairs: list[float] | tuple[float, float] = ctrl.plan(ahead)
        else:
            pairs = out.u
        sched.push(k, pairs)
        last = k
        for j in range(late.next()):
            if k >= n:
                break
            if j:
                m = plant.measure()
                r = sample(k * dt_ns * 1e-9)
            u1, u2 = sched.input_for(k)
            plant.step(u1, u2)
            p = plant.perturbation
            c1, c2 = out.u if j == 0 else (u1, u2)  # the command; between samples, applied
            rec.extend((m.y1, m.y2, r.position, r.velocity, r.acceleration, c1, c2, p[0], p[1]))
            flat.extend(internals)
            k += 1
    return _run_data(rec, flat, n, labels, dt_ns, _run_info(cfg, ref))


def _run_data(
    rec: list[float],
    flat: list[float],
    n: int,
    labels: tuple[str, ...],
    dt_ns: int,
    info: dict[str, float],
) -> RunData:
    """RunData of ``n`` samples from the flat records ``(y1, y2, yr, vr, ar, u1, u2, psi1, psi2)``
    and the controller internals (``labels``), sample times ``k * dt_ns`` [ns] in seconds."""
    arr = np.array(rec, dtype=np.float64).reshape(n, 9)
    return RunData(
        t=(np.arange(n, dtype=np.int64) * dt_ns * 1e-9).astype(np.float64),
        y1=arr[:, 0].copy(),
        y2=arr[:, 1].copy(),
        yr=arr[:, 2].copy(),
        vr=arr[:, 3].copy(),
        ar=arr[:, 4].copy(),
        u=arr[:, 5:7].copy(),
        internals=np.array(flat, dtype=np.float64).reshape(n, len(labels)),
        internal_labels=labels,
        psi=arr[:, 7:9].copy(),
        info=info,
    )


def _run_info(cfg: SimConfig, ref: ReferenceGenerator | _StepReference) -> dict[str, float]:
    info: dict[str, float] = {
        "control_rate_hz": float(cfg.control_rate_hz),
        "period_s": cfg.dt,
        "settle_tolerance_m": cfg.settle_tolerance_m,
        "fine_stroke_m": float(cfg.plant.fine_stroke_m),
    }
    if isinstance(ref, ReferenceGenerator):
        info["alpha"] = float(cfg.trajectory.alpha)
        lim = reference_limits(cfg.nominal.coarse, cfg.trajectory.alpha)
        info["ref_velocity_bound_mps"] = lim.max_velocity_mps
        info["ref_acceleration_bound_mps2"] = lim.max_acceleration_mps2
        peaks = [move_peaks(s) for s in ref.segments]
        info["ref_peak_velocity_mps"] = max((p[0] for p in peaks), default=0.0)
        info["ref_peak_acceleration_mps2"] = max((p[1] for p in peaks), default=0.0)
        moving = [s for s in ref.segments if s.t_final > s.t_start]
        if moving:
            info["t_start_s"] = float(moving[0].t_start)
            info["t_switch_s"] = float(moving[0].t_switch)
            info["t_final_s"] = float(moving[-1].t_final)
        else:
            info["t_start_s"] = info["t_switch_s"] = info["t_final_s"] = 0.0
    else:
        info["alpha"] = math.nan
        info["t_start_s"] = info["t_switch_s"] = info["t_final_s"] = 0.0
    return info


@dataclass(frozen=True)
class SafetyVerdict:
    """Would the nodes' safety envelope have tripped on this run? (:func:`safety_verdict`)

    ``trip``: the reason of the first trip (``""``: none), ``t_trip_s`` its sample time (NaN:
    none); ``max_following_error_m`` the largest ``|e|`` of the run and the windows it is
    checked against.
    """

    trip: str
    t_trip_s: float
    max_following_error_m: float
    moving_window_m: float
    rest_window_m: float

    def to_dict(self) -> dict[str, object]:
        return {
            "safety_trip": self.trip or None,
            "safety_trip_time_s": None if math.isnan(self.t_trip_s) else self.t_trip_s,
            "max_following_error_m": self.max_following_error_m,
            "following_error_moving_m": self.moving_window_m,
            "following_error_rest_m": self.rest_window_m,
        }


def safety_verdict(cfg: SimConfig, data: RunData) -> SafetyVerdict:
    """Replay the stage's travel check and the following-error monitor over a recorded run.

    The offline loop itself does not stop (its result is the run as simulated); this says
    whether the nodes, with the same ``cfg.limits``, would have latched a safe stop, and when.
    The error is the end-point error ``e = r - (y1 + y2)``; the reference moves while its
    velocity or acceleration is non-zero.
    """
    travel = TravelLimits(cfg.limits.travel)
    fe = FollowingErrorMonitor(cfg.limits.following_error)
    y1, y2, yr = data.y1, data.y2, data.yr
    moving = (data.vr != 0.0) | (data.ar != 0.0)
    e = yr - (y1 + y2)
    trip, t_trip = "", math.nan
    t_ns = np.arange(len(data.t), dtype=np.int64) * cfg.period_ns
    for k in range(len(data.t)):
        res, which, value = travel.check_position(float(y1[k]), float(y2[k]))
        if not res.ok:
            trip = travel.reason(f"measured {which}", value, res)
            t_trip = float(data.t[k])
            break
        res_fe = fe.update(int(t_ns[k]), float(e[k]), bool(moving[k]), float(yr[k] - y1[k]))
        if res_fe is MonitorResult.TRIPPED:
            trip, t_trip = fe.reason, float(data.t[k])
            break
    max_e = float(np.max(np.abs(e))) if len(e) else 0.0
    fcfg = cfg.limits.following_error
    return SafetyVerdict(trip, t_trip, max_e, fcfg.moving_m, fcfg.rest_m)


def safety_report(cfg: SimConfig, data: RunData) -> dict[str, object]:
    """The safety keys of a run's result (``dualstage simulate`` and ``dualstage run``): the
    :func:`safety_verdict` of ``data`` and the reference limits of ``cfg``'s plan (bounds
    ``alpha b / a``, ``2 alpha b`` and the peaks of its moves)."""
    out = safety_verdict(cfg, data).to_dict()
    lim = reference_limits(cfg.nominal.coarse, cfg.trajectory.alpha)
    gen = ReferenceGenerator(cfg.nominal.coarse, cfg.trajectory, t0=0.0)
    peaks = [move_peaks(s) for s in gen.segments]
    out["ref_velocity_bound_mps"] = lim.max_velocity_mps
    out["ref_acceleration_bound_mps2"] = lim.max_acceleration_mps2
    out["ref_peak_velocity_mps"] = max((p[0] for p in peaks), default=0.0)
    out["ref_peak_acceleration_mps2"] = max((p[1] for p in peaks), default=0.0)
    return out
