"""Run data and performance metrics of a dual-stage run (offline simulation, ROS run or bag).

:class:`RunData` is the common time series every tool produces (``simulate()``, the bag reader
``load_run``); :func:`compute_metrics` turns it into :class:`Metrics`, whose ``to_dict()`` keys are
the JSON keys of ``dualstage simulate --json``, ``dualstage run --json`` and ``dualstage report``.

Conventions (SI units, section 5 of the paper): end point ``y = y1 + y2`` (``y2`` relative to
the coarse carriage), end-point error ``e = y - y_r`` [m]; ``u`` normalized to ``[-1, 1]``.

Move timing (``t_start_s``, ``t_switch_s``, ``t_final_s``, ``alpha``) comes from ``run.info`` when
the producer knows it (the simulator does); otherwise it is detected from the reference signals
(:func:`detect_move`), which works for irregularly sampled ROS runs in realtime mode too:
sub-sample times are recovered by extrapolating the reference velocity with its acceleration.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .errors import InputError
from .model import StageModel

__all__ = [
    "LOOP_TIMING_KEYS",
    "LoopTiming",
    "Metrics",
    "MoveInfo",
    "RunData",
    "compute_metrics",
    "detect_move",
    "loop_timing",
    "loop_timing_metrics",
]

FloatArray = NDArray[np.float64]

#: |u| at or above this counts as saturated (commands are clipped to exactly 1.0).
SATURATION_LEVEL = 1.0 - 1e-9


@dataclass
class RunData:
    """Sampled time series of one run; all arrays share the first dimension ``N``.

    Attributes:
        t: sample times [s], strictly increasing.
        y1, y2: measured coarse position and fine position relative to the carriage [m].
        yr, vr, ar: reference position [m], velocity [m/s] and acceleration [m/s^2] at ``t``.
        u: ``(N, 2)`` command ``[u1, u2]`` computed from sample k, applied over ``[t_k, t_k+1)``.
        internals: ``(N, K)`` controller internals (order ``internal_labels``) or ``None``.
        internal_labels: names of the internals columns.
        psi: ``(N, 2)`` true normalized perturbation applied by the plant (simulation only).
        info: scalar facts known by the producer (``t_start_s``, ``t_switch_s``, ``t_final_s``,
            ``alpha``, ``control_rate_hz``, ``fine_stroke_m`` ...).
    """

    t: FloatArray
    y1: FloatArray
    y2: FloatArray
    yr: FloatArray
    vr: FloatArray
    ar: FloatArray
    u: FloatArray
    internals: FloatArray | None = None
    internal_labels: tuple[str, ...] = ()
    psi: FloatArray | None = None
    info: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Check shapes, finiteness of times and monotonicity; raise :class:`InputError`."""
        t = np.asarray(self.t, dtype=np.float64)
        if t.ndim != 1:
            raise InputError(f"RunData.t: expected a 1-D array of times [s], got shape {t.shape}")
        n = t.shape[0]
        for name in ("y1", "y2", "yr", "vr", "ar"):
            arr = np.asarray(getattr(self, name), dtype=np.float64)
            if arr.shape != (n,):
                raise InputError(f"RunData.{name}: expected shape ({n},), got {arr.shape}")
            setattr(self, name, arr)
        self.t = t
        u = np.asarray(self.u, dtype=np.float64)
        if u.shape != (n, 2):
            raise InputError(f"RunData.u: expected shape ({n}, 2), got {u.shape}")
        self.u = u
        if self.psi is not None:
            psi = np.asarray(self.psi, dtype=np.float64)
            if psi.shape != (n, 2):
                raise InputError(f"RunData.psi: expected shape ({n}, 2), got {psi.shape}")
            self.psi = psi
        if self.internals is not None:
            internals = np.asarray(self.internals, dtype=np.float64)
            k = len(self.internal_labels)
            if internals.shape != (n, k):
                raise InputError(
                    f"RunData.internals: expected shape ({n}, {k}) (one column per label), "
                    f"got {internals.shape}"
                )
            self.internals = internals
        if n and not np.all(np.isfinite(t)):
            raise InputError("RunData.t: expected finite sample times [s]")
        if n > 1 and not np.all(np.diff(t) > 0.0):
            raise InputError("RunData.t: expected strictly increasing sample times [s]")

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def y(self) -> FloatArray:
        """End point ``y = y1 + y2`` [m]."""
        return self.y1 + self.y2

    @property
    def error(self) -> FloatArray:
        """End-point error ``e = y1 + y2 - y_r`` [m]."""
        return self.y1 + self.y2 - self.yr

    def internal(self, label: str) -> FloatArray | None:
        """Column ``label`` of the internals, or ``None`` if not recorded."""
        if self.internals is None or label not in self.internal_labels:
            return None
        col: FloatArray = self.internals[:, self.internal_labels.index(label)]
        return col

    def slice(self, start: int, stop: int) -> RunData:
        """Samples ``start:stop`` as a new RunData (same info)."""
        s = np.s_[start:stop]
        return RunData(
            t=self.t[s],
            y1=self.y1[s],
            y2=self.y2[s],
            yr=self.yr[s],
            vr=self.vr[s],
            ar=self.ar[s],
            u=self.u[s],
            internals=None if self.internals is None else self.internals[s],
            internal_labels=self.internal_labels,
            psi=None if self.psi is None else self.psi[s],
            info=dict(self.info),
        )


@dataclass(frozen=True)
class MoveInfo:
    """Timing of the reference: first move start, first switch, end of the last move [s]."""

    t_start_s: float
    t_switch_s: float
    t_final_s: float
    alpha: float
    moves: int


def _rel_eps(x: FloatArray) -> float:
    peak = float(np.max(np.abs(x))) if x.size else 0.0
    return 1e-9 * peak + 1e-15


def _is_average(t: FloatArray, vr: FloatArray, ar: FloatArray, k: int) -> bool:
    """Whether ``ar[k]`` is the average acceleration of the period that starts at sample ``k``:
    ``ar_k (t_{k+1} - t_k) = v_{k+1} - v_k`` to 1e-7 (an instantaneous sample misses it by
    about ``a h / 2`` relative inside an arc, and by the whole jump at a switch)."""
    if k < 0 or k + 1 >= t.size:
        return False
    h = float(t[k + 1] - t[k])
    dv = float(vr[k + 1] - vr[k])
    step = abs(float(ar[k])) * h
    return h > 0.0 and step > 0.0 and abs(float(ar[k]) * h - dv) <= 1e-7 * step


def _time_from_rest(t: FloatArray, vr: FloatArray, ar: FloatArray, k: int) -> float:
    """Time [s] since the move left rest, at sample ``k`` of its first arc: ``v_k / a_k`` for a
    constant acceleration, exact for the mass-damper arc ``v = c (1 - exp(-a (t - t_s)))`` when
    the next period is on the same arc (its ratio ``E = a_{k+1} / a_k = exp(-a h)`` of equally
    spaced samples gives the pole; ``v_k / a_k`` misses by ``~a h^2``, 8.6 us at 500 Hz)::

        average a_k = (v_{k+1} - v_k) / h:  c x = a_k h / (1 - E),  c = v_k + c x,
                                            tau = h ln(c x / c) / ln(E)
        instantaneous a_k:                  a = -ln(E) / h,  tau = ln(1 + a v_k / a_k) / a
    """
    tau = float(vr[k] / ar[k])
    n = t.size
    if k + 1 >= n:
        return tau
    h = float(t[k + 1] - t[k])
    e = float(ar[k + 1] / ar[k])
    if not (h > 0.0 and math.exp(-0.5) < e < 1.0):  # not one damped arc (a switch, noise)
        return tau
    if _is_average(t, vr, ar, k):
        if not (k + 2 < n and abs(float(t[k + 2] - t[k + 1]) - h) <= 1e-9 * h):
            return tau
        if not _is_average(t, vr, ar, k + 1):
            return tau
        cx = float(ar[k]) * h / (1.0 - e)
        c = float(vr[k]) + cx
        x = cx / c
        return h * math.log(x) / math.log(e) if 0.0 < x < 1.0 else tau
    pole = -math.log(e) / h
    arg = 1.0 + pole * tau
    return math.log(arg) / pole if arg > 1.0 else tau


def detect_move(run: RunData, model: StageModel | None = None) -> MoveInfo:
    """Detect move timing from the reference signals alone.

    A sample is *active* when the reference moves (``|v_r|`` or ``|a_r|`` above 1e-9 of their
    peaks) or, with it and the previous sample at rest, its position differs (a step).
    Sub-sample refinement, all second-order accurate in the sample spacing ``h`` (the profile
    is smooth within a phase):

    - start: ``t_k - v_k / a_k`` at the first active sample (move from rest); when that sample
      is still at rest (``v_k = 0``, ``a_k != 0``: a move starting at ``t_k``, or a
      period-average acceleration of a move starting inside ``(t_k, t_{k+1}]``) the same at the
      next sample, kept within ``[t_k, t_{k+1}]``;
    - switch: intersection of the velocity tangents ``v_k + a_k (t - t_k)`` on both sides of the
      first sign change of ``a_r`` (the velocity peak of a bang-bang move);
    - end: ``t_k - v_k / a_k`` at the last moving sample (velocity reaches 0).

    Both forms of the reference acceleration are understood: the instantaneous ``a_r(t_k)`` and
    the period average ``a_k = (v_{k+1} - v_k) / (t_{k+1} - t_k)`` the simulator and the nodes
    feed forward (``ReferenceGenerator(..., average_period_s=dt)``), recognized per sample by
    that identity (to 1e-7). With the average, the sample whose period holds an event carries a
    blend of both phases, so the tangents use the neighbouring pure-phase averages instead: at
    the switch the blended sample is the one whose ``|a|`` falls short of its neighbour's, and
    the end is extrapolated with the last full period's average.

    ``alpha`` is estimated from ``a_r + a v_r = alpha b`` (eq 20 with ``|u| = alpha``; with a
    period average ``v_r`` is the period's mean ``(v_k + v_{k+1}) / 2``) at the first moving
    sample of the move when ``model`` is given, else NaN. With no motion at all every time is
    that of the first sample.
    """
    n = len(run)
    if n == 0:
        raise InputError("RunData: expected at least one sample to detect a move")
    t, yr, vr, ar = run.t, run.yr, run.vr, run.ar
    ev, ea, ey = _rel_eps(vr), _rel_eps(ar), _rel_eps(yr)
    moving = (np.abs(vr) > ev) | (np.abs(ar) > ea)
    jumped = np.zeros(n, dtype=bool)
    jumped[1:] = (np.abs(np.diff(yr)) > ey) & ~moving[1:] & ~moving[:-1]
    active = moving | jumped
    idx = np.flatnonzero(active)
    if idx.size == 0:
        t0 = float(t[0])
        return MoveInfo(t0, t0, t0, math.nan, 0)
    k0 = int(idx[0])
    t_start = float(t[k0])
    ka = k0  # sample for alpha
    if moving[k0] and abs(ar[k0]) > ea and vr[k0] * ar[k0] > 0.0:
        prev = float(t[k0 - 1]) if k0 > 0 else -math.inf
        t_start = max(prev, t_start - _time_from_rest(t, vr, ar, k0))
    elif (
        moving[k0]
        and abs(vr[k0]) <= ev
        and k0 + 1 < n
        and moving[k0 + 1]
        and vr[k0 + 1] * ar[k0 + 1] > 0.0
    ):
        ka = k0 + 1
        ts0 = float(t[ka]) - _time_from_rest(t, vr, ar, ka)
        t_start = min(max(ts0, float(t[k0])), float(t[ka]))
    # end: last active sample
    k1 = int(idx[-1])
    t_final = float(t[k1])
    if moving[k1] and abs(ar[k1]) > ea and vr[k1] * ar[k1] < 0.0:
        nxt = float(t[k1 + 1]) if k1 + 1 < n else math.inf
        slope = float(ar[k1])
        if _is_average(t, vr, ar, k1) and k1 > 0 and moving[k1 - 1] and vr[k1 - 1] * ar[k1 - 1] < 0:
            slope = float(ar[k1 - 1])  # the last full period's average (ar[k1] ends at rest)
        t_final = min(nxt, t_final - float(vr[k1]) / slope)
    # switch: first sign change of the acceleration among moving samples after the start
    t_switch = t_start
    mv = np.flatnonzero(moving)
    if mv.size > 1:
        sgn = np.sign(ar[mv])
        change = np.flatnonzero((sgn[1:] * sgn[:-1] < 0.0) & (np.diff(mv) == 1))
        if change.size:
            i = int(mv[change[0]])
            p, q, a1, a2 = i, i + 1, float(ar[i]), float(ar[i + 1])
            if _is_average(t, vr, ar, i):  # one of i, i + 1 blends both arcs (docstring)
                ok_i = i > 0 and moving[i - 1] and ar[i - 1] * ar[i] > 0.0
                ok_j = i + 2 < n and moving[i + 2] and ar[i + 2] * ar[i + 1] > 0.0
                short_i = abs(ar[i - 1]) - abs(ar[i]) if ok_i else -math.inf
                short_j = abs(ar[i + 2]) - abs(ar[i + 1]) if ok_j else -math.inf
                if ok_i and short_i >= short_j:
                    a1 = float(ar[i - 1])
                elif ok_j:
                    p, q, a1, a2 = i + 1, i + 2, float(ar[i]), float(ar[i + 2])
            da = a1 - a2
            if da != 0.0:
                ts = (float(vr[q] - vr[p]) + a1 * float(t[p]) - a2 * float(t[q])) / da
                t_switch = min(max(ts, float(t[p])), float(t[q]))
            else:
                t_switch = float(t[q])
    else:
        t_switch = t_final
    alpha = math.nan
    if model is not None and moving[ka]:
        v_mean = float(vr[ka])
        if _is_average(t, vr, ar, ka):
            v_mean = 0.5 * (v_mean + float(vr[ka + 1]))
        alpha = abs(float(ar[ka]) + model.a * v_mean) / model.b
    moves = int(np.count_nonzero(np.diff(active.astype(np.int8)) == 1) + (1 if active[0] else 0))
    return MoveInfo(t_start, t_switch, t_final, alpha, moves)


@dataclass(frozen=True)
class Metrics:
    """Performance of one run. Times [s], errors/positions [m], inputs normalized.

    Attributes:
        t_start_s, t_switch_s, t_final_s: first move start, first switching time, end of the
            reference (last move) [s], absolute run times.
        alpha: derating of the reference (NaN when unknown).
        move_time_s: ``t_final_s - t_start_s``.
        settle_time_s: time after ``t_final_s`` until ``|e|`` stays within the tolerance to the
            end of the run [s] (0 when already inside; NaN when it never settles).
        settled: whether it settled.
        max_abs_error_m, rms_error_m: over the whole run.
        max_abs_error_during_m, rms_error_during_m: over ``[t_start, t_final]``.
        max_abs_error_after_m, rms_error_after_m: over ``t > t_final`` (NaN without samples).
        final_abs_error_m: ``|e|`` at the last sample.
        max_abs_fine_m: largest fine-stage stroke ``max |y2|``.
        saturation_fraction: fraction of samples with ``|u1|`` or ``|u2|`` at the limit 1.
        saturation_fraction_coarse, saturation_fraction_fine: the same per stage.
        control_effort: ``sum_j integral u_j^2 dt`` over the run [s] (zero-order hold).
        rms_u1, rms_u2: time-weighted RMS of each input.
        samples: number of samples.
    """

    t_start_s: float
    t_switch_s: float
    t_final_s: float
    alpha: float
    move_time_s: float
    settle_time_s: float
    settled: bool
    settle_tolerance_m: float
    max_abs_error_m: float
    rms_error_m: float
    max_abs_error_during_m: float
    rms_error_during_m: float
    max_abs_error_after_m: float
    rms_error_after_m: float
    final_abs_error_m: float
    max_abs_fine_m: float
    saturation_fraction: float
    saturation_fraction_coarse: float
    saturation_fraction_fine: float
    control_effort: float
    rms_u1: float
    rms_u2: float
    samples: int

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (NaN becomes ``None``, so ``json.dumps`` gives strict JSON)."""
        out: dict[str, Any] = {}
        for k, v in asdict(self).items():
            if isinstance(v, float) and not math.isfinite(v):
                out[k] = None
            else:
                out[k] = v
        return out


def _maxabs(x: FloatArray) -> float:
    return float(np.max(np.abs(x))) if x.size else math.nan


def _rms(x: FloatArray) -> float:
    return float(np.sqrt(np.mean(x * x))) if x.size else math.nan


def _info(info: Mapping[str, float], key: str) -> float | None:
    v = info.get(key)
    if v is None:
        return None
    fv = float(v)
    return fv if math.isfinite(fv) else None


def compute_metrics(
    run: RunData, settle_tolerance_m: float = 1e-6, model: StageModel | None = None
) -> Metrics:
    """Metrics of ``run`` with settling tolerance ``settle_tolerance_m`` [m] (default 1 um).

    Move timing comes from ``run.info`` (``t_start_s``, ``t_switch_s``, ``t_final_s``,
    ``alpha``) where present, else from :func:`detect_move` (``model``: the trajectory's nominal
    coarse model, only used to estimate alpha).

    Settle time: with ``e_k = y1_k + y2_k - yr_k`` and the samples ``t_k >= t_final``, let ``m``
    be the last of them with ``|e_m| > tol``; then ``t_settle = t_{m+1}`` and
    ``settle_time = t_settle - t_final`` (0 if no sample violates; NaN, ``settled = False`` if
    the last sample does).
    """
    if not (math.isfinite(settle_tolerance_m) and settle_tolerance_m > 0.0):
        raise InputError(
            f"settle_tolerance_m = {settle_tolerance_m!r}: expected a finite value > 0 [m]"
        )
    n = len(run)
    if n == 0:
        raise InputError("RunData: expected at least one sample to compute metrics")
    t = run.t
    e = run.error
    detected: MoveInfo | None = None

    def pick(key: str, attr: str) -> float:
        nonlocal detected
        v = _info(run.info, key)
        if v is not None:
            return v
        if detected is None:
            detected = detect_move(run, model)
        return float(getattr(detected, attr))

    t_final = pick("t_final_s", "t_final_s")
    t_start = pick("t_start_s", "t_start_s")
    t_switch = pick("t_switch_s", "t_switch_s")
    alpha = pick("alpha", "alpha")

    after = t > t_final
    during = (t >= t_start) & (t <= t_final)
    window = np.flatnonzero(t >= t_final)
    settled = True
    settle = 0.0
    if window.size:
        bad = np.flatnonzero(np.abs(e[window]) > settle_tolerance_m)
        if bad.size:
            last = int(window[bad[-1]])
            if last + 1 >= n:
                settled, settle = False, math.nan
            else:
                settle = float(t[last + 1]) - t_final
    else:
        settled, settle = False, math.nan

    u = run.u
    sat = np.abs(u) >= SATURATION_LEVEL
    if n > 1:
        dt = np.diff(t)
        dt = np.append(dt, float(np.median(dt)))
    else:
        dt = np.ones(1)
    duration = float(np.sum(dt))
    energy = (u * u) * dt[:, None]
    return Metrics(
        t_start_s=t_start,
        t_switch_s=t_switch,
        t_final_s=t_final,
        alpha=alpha,
        move_time_s=t_final - t_start,
        settle_time_s=settle,
        settled=settled,
        settle_tolerance_m=float(settle_tolerance_m),
        max_abs_error_m=_maxabs(e),
        rms_error_m=_rms(e),
        max_abs_error_during_m=_maxabs(e[during]),
        rms_error_during_m=_rms(e[during]),
        max_abs_error_after_m=_maxabs(e[after]),
        rms_error_after_m=_rms(e[after]),
        final_abs_error_m=float(abs(e[-1])),
        max_abs_fine_m=_maxabs(run.y2),
        saturation_fraction=float(np.mean(np.any(sat, axis=1))),
        saturation_fraction_coarse=float(np.mean(sat[:, 0])),
        saturation_fraction_fine=float(np.mean(sat[:, 1])),
        control_effort=float(np.sum(energy)),
        rms_u1=math.sqrt(float(np.sum(energy[:, 0])) / duration),
        rms_u2=math.sqrt(float(np.sum(energy[:, 1])) / duration),
        samples=n,
    )


#: keys of :meth:`LoopTiming.to_dict` (added to the metrics JSON of ``dualstage run/report``)
LOOP_TIMING_KEYS = (
    "ticks",
    "deadline_misses",
    "deadline_miss_fraction",
    "overruns",
    "latency_p50_ms",
    "latency_p99_ms",
    "latency_max_ms",
)


@dataclass(frozen=True)
class LoopTiming:
    """Timing of the loop as recorded (the bag's publish times; see :func:`loop_timing`).

    Attributes:
        ticks: periods judged (samples after the first).
        deadline_misses: ticks at which the previous state had no answer yet.
        deadline_miss_fraction: ``deadline_misses / ticks`` (0 without ticks).
        overruns: periods the stage skipped (a stamp step of ``n`` periods counts ``n - 1``).
        latency_p50_ms, latency_p99_ms, latency_max_ms: state -> first answer [ms] (NaN when
            no state was answered).
    """

    ticks: int
    deadline_misses: int
    deadline_miss_fraction: float
    overruns: int
    latency_p50_ms: float
    latency_p99_ms: float
    latency_max_ms: float

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (NaN becomes ``None``)."""
        out: dict[str, Any] = {}
        for k, v in asdict(self).items():
            out[k] = None if isinstance(v, float) and not math.isfinite(v) else v
        return out


def loop_timing(
    stamps_ns: NDArray[np.int64],
    state_sent_ns: NDArray[np.int64],
    answer_sent_ns: NDArray[np.int64],
    period_ns: int,
) -> LoopTiming:
    """Deadline misses, overruns and latency of a recorded loop.

    ``stamps_ns``: the samples' stamps (increasing); ``state_sent_ns``: when each sample was
    published; ``answer_sent_ns``: when its first answer (the command echoing the stamp) was
    published, -1 if none; all [ns] on one clock (the senders' source timestamps in the bag).
    Tick ``k >= 1`` misses its deadline when sample ``k - 1`` was not answered before sample
    ``k`` was published (what the stage counts at its tick); the overruns are
    ``sum_k max(0, round((s_k - s_{k-1}) / T) - 1)``; latency = answer - state [ms] of the
    samples a tick judges (all but the last).
    """
    s = np.asarray(stamps_ns, dtype=np.int64)
    sent = np.asarray(state_sent_ns, dtype=np.int64)
    ans = np.asarray(answer_sent_ns, dtype=np.int64)
    n = int(s.shape[0])
    if sent.shape != (n,) or ans.shape != (n,):
        raise InputError(
            f"loop_timing: expected {n} publish times of states and answers, got "
            f"{sent.shape} and {ans.shape}"
        )
    if not (isinstance(period_ns, int) and period_ns > 0):
        raise InputError(f"loop_timing: period_ns = {period_ns!r}: expected an integer > 0")
    ticks = max(n - 1, 0)
    misses = 0
    overruns = 0
    if n > 1:
        prev_ans = ans[:-1]
        on_time = (prev_ans >= 0) & (prev_ans <= sent[1:])
        misses = int(np.count_nonzero(~on_time))
        steps = np.rint(np.diff(s) / period_ns).astype(np.int64)
        overruns = int(np.sum(np.maximum(steps - 1, 0)))
    # the last sample is judged by no tick (the run ended there; its answer may come late)
    a_, s_ = ans[:-1], sent[:-1]
    lat = (a_[a_ >= 0] - s_[a_ >= 0]) * 1e-6
    if lat.size:
        p50, p99 = (float(x) for x in np.percentile(lat, [50.0, 99.0]))
        lmax = float(np.max(lat))
    else:
        p50 = p99 = lmax = math.nan
    return LoopTiming(
        ticks=ticks,
        deadline_misses=misses,
        deadline_miss_fraction=misses / ticks if ticks else 0.0,
        overruns=overruns,
        latency_p50_ms=p50,
        latency_p99_ms=p99,
        latency_max_ms=lmax,
    )


def loop_timing_metrics(info: Mapping[str, float]) -> dict[str, Any]:
    """The :data:`LOOP_TIMING_KEYS` of a run's ``info`` (``bag.load_run`` puts them there) as
    JSON values (integers for the counts, ``None`` for NaN or absent)."""
    out: dict[str, Any] = {}
    for key in LOOP_TIMING_KEYS:
        v = info.get(key)
        if v is None or not math.isfinite(float(v)):
            out[key] = None
        elif key in ("ticks", "deadline_misses", "overruns"):
            out[key] = int(v)
        else:
            out[key] = float(v)
    return out
