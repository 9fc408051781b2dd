"""Deterministic replay of a realtime run's timing: the offline prediction of what the timer
loop did, given when each tick and each answer really happened (ROS-free).

A realtime run differs from lockstep only in its timing (docs/DESIGN.md "Timing"): the stage
ticks on the wall clock, a late tick integrates several periods before it takes the next sample
(the sample grid then has a gap), and an answer that arrives after the stage's next tick is
applied from the tick after it (``core.timing``: the horizon rule plays the pairs it planned).
Both are recorded in the bag (``bag.load_ticks``): the sample indices ``k_i`` on the grid and,
for each answer, the index of the newest sample published before it (``arrival_i``; ``i`` = on
time). :func:`replay` runs the offline loop of ``cfg`` with exactly that timing:

- at each recorded sample ``k_i``: ``m = plant.measure()``, the reference ``r(k_i T)`` (rest
  before the move start, t = 0), the controller steps over the real interval
  ``periods = k_i - k_{i-1}`` with the input the stage applied last, and plans its horizon
  from the reference samples ahead (``horizon_periods``, as the controller node does);
- the answers that reached the stage before tick ``i + 1`` (``arrival <= i``) are pushed into
  the stage's :class:`~dualstage_ros.core.timing.InputSchedule`; then the periods
  ``k_i .. k_{i+1} - 1`` are integrated, each with the input the horizon rule gives it;
- an answer that never arrived is never applied; before the first one the input is zero;
- a sample interval over :data:`MAX_GAP_PERIODS` restarts the controller there, as the node.

With the timing of a run where every answer was on time and no tick was late this is the
lockstep loop (``core.simulate``), to rounding. So the replay separates what the timing costs
(replay vs lockstep: the prediction) from what the implementation adds (run vs replay: zero for
a correct realtime loop, up to the effect of the few periods whose answer reached the stage at
its tick, where the bag's publish times cannot tell the order).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .controller import PCSMCController
from .errors import InputError
from .metrics import RunData
from .plant import DualStagePlant
from .simulate import SimConfig, _run_info
from .timing import InputSchedule
from .trajectory import ReferenceGenerator, RefSample

__all__ = ["MAX_GAP_PERIODS", "Warmup", "replay"]

#: a sample interval longer than this restarts the controller (the controller node's rule)
MAX_GAP_PERIODS = 50


@dataclass(frozen=True)
class Warmup:
    """Recorded samples fed to the controller before the replay starts (open loop: the
    controller's observer and velocity history then hold what the run's had learned).

    ``k``: their grid indices (increasing, before the replay's first); ``y1, y2, v1, v2``: the
    measurements [m, m/s]; ``u``: ``(n, 2)`` the input applied over the period after each (the
    command answering it).
    """

    k: NDArray[np.int64]
    y1: NDArray[np.float64]
    y2: NDArray[np.float64]
    v1: NDArray[np.float64]
    v2: NDArray[np.float64]
    u: NDArray[np.float64]


def replay(
    cfg: SimConfig,
    k: Sequence[int] | NDArray[np.int64],
    arrival: Sequence[int] | NDArray[np.int64],
    warmup: Warmup | None = None,
) -> RunData:
    """The loop of ``cfg`` with the recorded timing (module doc); samples at ``k`` only.

    ``k``: increasing sample indices on the grid (``t = k T``, negative before the move
    start); ``arrival[i]``: index ``j >= i`` of the newest sample published before the answer to
    sample ``i`` (``-1``: never answered); ``warmup``: recorded samples the controller steps
    through first (:class:`Warmup`; the plant starts at ``cfg.plant``'s initial positions, at
    rest). Returns the samples ``t_i = k_i T`` with the input applied over the period that
    starts at each.
    """
    ks = np.asarray(k, dtype=np.int64)
    arr = np.asarray(arrival, dtype=np.int64)
    n = int(ks.shape[0])
    if n == 0 or arr.shape != (n,):
        raise InputError(
            f"replay: expected >= 1 sample index and one arrival per sample, got {ks.shape} "
            f"and {arr.shape}"
        )
    if n > 1 and not np.all(np.diff(ks) > 0):
        raise InputError("replay: expected strictly increasing sample indices k")
    if np.any((arr >= 0) & (arr < np.arange(n))):
        raise InputError("replay: an answer cannot arrive before its sample (arrival >= i)")
    dt_ns = cfg.period_ns
    dt = dt_ns * 1e-9
    ref = ReferenceGenerator(cfg.nominal.coarse, cfg.trajectory, t0=0.0, average_period_s=dt)
    rest = ref.sample(0.0)
    rest = RefSample(rest.position, 0.0, 0.0)

    def sample(m: int) -> RefSample:
        return rest if m < 0 else ref.sample(m * dt)

    plant = DualStagePlant(cfg.plant, dt)
    ctrl = PCSMCController(cfg.nominal, cfg.controller, dt)
    horizon = cfg.controller.horizon_periods
    sched = InputSchedule(cfg.delay.periods)
    pending: dict[int, list[tuple[int, Sequence[float]]]] = {}
    rec = np.zeros((n, 9))
    labels = tuple(ctrl.INTERNAL_LABELS)
    internals = np.zeros((n, len(labels)))
    m_period = int(ks[0])  # the period the plant is at
    last = -1
    prev_u: tuple[float, float] | None = None
    if warmup is not None:
        wk = np.asarray(warmup.k, dtype=np.int64)
        if wk.shape[0] and (np.any(np.diff(wk) <= 0) or int(wk[-1]) >= int(ks[0])):
            raise InputError("replay: warm-up indices must increase and precede k")
        for j in range(wk.shape[0]):
            kj = int(wk[j])
            gap = 1 if last < 0 else kj - last
            if gap > MAX_GAP_PERIODS:
                ctrl.reset(float(warmup.y1[j]), float(warmup.y2[j]))
                prev_u, gap = None, 1
            ctrl.step(
                float(warmup.y1[j]), float(warmup.y2[j]), float(warmup.v1[j]),
                float(warmup.v2[j]), sample(kj), prev_u, periods=gap,
            )  # fmt: skip
            prev_u = (float(warmup.u[j, 0]), float(warmup.u[j, 1]))
            last = kj
    for i in range(n):
        ki = int(ks[i])
        meas = plant.measure()
        r = sample(ki)
        applied = plant.applied if i > 0 else prev_u
        periods = 1 if last < 0 else ki - last
        if periods > MAX_GAP_PERIODS:  # as the controller node: restart there (bumpless)
            ctrl.reset(meas.y1, meas.y2)
            applied, periods = None, 1
        out = ctrl.step(meas.y1, meas.y2, meas.v1, meas.v2, r, applied, periods=periods)
        last = ki
        internals[i] = out.internals
        if horizon > 1:
            pairs: Sequence[float] = ctrl.plan([sample(ki + j) for j in range(1, horizon)])
        else:
            pairs = out.u
        a = int(arr[i])
        if a >= 0:
            pending.setdefault(a, []).append((ki, tuple(pairs)))
        for kc, p in pending.pop(i, ()):  # answers that reached the stage before tick i + 1
            sched.push(kc, p)
        k_next = int(ks[i + 1]) if i + 1 < n else ki + 1
        first_u = (0.0, 0.0)
        for mm in range(m_period, k_next):
            u1, u2 = sched.input_for(mm)
            if mm == ki:
                first_u = (u1, u2)
            plant.step(u1, u2)
        m_period = k_next
        psi = plant.perturbation
        rec[i] = (meas.y1, meas.y2, r.position, r.velocity, r.acceleration, *first_u, *psi)
    return RunData(
        t=ks.astype(np.float64) * dt,
        y1=rec[:, 0].copy(),
        y2=rec[:, 1].copy(),
        yr=rec[:, 2].copy(),
        vr=rec[:, 3].copy(),
        ar=rec[:, 4].copy(),
        u=rec[:, 5:7].copy(),
        internals=internals,
        internal_labels=labels,
        psi=rec[:, 7:9].copy(),
        info=_run_info(cfg, ref),
    )
