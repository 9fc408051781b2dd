"""Robustness sweep: one scenario over a batch of mismatched plants, vectorized across the batch.

The scenario (reference, controller, control rate) is that of a :class:`SimConfig`; the true
plants differ from ``cfg.plant`` by per-member factors drawn deterministically (seeded):

- ``b`` of each stage times ``1 + U(-b_mismatch, b_mismatch)`` (independently per stage),
- ``a`` of each stage times ``1 + U(-a_mismatch, a_mismatch)``,
- friction (Coulomb, Stribeck, viscous) of both stages times ``U(1, friction_scale_max)``,
- disturbance amplitudes (step, sine) times ``U(0, disturbance_scale_max)``, sine frequencies
  times ``U(1/f, f)`` (``f = frequency_scale_max``, log-uniform) and the disturbance step times
  shifted by ``U(-1, 1) * step_time_jitter_s``.

Member 0 is the unmodified scenario; with ``corners`` the next 8 members are the extreme
corners: every combination of ``b1``, ``b2`` at ``1 +- b_mismatch`` and ``a`` (both stages) at
``1 +- a_mismatch``, with friction at ``friction_scale_max`` and disturbances at
``disturbance_scale_max``. A member with ``b1 < alpha`` times the nominal cannot follow the
derated reference at all (it needs ``|u1| > 1``): the worst case shows that limit honestly.

The loop is :func:`~dualstage_ros.core.simulate.simulate`'s (measure
-> reference -> controller -> plant), run on :class:`BatchPlant` and
:class:`BatchPCSMCController`; member ``i`` equals the scalar ``simulate`` of its plant.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .controller import BatchPCSMCController
from .limits import check_work
from .metrics import Metrics, RunData, compute_metrics
from .plant import BatchPlant, PlantConfig
from .simulate import SimConfig, _run_info, sample_count
from .spec import param, validate
from .trajectory import ReferenceGenerator

__all__ = ["SweepConfig", "SweepResult", "format_sweep", "member_plants", "run_sweep"]

FloatArray = NDArray[np.float64]

#: the metrics summarized (all "smaller is better")
SUMMARY_KEYS: tuple[str, ...] = (
    "settle_time_s",
    "max_abs_error_m",
    "rms_error_m",
    "max_abs_error_after_m",
    "final_abs_error_m",
    "max_abs_fine_m",
    "saturation_fraction",
    "control_effort",
)


@dataclass(frozen=True)
class SweepConfig:
    """How the batch of true plants is drawn (see the module docstring)."""

    size: int = param(64, "number of plants in the batch", lo=1, hi=100000)
    b_mismatch: float = param(0.3, "max relative error of each stage's b", lo=0.0, hi=0.9)
    a_mismatch: float = param(0.3, "max relative error of each stage's a", lo=0.0, hi=0.9)
    friction_scale_max: float = param(2.0, "friction multiplied by up to this", lo=1.0, hi=10.0)
    disturbance_scale_max: float = param(
        1.5, "disturbance amplitudes multiplied by up to this", lo=0.0, hi=10.0
    )
    frequency_scale_max: float = param(
        2.0, "sine frequencies multiplied by a factor in [1/f, f]", lo=1.0, hi=10.0
    )
    step_time_jitter_s: float = param(
        0.01, "disturbance step times shifted by up to this", unit="s", lo=0.0, hi=10.0
    )
    corners: bool = param(True, "include the extreme corners after the nominal member")
    seed: int = param(0, "seed of the random draws", lo=0, hi=2**32 - 1)

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class Member:
    """Factors applied to the scenario's plant for one batch member."""

    b1: float = 1.0
    b2: float = 1.0
    a1: float = 1.0
    a2: float = 1.0
    friction: float = 1.0
    disturbance: float = 1.0
    frequency: float = 1.0
    step_shift_s: float = 0.0

    def apply(self, plant: PlantConfig) -> PlantConfig:
        """The plant with these factors applied (validated)."""
        pert = plant.perturbation

        def stage(sp: Any, freq: float) -> Any:
            fr = sp.friction
            friction = dataclasses.replace(
                fr,
                coulomb=fr.coulomb * self.friction,
                stribeck=fr.stribeck * self.friction,
                viscous=fr.viscous * self.friction,
            )
            step = dataclasses.replace(
                sp.step,
                amplitude=max(-1.0, min(1.0, sp.step.amplitude * self.disturbance)),
                time_s=max(0.0, sp.step.time_s + self.step_shift_s),
            )
            sine = dataclasses.replace(
                sp.sine,
                amplitude=max(-1.0, min(1.0, sp.sine.amplitude * self.disturbance)),
                frequency_hz=sp.sine.frequency_hz * freq,
            )
            return dataclasses.replace(sp, friction=friction, step=step, sine=sine)

        return dataclasses.replace(
            plant,
            coarse=dataclasses.replace(
                plant.coarse, a=plant.coarse.a * self.a1, b=plant.coarse.b * self.b1
            ),
            fine=dataclasses.replace(
                plant.fine, a=plant.fine.a * self.a2, b=plant.fine.b * self.b2
            ),
            perturbation=dataclasses.replace(
                pert,
                coarse=stage(pert.coarse, self.frequency),
                fine=stage(pert.fine, self.frequency),
            ),
        )


def members(sweep: SweepConfig) -> list[Member]:
    """The factors of every batch member (deterministic for a given ``sweep``)."""
    out = [Member()]
    s = sweep
    if s.corners:
        for sb1 in (-1.0, 1.0):
            for sb2 in (-1.0, 1.0):
                for sa in (-1.0, 1.0):
                    out.append(
                        Member(
                            b1=1.0 + sb1 * s.b_mismatch,
                            b2=1.0 + sb2 * s.b_mismatch,
                            a1=1.0 + sa * s.a_mismatch,
                            a2=1.0 + sa * s.a_mismatch,
                            friction=s.friction_scale_max,
                            disturbance=s.disturbance_scale_max,
                        )
                    )
    rng = np.random.default_rng(s.seed)
    lf = math.log(s.frequency_scale_max)
    while len(out) < s.size:
        u = rng.uniform(-1.0, 1.0, 8)
        out.append(
            Member(
                b1=1.0 + s.b_mismatch * float(u[0]),
                b2=1.0 + s.b_mismatch * float(u[1]),
                a1=1.0 + s.a_mismatch * float(u[2]),
                a2=1.0 + s.a_mismatch * float(u[3]),
                friction=1.0 + (s.friction_scale_max - 1.0) * 0.5 * (1.0 + float(u[4])),
                disturbance=s.disturbance_scale_max * 0.5 * (1.0 + float(u[5])),
                frequency=math.exp(lf * float(u[6])),
                step_shift_s=s.step_time_jitter_s * float(u[7]),
            )
        )
    return out[: s.size]


def member_plants(cfg: SimConfig, sweep: SweepConfig) -> list[PlantConfig]:
    """The true plant of every member: ``cfg.plant`` with the member's factors."""
    return [m.apply(cfg.plant) for m in members(sweep)]


@dataclass
class SweepResult:
    """Per-member metrics of a sweep and their median / worst case."""

    members: list[Member]
    metrics: list[Metrics]
    runs: list[RunData] = field(repr=False)
    wall_s: float = 0.0
    steps: int = 0

    @property
    def size(self) -> int:
        return len(self.metrics)

    def column(self, key: str) -> FloatArray:
        """Metric ``key`` of every member (unsettled settle times are ``inf``)."""
        vals = [float(getattr(m, key)) for m in self.metrics]
        if key == "settle_time_s":
            vals = [
                math.inf if not m.settled else v for m, v in zip(self.metrics, vals, strict=True)
            ]
        return np.asarray(vals, dtype=np.float64)

    def median(self, key: str) -> float:
        return float(np.median(self.column(key)))

    def worst(self, key: str) -> tuple[float, int]:
        """Largest value of ``key`` and the member index where it occurs."""
        col = self.column(key)
        i = int(np.argmax(col))
        return float(col[i]), i

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (infinite settle time -> ``None``)."""

        def clean(v: float) -> float | None:
            return v if math.isfinite(v) else None

        out: dict[str, Any] = {
            "size": self.size,
            "plant_steps_per_s": self.steps * self.size / self.wall_s if self.wall_s else None,
            "settled_fraction": float(np.mean([m.settled for m in self.metrics])),
            "median": {k: clean(self.median(k)) for k in SUMMARY_KEYS},
            "worst": {},
        }
        for k in SUMMARY_KEYS:
            v, i = self.worst(k)
            out["worst"][k] = {
                "value": clean(v),
                "member": i,
                "factors": dataclasses.asdict(self.members[i]),
            }
        return out


def run_sweep(
    cfg: SimConfig, sweep: SweepConfig | None = None, keep_runs: bool = True
) -> SweepResult:
    """Run the scenario ``cfg`` over the batch of plants of ``sweep`` (vectorized)."""
    sweep = SweepConfig() if sweep is None else sweep
    facs = members(sweep)
    plants = [m.apply(cfg.plant) for m in facs]
    bsz = len(plants)
    dt_ns = cfg.period_ns
    dt = dt_ns * 1e-9
    ref = ReferenceGenerator(cfg.nominal.coarse, cfg.trajectory, t0=0.0, average_period_s=dt)
    if cfg.reference == "step":
        raise NotImplementedError("sweep: only the time-optimal reference is supported")
    n = sample_count(cfg, ref.end_time)
    check_work(f"sweep of {bsz} plants x {n} samples", n * bsz, cfg.limits.max_samples)
    plant = BatchPlant(plants, dt)
    ctrl = BatchPCSMCController(cfg.nominal, cfg.controller, dt, bsz)
    y1 = np.empty((n, bsz))
    y2 = np.empty((n, bsz))
    u = np.empty((n, bsz, 2))
    psi = np.empty((n, bsz, 2))
    t = np.empty(n)
    yr = np.empty(n)
    vr = np.empty(n)
    ar = np.empty(n)
    start = time.perf_counter()
    for k in range(n):
        tk = k * dt_ns * 1e-9
        m = plant.measure()
        r = ref.sample(tk)
        out = ctrl.step(m.y1, m.y2, m.v1, m.v2, r)
        plant.step(out.u[:, 0], out.u[:, 1])
        t[k] = tk
        y1[k] = m.y1
        y2[k] = m.y2
        yr[k], vr[k], ar[k] = r.position, r.velocity, r.acceleration
        u[k] = out.u
        p1, p2 = plant.perturbation
        psi[k, :, 0] = p1
        psi[k, :, 1] = p2
    wall = time.perf_counter() - start
    runs: list[RunData] = []
    metrics: list[Metrics] = []
    for i in range(bsz):
        info = _run_info(dataclasses.replace(cfg, plant=plants[i]), ref)
        run = RunData(
            t=t, y1=y1[:, i], y2=y2[:, i], yr=yr, vr=vr, ar=ar, u=u[:, i], psi=psi[:, i], info=info
        )
        metrics.append(compute_metrics(run, cfg.settle_tolerance_m))
        if keep_runs:
            runs.append(run)
    return SweepResult(members=facs, metrics=metrics, runs=runs, wall_s=wall, steps=n)


_ROWS: tuple[tuple[str, str, float, str], ...] = (
    ("settle_time_s", "settle time", 1e3, "ms"),
    ("max_abs_error_m", "max |e|", 1e6, "um"),
    ("rms_error_m", "RMS e", 1e6, "um"),
    ("max_abs_error_after_m", "max |e| after move", 1e6, "um"),
    ("final_abs_error_m", "final |e|", 1e6, "um"),
    ("max_abs_fine_m", "max |y2|", 1e6, "um"),
    ("saturation_fraction", "saturated samples", 100.0, "%"),
    ("control_effort", "effort", 1.0, "s"),
)


def format_sweep(result: SweepResult) -> str:
    """Text table: median and worst case of every summarized metric (and who is worst)."""
    d = result.to_dict()
    lines = [
        f"robustness sweep: {result.size} plants (b, a +-mismatch, friction up to x"
        f"{_fmt(result.members)}), settled {100 * d['settled_fraction']:.0f} %, "
        f"{d['plant_steps_per_s'] or 0:.3g} plant-steps/s",
        f"  {'metric':<22s} {'median':>10s} {'worst':>10s}  unit  worst member factors",
    ]
    for key, label, scale, unit in _ROWS:
        med = d["median"][key]
        w = d["worst"][key]
        ms = "never" if med is None else f"{med * scale:.4g}"
        ws = "never" if w["value"] is None else f"{w['value'] * scale:.4g}"
        f = w["factors"]
        who = (
            f"b {f['b1']:.2f}/{f['b2']:.2f} a {f['a1']:.2f}/{f['a2']:.2f} "
            f"fric x{f['friction']:.2f} dist x{f['disturbance']:.2f}"
        )
        lines.append(f"  {label:<22s} {ms:>10s} {ws:>10s}  {unit:<4s}  #{w['member']}: {who}")
    return "\n".join(lines)


def _fmt(ms: list[Member]) -> str:
    return f"{max(m.friction for m in ms):.2g}"
