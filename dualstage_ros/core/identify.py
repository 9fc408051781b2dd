"""Identify ``y'' + a y' = b (u + psi)`` of each stage from a record of positions and inputs.

Model per stage (issue 11), with ``psi = c - F_c sgn(y')``: a constant offset ``c`` and Coulomb
friction ``F_c`` (both normalized), on the exact ZOH discretization the plant and the controller
use (``E = exp(-a dt)``, ``g = dt phi1(a dt)``, ``h = dt^2 phi2(a dt)``; :mod:`.plant`)::

    v_{k+1} = E v_k + g b w_k,    y_{k+1} = y_k + g v_k + h b w_k,
    w_k = u_{k-d} + c - F_c s_k,  s_k = sgn(v) over [t_k, t_k+1)   (0 at rest / reversal)

with ``u_{k-d}`` the command computed from sample ``k - d`` (``d`` the state -> command delay in
periods). The record is cut into ``S`` segments of ``L`` samples; each segment has its own
unknown initial position and velocity (nuisance parameters), so no velocity measurement is
needed, a slowly drifting disturbance cannot accumulate over the record, and the fit is an
output-error fit of positions over each segment::

    y_{s,n} = y0_s + F_n(a) v0_s + b R^u_{s,n}(a) + (b c) R^1_{s,n}(a) + (b F_c) R^s_{s,n}(a)

(``F_n`` the position response to a unit initial velocity, ``R^x`` the response at rest to the
input sequence ``x``). Friction: ``s_k`` from the velocities (measured, else central differences
of the positions), fractional where the motion reverses inside the interval; at rest (stuck on
friction) the input and the velocity of the interval are zeroed. Where inside its interval a
reversal, stop or start switches the friction is known only roughly, so each such event gets
two unknowns of its segment: an input impulse in the interval and a position step after it (the
force's integral and first moment there; with the integral alone the error, ~``b F_c h^2``,
0.2 um at 1 kHz, persists to the segment's end and is read as damping). The signs are then
taken again from the fitted model's own velocity at every period (late ticks included; the
reversals placed on the model's arc) with the rest found from the positions kept, and the model
refitted until they no longer change (at most 3 times). Optional terms: the strongest periodic
input disturbance (a sine/cosine pair, located by the residual of the whole model with it over
a frequency grid up to 20 / segment, kept if it halves the residual; its frequency refined with
``a``), and per-segment disturbance polynomials (the fine stage: quadratic).
For a fixed ``a`` it is linear in everything else: the nuisance columns are projected out per
segment and the rest solved by least squares; ``a`` minimizes the residual over a grid then a
golden-section search (variable projection). ``d`` is the integer delay with the smallest
residual over ``0 .. max_delay``: the measured delay. By default each stage is fitted on the
span of the record where it is excited (:func:`excited_window`).

With the input each period actually got (:class:`~.timing.AppliedInputs`, what the stage
reports: a realtime loop's late answers and late ticks included) the record is fitted on the
period grid with ``w_k = u_applied,k`` (``d = 0``): the recursion runs over every period, the
residual only where there is a sample (a late tick integrates several periods and publishes one),
segments with an unknown input are left out; the delay is then measured per period (the
applied input's source command), not searched.

Confidence intervals (95 %): the covariance of ``(a, b, b c, b F_c)`` from the Jacobian ``J``
of the projected residual, the larger of the classical ``sigma^2 (J'J)^-1`` and the
segment-clustered sandwich ``(J'J)^-1 (sum_s J_s' r_s r_s' J_s) (J'J)^-1 S/(S-1)`` (residuals
correlated inside a segment -- unmodelled disturbances, quantization -- widen it), with the
Student-t quantile at ``S - 1`` degrees of freedom; ``c`` and ``F_c`` by the delta method.
The record is also fitted in ``K <= 6`` contiguous blocks (``a`` included); where their spread,
``t_{K-1} sd / sqrt(K)``, is wider (model error that varies along the record), it sets the
interval.
An interval is never narrower than +-1e-5 relative (what the fit resolves: without measurement
noise the residual alone would claim less than its searches and the events' discretization
give). Where the record cannot pin a parameter the interval is wide and says so (the fine
stage's ``a``, whose damping term within the stroke is a per cent of the inertial one: +-1 %
with a 10 nm encoder, +-8 % with 100 nm).

:func:`identify` refuses (:class:`ExcitationError`, naming the stage and what is missing) a
record that does not excite a stage: too few samples, a constant input, a motion below the
position resolution, or a ``b`` that the record pins only to worse than ``max_b_rel_ci``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .errors import InputError
from .model import DualStageModel, StageModel
from .timing import AppliedInputs

__all__ = [
    "DualStageFit",
    "ExcitationError",
    "StageFit",
    "fit_stage",
    "identify",
    "identify_run",
    "t_quantile_975",
]

FloatArray = NDArray[np.float64]
ArrayLikeF = Any  # array-like of floats (list, numpy array)


class ExcitationError(InputError):
    """The record does not excite a stage enough to identify it (the message says what lacks)."""


@dataclass(frozen=True)
class StageFit:
    """Identified model of one stage; SI units, ``*_ci95`` = 95 % confidence interval."""

    stage: str
    a: float  # viscous pole [1/s] (incl. any viscous friction: it is indistinguishable)
    a_ci95: tuple[float, float]
    b: float  # acceleration at full normalized input [m/s^2]
    b_ci95: tuple[float, float]
    coulomb: float  # Coulomb friction F_c (normalized input)
    coulomb_ci95: tuple[float, float]
    offset: float  # constant input offset c (normalized input)
    offset_ci95: tuple[float, float]
    residual_rms_m: float  # RMS of the position residual [m]
    motion_rms_m: float  # RMS of the position about each segment's free motion [m]
    samples: int
    segments: int
    disturbance_hz: tuple[float, ...]  # periodic disturbances found and modelled [Hz]
    segment_s: float  # length of the fit segments [s]
    t: FloatArray = field(repr=False, compare=False)  # fitted sample times [s]
    y: FloatArray = field(repr=False, compare=False)  # measured positions [m]
    y_model: FloatArray = field(repr=False, compare=False)  # model response [m]

    @property
    def b_rel_ci(self) -> float:
        """Half-width of the b interval relative to b."""
        return 0.5 * (self.b_ci95[1] - self.b_ci95[0]) / abs(self.b)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (SI units)."""
        return {
            "a": self.a,
            "a_ci95": list(self.a_ci95),
            "b": self.b,
            "b_ci95": list(self.b_ci95),
            "coulomb": self.coulomb,
            "coulomb_ci95": list(self.coulomb_ci95),
            "offset": self.offset,
            "offset_ci95": list(self.offset_ci95),
            "residual_rms_m": self.residual_rms_m,
            "fit_ratio": self.residual_rms_m / self.motion_rms_m if self.motion_rms_m else None,
            "samples": self.samples,
            "segments": self.segments,
            "periodic_disturbance_hz": list(self.disturbance_hz),
        }

    def model(self, a_min: float = 1.0e-3) -> StageModel:
        """The nominal model ``(a, b)``; ``a`` raised to ``a_min`` if the fit put it at or below
        zero (a passive stage has ``a > 0``; within its interval that means "unmeasurable")."""
        return StageModel(a=max(self.a, a_min), b=self.b)


@dataclass(frozen=True)
class DualStageFit:
    """Both stages and the measured state -> command delay."""

    coarse: StageFit
    fine: StageFit
    delay_periods: int
    control_rate_hz: float
    residual_by_delay: dict[int, float] = field(default_factory=dict)
    #: measured per-period delays (applied inputs): median, p95, max [periods]
    delay_stats: dict[str, float] = field(default_factory=dict)

    @property
    def delay_s(self) -> float:
        """Measured delay [s]."""
        return self.delay_periods / self.control_rate_hz

    def model(self) -> DualStageModel:
        """Nominal models of both stages (see :meth:`StageFit.model`)."""
        return DualStageModel(coarse=self.coarse.model(), fine=self.fine.model())

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (SI units): ``{"coarse": {...}, "fine": {...}, "delay_...": ...}``."""
        return {
            "coarse": self.coarse.to_dict(),
            "fine": self.fine.to_dict(),
            "delay_periods": self.delay_periods,
            "delay_s": self.delay_s,
            "control_rate_hz": self.control_rate_hz,
            "residual_by_delay": {str(k): v for k, v in self.residual_by_delay.items()},
            "delay_stats_periods": dict(self.delay_stats),
        }


_T975 = (
    12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228,
    2.201, 2.179, 2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086,
    2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042,
)  # fmt: skip


def t_quantile_975(dof: int) -> float:
    """Two-sided 95 % Student-t quantile: table up to 30 degrees of freedom, then the
    Cornish-Fisher expansion (error < 1e-4)."""
    if dof < 1:
        raise InputError(f"dof = {dof!r}: expected >= 1 degree of freedom")
    if dof <= len(_T975):
        return _T975[dof - 1]
    z = 1.959963984540054
    n = float(dof)
    return float(z + (z**3 + z) / (4 * n) + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * n * n))


# ----------------------------------------------------------------------------- the fit


def _zoh(a: float, dt: float) -> tuple[float, float, float]:
    from .plant import phi1, phi2

    x = a * dt
    return math.exp(-x), dt * phi1(x), dt * dt * phi2(x)


class _Problem:
    """Segmented record of one stage and the variable-projection residual as a function of a.

    Columns (responses of the masked ZOH recursion, b = 1): nuisance per segment -- initial
    position, initial velocity and, for ``disturbance_order >= 0``, a disturbance polynomial of
    that order in time; global -- ``u``, the constant offset (only for ``disturbance_order < 0``)
    and ``-sgn(v)``. ``moving[k] = 0`` (at rest) zeroes the input and the velocity of that
    interval: stuck on friction, the stage does not move whatever the drive.
    """

    def __init__(
        self,
        y: FloatArray,
        u: FloatArray,
        sig: FloatArray,
        dt: float,
        seg_len: int,
        disturbance_order: int,
        coulomb: bool,
        freqs_hz: tuple[float, ...] = (),
        t0: float = 0.0,
        obs: FloatArray | None = None,
        seg_keep: NDArray[np.int64] | None = None,
    ) -> None:
        s_all = y.shape[0] // seg_len
        n = s_all * seg_len
        keep = np.arange(s_all) if seg_keep is None else np.asarray(seg_keep, dtype=np.int64)
        s = int(keep.size)
        self.dt = dt
        self.seg_index = keep  # the record's segments in use
        self.y = y[:n].reshape(s_all, seg_len)[keep]
        ob = np.ones(n) if obs is None else np.asarray(obs[:n], dtype=np.float64)
        self.obs = ob.reshape(s_all, seg_len)[keep]  # 1 = a sample, 0 = none (a late tick)
        self.n_obs = int(np.sum(self.obs))
        mov = sig[1, :n].reshape(s_all, seg_len)[keep]
        events = sig[2]
        sig = sig[0]
        self.mov = mov
        tl = (np.arange(seg_len) - 0.5 * seg_len) * dt
        # every reversal / stop / start gets two unknowns of its segment: an input impulse in
        # its interval and a position step after it. Where inside the interval the friction
        # switches is known only roughly; the force's integral and its first moment there are
        # then both unknown (a constant input matches only one: the other leaves a position
        # error ~ b F_c h^2 tau (1 - tau), 0.2 um at 1 kHz, to the segment's end)
        ev = np.flatnonzero(events[:n])
        ev = ev[ev % seg_len != seg_len - 1]  # the last interval has no effect in its segment
        new_of = np.full(s_all, -1, dtype=np.int64)
        new_of[keep] = np.arange(s)
        ev_seg = new_of[ev // seg_len]
        ev, ev_seg = ev[ev_seg >= 0], ev_seg[ev_seg >= 0]
        # and only where a sample after it sees it (a late tick may leave none)
        cols = np.arange(seg_len)[None, :]
        last_obs = np.max(np.where(self.obs > 0.0, cols, -1), axis=1)
        seen = (ev % seg_len) < last_obs[ev_seg]
        ev, ev_seg = ev[seen], ev_seg[seen]
        self.n_events = int(ev.size)
        counts = np.bincount(ev_seg, minlength=s) if ev.size else np.zeros(s, dtype=np.int64)
        e_max = int(np.max(counts)) if s else 0
        slot = np.arange(ev.size) - np.concatenate([[0], np.cumsum(counts)[:-1]])[ev_seg]
        imp = np.zeros((s, seg_len, e_max))
        imp[ev_seg, ev % seg_len, slot] = 1.0
        steps = np.zeros((s, seg_len, e_max))
        steps[ev_seg, ev % seg_len, slot] = 1.0
        steps = np.cumsum(steps, axis=1) - steps  # 1 from the sample after the event on
        self._steps = steps  # position columns, independent of a
        cols_w: list[FloatArray] = []
        cols_w.append(np.zeros((s, seg_len)))  # v0: no input, unit initial velocity
        for o in range(disturbance_order + 1):
            cols_w.append(mov * (tl[None, :] / (seg_len * dt)) ** o)
        cols_w.extend(np.moveaxis(imp, 2, 0))
        self._n_w_nuis = len(cols_w)
        self.n_nuis = 1 + self._n_w_nuis + e_max  # y0, the input-space ones, the steps
        cols_w.append(mov * u[:n].reshape(s_all, seg_len)[keep])
        if disturbance_order < 0:
            cols_w.append(mov.copy())
        tk = (t0 + np.arange(n) * dt).reshape(s_all, seg_len)[keep]
        self._tk = tk
        for f in freqs_hz:
            cols_w.append(mov * np.sin(2.0 * math.pi * f * tk))
            cols_w.append(mov * np.cos(2.0 * math.pi * f * tk))
        if coulomb:
            cols_w.append(-sig[:n].reshape(s_all, seg_len)[keep])
        self.i_offset = 1 if disturbance_order < 0 else -1
        self.i_coulomb = len(cols_w) - self._n_w_nuis - 1
        self.w = np.stack(cols_w, axis=2)  # (S, L, m)
        # R(n): the sample after the last reset (m_k = 0, k + 1 <= n), 0 if none
        k_idx = np.arange(seg_len)
        reset_next = np.where(mov == 0.0, k_idx[None, :] + 1, 0)  # (S, L): k + 1 at resets
        r = np.zeros((s, seg_len), dtype=np.int64)
        r[:, 1:] = np.maximum.accumulate(reset_next, axis=1)[:, :-1]
        self._reset_at = r
        self._before_reset = (r == 0).astype(np.float64)  # the initial velocity still counts
        self.v0 = np.zeros(self.w.shape[2])
        self.v0[0] = 1.0

    def responses(self, a: float) -> FloatArray:
        """Position responses (S, L, 1 + m): column 0 the initial position.

        The masked recursion ``v_{n+1} = m_n (E v_n + g w_n)``, ``y_{n+1} = y_n + m_n (g v_n +
        h w_n)`` in closed form: between resets (``m_n = 0``) ``v_n = E^n (C_n - C_R)`` with
        ``C_n = sum_{j<n} g w_j E^-(j+1)`` and ``R`` the sample after the last reset (segments
        are short enough, ``|a| L dt <= 50``, for the scaling to stay well within range).
        """
        _v, dy = self._recursion(a)
        pos = np.zeros_like(dy)
        pos[:, 1:, :] = np.cumsum(dy[:, :-1, :], axis=1)
        k = self._n_w_nuis
        y0 = np.ones((*dy.shape[:2], 1))
        # y0, the input-space nuisance, the steps, the global columns
        out: FloatArray = np.concatenate([y0, pos[:, :, :k], self._steps, pos[:, :, k:]], axis=2)
        return out

    def _recursion(self, a: float, w: FloatArray | None = None) -> tuple[FloatArray, FloatArray]:
        """Velocities at the samples and position increments (S, L, m) per input column
        (``w``: other input columns than the problem's, without an initial velocity)."""
        _e, g, h = _zoh(a, self.dt)
        own = w is None
        w = self.w if w is None else w
        s, n_len, m = w.shape
        mov = self.mov
        n = np.arange(n_len, dtype=np.float64)
        ln_e = -a * self.dt
        cs = np.zeros((s, n_len, m))
        cs[:, 1:, :] = np.cumsum((g * w * np.exp(-ln_e * (n + 1.0))[None, :, None])[:, :-1, :], 1)
        c_r = np.take_along_axis(cs, self._reset_at[:, :, None], axis=1)
        v = np.exp(ln_e * n)[None, :, None] * (cs - c_r)
        if own:
            v += (np.exp(ln_e * n)[None, :, None] * self._before_reset[:, :, None]) * self.v0
        dy = mov[:, :, None] * (g * v + h * w)
        return v, dy

    def line_rss(self, a: float, freqs_hz: FloatArray, chunk: int = 64) -> FloatArray:
        """RSS at ``a`` with one more line (a sine/cosine input pair) at each of ``freqs_hz``
        (the problem's other columns refitted: the projected pair's gain on the residual)."""
        xp, yp, q, _rank = self.projection(a)
        sc, n_len, m = xp.shape
        rss0, _theta, r = self._fit(xp, yp)
        qx, _ = np.linalg.qr(xp.reshape(-1, m))  # the global columns' span (all segments)
        rv = r.reshape(-1)
        fr = np.asarray(freqs_hz, dtype=np.float64)
        out = np.empty(fr.size)
        for i0 in range(0, fr.size, chunk):
            f = fr[i0 : i0 + chunk]
            ph = 2.0 * math.pi * self._tk[:, :, None] * f[None, None, :]
            w2 = np.concatenate([np.sin(ph), np.cos(ph)], axis=2) * self.mov[:, :, None]
            _v, dy = self._recursion(a, w2)
            x2 = np.zeros_like(w2)
            x2[:, 1:, :] = np.cumsum(dy[:, :-1, :], axis=1)
            x2 *= self.obs[:, :, None]
            x2 -= q @ (np.swapaxes(q, 1, 2) @ x2)
            x2f = x2.reshape(sc * n_len, -1)
            x2f -= qx @ (qx.T @ x2f)
            k = f.size
            xs, xc = x2f[:, :k], x2f[:, k:]
            g = np.stack([xs.T @ rv, xc.T @ rv], axis=1)  # (k, 2)
            gram = np.empty((k, 2, 2))
            gram[:, 0, 0] = np.sum(xs * xs, axis=0)
            gram[:, 1, 1] = np.sum(xc * xc, axis=0)
            gram[:, 0, 1] = gram[:, 1, 0] = np.sum(xs * xc, axis=0)
            det = gram[:, 0, 0] * gram[:, 1, 1] - gram[:, 0, 1] ** 2
            ok = det > 1e-12 * np.maximum(gram[:, 0, 0] * gram[:, 1, 1], 1e-300)
            num = (
                gram[:, 1, 1] * g[:, 0] ** 2
                - 2.0 * gram[:, 0, 1] * g[:, 0] * g[:, 1]
                + gram[:, 0, 0] * g[:, 1] ** 2
            )
            out[i0 : i0 + k] = rss0 - np.where(ok, num / np.where(ok, det, 1.0), 0.0)
        return out

    def nuisance(self, a: float, theta: FloatArray) -> FloatArray:
        """Each segment's nuisance parameters (S, n_nuis) at ``a`` and ``theta``."""
        x = self.responses(a)
        kz = self.n_nuis
        z = x[:, :, :kz] * self.obs[:, :, None]
        rest = (self.y - x[:, :, kz:] @ theta) * self.obs
        return np.stack([np.linalg.lstsq(z[i], rest[i], rcond=None)[0] for i in range(z.shape[0])])

    def velocities(self, a: float, theta: FloatArray, gam: FloatArray) -> FloatArray:
        """The model's velocity [m/s] at every period of the segments in use (S, L)."""
        v, _dy = self._recursion(a)
        k = self._n_w_nuis
        coef = np.concatenate(
            [gam[:, 1 : 1 + k], np.broadcast_to(theta, (gam.shape[0], theta.shape[0]))], axis=1
        )
        out: FloatArray = np.einsum("slm,sm->sl", v, coef)
        return out

    def projection(self, a: float) -> tuple[FloatArray, FloatArray, FloatArray, int]:
        """Projected global regressors (S, L, p), projected positions (S, L), the orthonormal
        basis of each segment's nuisance columns (S, L, kz; zero columns where they are
        dependent) and the nuisance columns' rank."""
        x = self.responses(a) * self.obs[:, :, None]  # no row where there is no sample
        kz = self.n_nuis
        # SVD of the unit-norm columns: an event column may be empty or repeat another (a stop
        # into rest)
        z = x[:, :, :kz]
        nz = np.sqrt(np.sum(z * z, axis=1, keepdims=True))
        uz, sv, _vt = np.linalg.svd(z / np.where(nz > 0.0, nz, 1.0), full_matrices=False)
        keep = sv > 1e-9 * np.max(sv, axis=1, keepdims=True)
        q = uz * keep[:, None, :]
        xg = x[:, :, kz:]
        xp = xg - q @ (np.swapaxes(q, 1, 2) @ xg)
        yv = (self.y * self.obs)[:, :, None]
        yp = (yv - q @ (np.swapaxes(q, 1, 2) @ yv))[:, :, 0]
        return xp, yp, q, int(np.sum(keep))

    def design(self, a: float) -> tuple[FloatArray, FloatArray]:
        """Projected global regressors (S, L, p) and projected positions (S, L)."""
        xp, yp, _q, _rank = self.projection(a)
        return xp, yp

    @staticmethod
    def _fit(xp: FloatArray, yp: FloatArray) -> tuple[float, FloatArray, FloatArray]:
        m = xp.shape[2]
        xa = xp.reshape(-1, m)
        try:
            theta = np.asarray(np.linalg.solve(xa.T @ xa, xa.T @ yp.reshape(-1)), np.float64)
        except np.linalg.LinAlgError:
            theta = np.asarray(np.linalg.lstsq(xa, yp.reshape(-1), rcond=None)[0], np.float64)
        r = yp - (xp @ theta)
        return float(np.sum(r * r)), theta, r

    def solve(self, a: float) -> tuple[float, FloatArray, FloatArray]:
        """RSS, global parameters and the projected residual (S, L) at ``a``."""
        return self._fit(*self.design(a))

    def residual(self, a: float, theta: FloatArray) -> FloatArray:
        xp, yp = self.design(a)
        res: FloatArray = yp - xp @ theta
        return res


def _golden(fun: Any, lo: float, hi: float, iters: int = 40) -> float:
    gr = (math.sqrt(5.0) - 1.0) / 2.0
    c, d = hi - gr * (hi - lo), lo + gr * (hi - lo)
    fc, fd = fun(c), fun(d)
    for _ in range(iters):
        if fc < fd:
            hi, d, fd = d, c, fc
            c = hi - gr * (hi - lo)
            fc = fun(c)
        else:
            lo, c, fc = c, d, fd
            d = lo + gr * (hi - lo)
            fd = fun(d)
    return 0.5 * (lo + hi)


def _a_grid(dt: float, seg_s: float) -> FloatArray:
    a_max = min(2000.0, 50.0 / seg_s, 0.5 / dt)
    pos = np.geomspace(0.05, a_max, 18)
    neg = -np.geomspace(min(50.0, a_max), 0.05, 5)
    return np.concatenate([neg, [0.0], pos])


def _sample_velocities(y: FloatArray, v: FloatArray | None, dt: float) -> FloatArray:
    """Velocities [m/s] at the samples: ``v`` (measured) if given, else central differences
    of the positions ``y`` (one-sided at the ends)."""
    if v is not None:
        return np.asarray(v, dtype=np.float64).copy()
    vs = np.empty(y.shape[0])
    vs[1:-1] = (y[2:] - y[:-2]) / (2.0 * dt)
    vs[0] = (y[1] - y[0]) / dt
    vs[-1] = (y[-1] - y[-2]) / dt
    return vs


def _motion_signs(
    y: FloatArray,
    v: FloatArray | None,
    dt: float,
    quantum: float | None = None,
    rest: FloatArray | None = None,
) -> FloatArray:
    """Friction sign per interval ``[t_k, t_k+1)``: (3, N) array of ``sigma_k`` (mean
    ``sgn(y')`` over the interval: fractional at a reversal), ``moving_k`` (0 = at rest) and
    ``event_k`` (1 = the motion reverses, stops or starts inside the interval).

    Velocities at the samples: the measured ones, else central differences of the positions.
    A sample is at rest when ``|v| <= 1.5 q / dt`` (``q`` the position step); an interval whose
    two samples have opposite signs reverses at ``tau = |v_k| / (|v_k| + |v_k+1|)`` (linear).
    ``rest`` (N,), 1 for an interval known to be at rest: both its samples count as at rest
    (the model's velocities keep the rest found from the positions).
    """
    vs = _sample_velocities(y, v, dt)
    if v is None:
        if quantum is None:
            d = np.diff(y)
            nz = np.abs(d[d != 0.0])
            quantum = float(np.min(nz)) if nz.size else 0.0
        thr = 0.75 * quantum / dt
    else:
        thr = 1e-9 * max(float(np.max(np.abs(vs))), 1e-300)
    sk = np.where(np.abs(vs) > thr, np.sign(vs), 0.0)
    if rest is not None:
        at_rest = np.asarray(rest, dtype=np.float64) > 0.0
        sk[at_rest] = 0.0
        sk[1:][at_rest[:-1]] = 0.0
    s0, s1 = sk, np.concatenate([sk[1:], sk[-1:]])
    v0, v1 = np.abs(vs), np.abs(np.concatenate([vs[1:], vs[-1:]]))
    sig = np.where(s0 != 0.0, s0, s1)  # moving, starting or stopping
    rev = (s0 * s1) < 0.0
    tau = np.where(rev, v0 / np.maximum(v0 + v1, 1e-300), 1.0)
    sig = np.where(rev, s0 * tau + s1 * (1.0 - tau), sig)
    mov = ((s0 != 0.0) | (s1 != 0.0)).astype(np.float64)
    event = (s0 != s1).astype(np.float64)  # reversal, stop or start inside the interval
    out: FloatArray = np.stack([sig, mov, event])
    return out


def _stage_checks(name: str, y: FloatArray, u: FloatArray, seg_len: int, min_segments: int) -> None:
    n = y.shape[0]
    if n < seg_len * min_segments:
        raise ExcitationError(
            f"{name} stage: {n} samples; expected at least {seg_len * min_segments} "
            f"({min_segments} segments of {seg_len}) to identify it"
        )
    if not (np.all(np.isfinite(y)) and np.all(np.isfinite(u))):
        raise InputError(f"{name} stage: positions and inputs must be finite")
    su = float(np.std(u))
    if su < 1.0e-3:
        raise ExcitationError(
            f"{name} stage: the input is constant (std {su:.2g}, expected >= 0.001 normalized): "
            "no excitation; run `dualstage identify --run` or move the stage"
        )
    d = np.diff(y)
    nz = np.abs(d[d != 0.0])
    q = float(np.min(nz)) if nz.size else 0.0
    rng = float(np.ptp(y))
    if rng <= 0.0 or (q > 0.0 and rng < 100.0 * q):
        raise ExcitationError(
            f"{name} stage: it moved {rng:.3g} m, expected at least 100 position steps "
            f"({100.0 * q:.3g} m): not excited"
        )


def fit_stage(
    name: str,
    y: ArrayLikeF,
    u: ArrayLikeF,
    dt: float,
    *,
    v: ArrayLikeF | None = None,
    delay_periods: int = 0,
    segment_s: float = 0.1,
    disturbance_order: int = -1,
    harmonics: int = 1,
    t0: float = 0.0,
    min_segments: int = 6,
) -> StageFit:
    """Fit one stage (see the module docstring); ``u[k]`` computed from sample ``k``.

    ``disturbance_order``: -1 = one constant offset over the record; 0, 1 = an unknown
    disturbance polynomial of that order in each segment (for a stage whose excitation is
    small against its disturbances, e.g. the fine stage; the offset reported is then the mean
    of the segments' disturbance at their midpoints).

    On the period grid of a realtime record: ``y[k]`` NaN where period ``k`` has no sample (a
    late tick integrated it), ``u[k]`` NaN where its input is unknown. The recursion runs over
    every period, the residual only where there are samples; a segment with an unknown input
    or with samples at fewer than a quarter of its periods is left out.
    """
    ya = np.asarray(y, dtype=np.float64)
    ua = np.asarray(u, dtype=np.float64)
    if ya.ndim != 1 or ua.shape != ya.shape:
        raise InputError(f"{name} stage: y and u must be 1-D arrays of one length")
    if not (math.isfinite(dt) and dt > 0.0):
        raise InputError(f"dt = {dt!r}: expected a finite period > 0 [s]")
    if disturbance_order not in (-1, 0, 1, 2):
        raise InputError(f"disturbance_order = {disturbance_order!r}: expected -1, 0, 1 or 2")
    va = None if v is None else np.asarray(v, dtype=np.float64)
    obs_b = np.isfinite(ya)
    gaps = not bool(np.all(obs_b))
    if not np.any(obs_b):
        raise InputError(f"{name} stage: no sample")
    if gaps:  # positions between samples (for the friction signs and the checks only)
        idx = np.flatnonzero(obs_b)
        ya = np.interp(np.arange(ya.shape[0]), idx, ya[idx])
        if va is not None:
            va = np.interp(np.arange(va.shape[0]), idx, va[idx])
    u_known = np.isfinite(ua)
    ua = np.where(u_known, ua, 0.0)
    d = int(delay_periods)
    if d < 0 or d >= ya.shape[0] // 2:
        raise InputError(f"delay_periods = {delay_periods!r}: expected an integer >= 0, small")
    if d and gaps:
        raise InputError(f"{name} stage: a delay with gaps: give the applied inputs instead")
    if d:  # w_k = u_{k-d}: drop the first d samples
        ya, ua = ya[d:], ua[:-d]
        va = None if va is None else va[d:]
        u_known, obs_b = u_known[:-d], obs_b[d:]
    # segments of segment_s, shorter for a short record (down to 20 ms) so that it has
    # min_segments of them
    seg_s = max(min(segment_s, ya.shape[0] * dt / min_segments), min(segment_s, 0.02))
    seg_len = max(8, int(seg_s / dt))
    _stage_checks(name, ya, ua[u_known], seg_len, min_segments)
    obs = obs_b.astype(np.float64)
    s_all = ya.shape[0] // seg_len
    n_all = s_all * seg_len
    seg_ok = np.all(u_known[:n_all].reshape(s_all, seg_len), axis=1) & (
        np.mean(obs[:n_all].reshape(s_all, seg_len), axis=1) >= 0.25
    )
    keep = np.flatnonzero(seg_ok)
    if keep.size < 3:
        raise ExcitationError(
            f"{name} stage: {keep.size} of {s_all} segments have known inputs and samples at a "
            "quarter of their periods or more (expected at least 3): the loop lost too many samples"
        )
    qd = np.diff(ya[obs_b]) if gaps else np.diff(ya)
    qnz = np.abs(qd[qd != 0.0])
    sig = _motion_signs(ya, va, dt, float(np.min(qnz)) if qnz.size else 0.0)
    if float(np.mean(sig[2])) > 0.1:
        raise ExcitationError(
            f"{name} stage: the direction of motion changes in {100 * float(np.mean(sig[2])):.0f}"
            " % of the samples (expected < 10 %): position noise? give measured velocities or "
            "excite with larger moves"
        )
    if float(np.mean(sig[1])) < 0.2:
        raise ExcitationError(
            f"{name} stage: it is at rest in {100 * (1 - float(np.mean(sig[1]))):.0f} % of "
            "the samples (expected moving in >= 20 %): not excited"
        )
    grid = _a_grid(dt, seg_len * dt)

    def fit_a(pr: _Problem, near: tuple[float, float] | None = None) -> float:
        if near is not None:  # a local search about a known estimate
            return _golden(lambda a: pr.solve(a)[0], near[0], near[1], 28)
        rss = [pr.solve(float(a))[0] for a in grid]
        i = int(np.argmin(rss))
        lo = float(grid[max(i - 1, 0)])
        hi = float(grid[min(i + 1, len(grid) - 1)])
        return _golden(lambda a: pr.solve(a)[0], lo, hi, 24) if hi > lo else float(grid[i])

    def near(a: float) -> tuple[float, float] | None:
        return (0.5 * a - 1.0, 2.0 * a + 1.0) if a > 0 else None

    def fit_model(
        sig: FloatArray, start: tuple[tuple[float, ...], float] | None = None
    ) -> tuple[_Problem, tuple[float, ...], float]:
        """The disturbance lines and ``a`` for the friction signs ``sig``: searched, or from
        ``start`` (lines, a) refined."""

        def problem(freqs: tuple[float, ...]) -> _Problem:
            return _Problem(ya, ua, sig, dt, seg_len, disturbance_order, True, freqs, t0, obs, keep)

        freqs, a_hat = find_lines(problem) if start is None else start
        prob = problem(freqs)
        a_hat = fit_a(prob, near(a_hat))
        # the lines refined with the whole model, alternating with a (a line's frequency and
        # the pole trade off: 0.03 Hz off at 10 Hz left 12 nm of residual and a 30 % off)
        span = 0.5 / (ya.shape[0] * dt)
        for _round in range(4 if freqs else 0):
            for i_f in range(len(freqs)):

                def rss_at(
                    f: float, i_f: int = i_f, fs: tuple[float, ...] = freqs, a0: float = a_hat
                ) -> float:
                    return float(problem((*fs[:i_f], f, *fs[i_f + 1 :])).solve(a0)[0])

                f_new = _golden(rss_at, freqs[i_f] - span, freqs[i_f] + span, 24)
                freqs = (*freqs[:i_f], f_new, *freqs[i_f + 1 :])
            prob = problem(freqs)
            a_new = fit_a(prob, near(a_hat))
            done = abs(a_new - a_hat) < 1e-3 * max(1.0, abs(a_hat))
            a_hat = a_new
            if done:
                break
            span *= 0.5
        return prob, freqs, a_hat

    def find_lines(
        problem: Callable[[tuple[float, ...]], _Problem],
    ) -> tuple[tuple[float, ...], float]:
        """Periodic input disturbances, the strongest first, each kept if it halves the
        residual: located by the RSS of the whole model with one more line, over a grid
        from 4 / (8 T) to 20 / segment (at most a tenth of the sample rate), ``T`` the span
        fitted. The RSS lobe of a line is ~1 / T wide, its bottom narrower (0.2 Hz off a 10 Hz
        line in 0.6 s left more RSS than the line's ~30 Hz leak through 50 ms segments): a grid
        4x finer than 1 / T, and its three deepest minima refined."""
        prob = problem(())
        a_hat = fit_a(prob)
        freqs: tuple[float, ...] = ()
        step = 0.25 / (keep.size * seg_len * dt)
        f_all = np.arange(4.0 * step, min(20.0 / (seg_len * dt), 0.1 / dt), step)
        for _ in range(harmonics):
            far = np.all(np.abs(f_all[:, None] - np.array([*freqs, -1e9])[None, :]) > step, 1)
            f_grid = f_all[far]
            if f_grid.size < 3:
                break
            rss_f = prob.line_rss(a_hat, f_grid)
            inner = (rss_f[1:-1] <= rss_f[:-2]) & (rss_f[1:-1] <= rss_f[2:])
            minima = np.concatenate([[0], np.flatnonzero(inner) + 1, [f_grid.size - 1]])
            minima = minima[np.argsort(rss_f[minima])][:3]

            def rss_f1(f: float, fr: tuple[float, ...] = freqs, a0: float = a_hat) -> float:
                return float(problem((*fr, f)).solve(a0)[0])

            cands = []
            for j in minima:
                f_j = float(f_grid[j])
                f_r = _golden(rss_f1, max(f_j - step, 0.5 * step), f_j + step, 10)
                cands.append((rss_f1(f_r), f_r))
            f_best = min(cands)[1]
            cand = problem((*freqs, f_best))
            a_c = fit_a(cand)
            if cand.solve(a_c)[0] > 0.5 * prob.solve(a_hat)[0]:
                break
            freqs, prob, a_hat = (*freqs, f_best), cand, a_c
        return freqs, a_hat

    prob, freqs, a_hat = fit_model(sig)

    # friction signs from the model's own velocity (every period, late ticks included; the
    # reversals placed on the model's arc, not on central differences of the positions), the
    # rest found from the positions kept; refitted until the signs no longer change
    rest_iv = 1.0 - sig[1]
    v_pos = _sample_velocities(ya, va, dt)
    for _pass in range(3):
        _rss, theta_p, _res_p = prob.solve(a_hat)
        vm = v_pos.copy()
        v_seg = prob.velocities(a_hat, theta_p, prob.nuisance(a_hat, theta_p))
        k_seg = prob.seg_index[:, None] * seg_len + np.arange(seg_len)[None, :]
        vm[k_seg.reshape(-1)] = v_seg.reshape(-1)
        sig_m = _motion_signs(ya, vm, dt, rest=rest_iv)
        if np.array_equal(sig_m[2], sig[2]) and np.allclose(sig_m[0], sig[0], atol=0.02):
            break
        sig = sig_m

        prob, freqs, a_hat = fit_model(sig, (freqs, a_hat))

    xp, yp, _q, nuis_rank = prob.projection(a_hat)
    rss_hat, theta, r = prob._fit(xp, yp)
    da = 1e-4 * max(1.0, abs(a_hat))
    dr_da = (prob.residual(a_hat + da, theta) - prob.residual(a_hat - da, theta)) / (2 * da)
    s_cnt, l_len, m = xp.shape
    jac = np.concatenate([-dr_da[:, :, None], xp], axis=2)  # d(prediction)/d(a, theta)
    p = m + 1
    jf = jac.reshape(-1, p)
    jtj = jf.T @ jf
    try:
        inv = np.linalg.inv(jtj)
    except np.linalg.LinAlgError as exc:
        raise ExcitationError(f"{name} stage: the parameters are not identifiable ({exc})") from exc
    dof = prob.n_obs - nuis_rank - p
    cov_cl = rss_hat / max(dof, 1) * inv
    g_s = np.einsum("slp,sl->sp", jac, r)  # per-segment score
    cov_rob = inv @ (g_s.T @ g_s) @ inv * (s_cnt / (s_cnt - 1.0))
    # one covariance: the robust correlation structure with the larger of the two variances
    sd = np.sqrt(np.maximum(np.diag(cov_cl), np.diag(cov_rob)))
    d_rob = np.sqrt(np.maximum(np.diag(cov_rob), 1e-300))
    cov = cov_rob / np.outer(d_rob, d_rob) * np.outer(sd, sd)
    b = float(theta[0])
    if not b > 0.0:
        raise ExcitationError(
            f"{name} stage: the fitted b = {b:.3g} m/s^2 is not positive: the record does not "
            "excite the stage (or the input sign is inverted)"
        )

    def ratio_var(j: int) -> float:  # variance of theta_j / b (delta method)
        grad = np.zeros(p)
        grad[1] = -float(theta[j]) / (b * b)
        grad[1 + j] = 1.0 / b
        return float(grad @ cov @ grad)

    # nuisance per segment (for the model response and the per-segment disturbance)
    x = prob.responses(a_hat)
    kz = prob.n_nuis
    z = x[:, :, :kz]
    gam = prob.nuisance(a_hat, theta)
    y_model = (x[:, :, kz:] @ theta + np.einsum("slk,sk->sl", z, gam)).reshape(-1)
    ic, io = prob.i_coulomb, prob.i_offset
    est = [a_hat, b, float(theta[ic]) / b]
    var = [float(cov[0, 0]), float(cov[1, 1]), ratio_var(ic)]
    if disturbance_order < 0:
        est.append(float(theta[io]) / b)
        var.append(ratio_var(io))
    else:
        seg_c = gam[:, 2] / b
        est.append(float(np.mean(seg_c)))
        var.append(float(np.var(seg_c, ddof=1)) / s_cnt)
    # block estimates: K contiguous blocks of segments, each fitted on its own (a included);
    # their spread also carries model error that varies along the record
    n_blocks = min(6, s_cnt // 2)
    span_a = max(8.0 * math.sqrt(max(var[0], 0.0)), 0.3 * abs(a_hat) + 0.5)
    near_a = (a_hat - span_a, a_hat + span_a)
    blocks = []
    for kb in range(n_blocks):
        i0, i1 = kb * s_cnt // n_blocks, (kb + 1) * s_cnt // n_blocks
        pb = _Problem(
            ya, ua, sig, dt, seg_len, disturbance_order, True, freqs, t0, obs, keep[i0:i1]
        )
        ab = fit_a(pb, near_a)
        _r, th, _res = pb.solve(ab)
        bb = float(th[0])
        blocks.append([ab, bb, float(th[pb.i_coulomb]) / bb, float(th[max(pb.i_offset, 0)]) / bb])
    tq_s = t_quantile_975(max(s_cnt - 1, 1))
    cis: list[tuple[float, float]] = []
    for q, (val, v_s) in enumerate(zip(est, var, strict=True)):
        hw = tq_s * math.sqrt(max(v_s, 0.0))
        if n_blocks >= 2 and (q < 3 or disturbance_order < 0):
            col = np.array([blk[q] for blk in blocks])
            v_b = float(np.var(col, ddof=1)) / n_blocks
            hw = max(hw, t_quantile_975(n_blocks - 1) * math.sqrt(v_b))
        # never narrower than what the fit resolves (its searches; the events' discretization):
        # +-1e-5 relative (without measurement noise the residual alone gave +-5e-7)
        hw = max(hw, 1e-5 * abs(val))
        cis.append((val - hw, val + hw))
    coulomb, offset = est[2], est[3]
    n_fit = prob.n_obs
    sel = prob.obs.reshape(-1) > 0.0
    k_fit = (prob.seg_index[:, None] * l_len + np.arange(l_len)[None, :]).reshape(-1)
    t = t0 + (d + k_fit[sel]) * dt
    return StageFit(
        stage=name,
        a=a_hat,
        a_ci95=cis[0],
        b=b,
        b_ci95=cis[1],
        coulomb=coulomb,
        coulomb_ci95=cis[2],
        offset=offset,
        offset_ci95=cis[3],
        residual_rms_m=float(math.sqrt(rss_hat / n_fit)),
        motion_rms_m=float(np.sqrt(np.sum(yp * yp) / n_fit)),
        samples=n_fit,
        segments=s_cnt,
        disturbance_hz=freqs,
        segment_s=seg_len * dt,
        t=t,
        y=prob.y.reshape(-1)[sel].copy(),
        y_model=y_model[sel],
    )


def _delay_rms(
    fit: StageFit,
    y: FloatArray,
    u: FloatArray,
    v: FloatArray | None,
    dt: float,
    d: int,
    segment_s: float,
    order: int,
) -> float:
    """RMS residual [m] of the model of ``fit`` (its disturbance lines) with the inputs delayed
    by ``d`` periods (a and all linear parameters refitted)."""
    if d:
        y, u = y[d:], u[:-d]
        v = None if v is None else v[d:]
    seg_len = max(8, round(fit.segment_s / dt))
    sig = _motion_signs(y, v, dt)
    prob = _Problem(y, u, sig, dt, seg_len, order, True, fit.disturbance_hz, fit.t[0])
    grid = _a_grid(dt, seg_len * dt)[::2]  # a moves with the delay: re-fit it (lines kept)
    rss = [prob.solve(float(a))[0] for a in grid]
    i = int(np.argmin(rss))
    lo, hi = float(grid[max(i - 1, 0)]), float(grid[min(i + 1, len(grid) - 1)])
    a = _golden(lambda x: prob.solve(x)[0], lo, hi, 10) if hi > lo else float(grid[i])
    rss_a, _theta, r = prob.solve(a)
    return math.sqrt(rss_a / r.size)


def excited_window(t: FloatArray, u: FloatArray, window_s: float = 0.05) -> tuple[float, float]:
    """``(t_start, t_end)`` [s] of the stage's excitation phase in a record that also holds it
    still: the contiguous span (gaps up to 4 windows or 0.5 s bridged) with the most input
    variation, where the input's moving standard deviation over ``window_s`` exceeds 0.5 x its
    largest."""
    n = t.shape[0]
    dt = float(np.median(np.diff(t)))
    k = max(2, min(n, round(window_s / dt)))
    c1 = np.concatenate([[0.0], np.cumsum(u)])
    c2 = np.concatenate([[0.0], np.cumsum(u * u)])
    m = (c1[k:] - c1[:-k]) / k
    var = np.maximum((c2[k:] - c2[:-k]) / k - m * m, 0.0)
    sd = np.sqrt(var)
    if sd.size == 0 or float(np.max(sd)) <= 0.0:
        return float(t[0]), float(t[-1]) + dt
    idx = np.flatnonzero(sd > 0.5 * float(np.max(sd)))
    # contiguous runs (gaps up to 4 windows or 0.5 s bridged); the one with the most excitation
    breaks = np.flatnonzero(np.diff(idx) > max(4 * k, int(0.5 / dt)))
    starts = np.concatenate([[0], breaks + 1])
    ends = np.concatenate([breaks, [idx.size - 1]])
    weight = [float(np.sum(sd[idx[a] : idx[b] + 1])) for a, b in zip(starts, ends, strict=True)]
    j = int(np.argmax(weight))
    return float(t[idx[starts[j]]]), float(t[min(idx[ends[j]] + k, n - 1)]) + dt


def identify(
    t: ArrayLikeF,
    y1: ArrayLikeF,
    y2: ArrayLikeF,
    u: ArrayLikeF,
    *,
    v1: ArrayLikeF | None = None,
    v2: ArrayLikeF | None = None,
    max_delay: int = 3,
    coarse_segment_s: float = 0.2,
    fine_segment_s: float = 0.05,
    coarse_disturbance_order: int = -1,
    fine_disturbance_order: int = 2,
    max_b_rel_ci: float = 0.1,
    windows: dict[str, tuple[float, float]] | None = None,
    applied: AppliedInputs | None = None,
) -> DualStageFit:
    """Identify both stages and the delay from a record (``u`` of shape (N, 2), ``u[k]`` the
    command computed from the sample at ``t[k]``).

    ``windows`` restricts each stage's fit to ``(t_start, t_end)`` [s] (its own excitation
    phase); by default each stage's window is the span where it is excited
    (:func:`excited_window`). Refuses with :class:`ExcitationError` a record that does not excite a
    stage, including one that pins its ``b`` only to worse than ``max_b_rel_ci`` (relative
    half-width of the 95 % interval).

    ``applied`` (:class:`~.timing.AppliedInputs`: the input each period actually got, as the
    stage reports it) replaces the commands: each stage is fitted on the period grid with the
    applied input (no delay search: the delay is in it), samples missing where a late tick
    integrated several periods; the delay reported is the median of the measured per-period
    delays over the windows (``delay_stats``: median, 95th percentile and largest).
    """
    ta = np.asarray(t, dtype=np.float64)
    ua = np.asarray(u, dtype=np.float64)
    n = ta.shape[0]
    if ta.ndim != 1 or n < 3 or ua.shape != (n, 2):
        raise InputError(f"t (N,) and u (N, 2) expected, got {ta.shape} and {ua.shape}")
    dts = np.diff(ta)
    if not np.all(dts > 0.0):
        raise InputError("t: sample times must be strictly increasing")
    if applied is not None:
        return _identify_applied(
            ta, y1, y2, applied, v1, v2, coarse_segment_s, fine_segment_s,
            coarse_disturbance_order, fine_disturbance_order, max_b_rel_ci, windows,
        )  # fmt: skip
    dt = float(np.median(dts))
    if float(np.max(np.abs(dts - dt))) > 0.5 * dt:
        gaps = int(np.sum(np.abs(dts - dt) > 0.5 * dt))
        raise InputError(
            f"t: {gaps} sampling gaps or jitter > half a period (dt = {dt:.3g} s): the fit "
            "needs the samples of one uniform loop (no lost samples)"
        )
    arrays: dict[str, tuple[FloatArray, FloatArray, FloatArray | None, float]] = {}
    segs = {"coarse": coarse_segment_s, "fine": fine_segment_s}
    orders = {"coarse": coarse_disturbance_order, "fine": fine_disturbance_order}
    for name, y, col, v in (("coarse", y1, 0, v1), ("fine", y2, 1, v2)):
        ya = np.asarray(y, dtype=np.float64)
        uc = ua[:, col]
        va = None if v is None else np.asarray(v, dtype=np.float64)
        t_start = float(ta[0])
        win = windows[name] if windows and name in windows else excited_window(ta, uc)
        if win is not None:
            lo, hi = win
            sel = (ta >= lo) & (ta < hi)
            ya, uc = ya[sel], uc[sel]
            va = None if va is None else va[sel]
            t_start = float(ta[sel][0]) if sel.any() else t_start
        arrays[name] = (ya, uc, va, t_start)

    def full(name: str, d: int) -> StageFit:
        ya, uc, va, t_start = arrays[name]
        return fit_stage(
            name,
            ya,
            uc,
            dt,
            v=va,
            delay_periods=d,
            segment_s=segs[name],
            disturbance_order=orders[name],
            t0=t_start,
        )

    fits0 = {name: full(name, 0) for name in ("coarse", "fine")}
    score: dict[int, float] = {}
    rms: dict[int, float] = {}
    for d in range(max_delay + 1):  # the delay: the smallest residual at the d = 0 model
        per = []
        for name in ("coarse", "fine"):
            ya, uc, va, _t = arrays[name]
            per.append(_delay_rms(fits0[name], ya, uc, va, dt, d, segs[name], orders[name]))
        score[d] = sum(math.log(x + 1e-300) for x in per)
        rms[d] = 0.5 * sum(per)
    best = min(score, key=lambda k: score[k])
    results = {0: (fits0["coarse"], fits0["fine"])}
    if best != 0:
        results[best] = (full("coarse", best), full("fine", best))
    coarse, fine = results[best]
    _check_b(coarse, fine, max_b_rel_ci)
    return DualStageFit(
        coarse=coarse,
        fine=fine,
        delay_periods=best,
        control_rate_hz=1.0 / dt,
        residual_by_delay=rms,
    )


def _check_b(coarse: StageFit, fine: StageFit, max_b_rel_ci: float) -> None:
    for f in (coarse, fine):
        if f.b_rel_ci > max_b_rel_ci:
            raise ExcitationError(
                f"{f.stage} stage: the record pins b only to +-{100 * f.b_rel_ci:.1f} % "
                f"(b = {f.b:.4g} m/s^2, 95 % interval [{f.b_ci95[0]:.4g}, {f.b_ci95[1]:.4g}]); "
                f"expected +-{100 * max_b_rel_ci:.0f} % or better: excite the stage longer or "
                "with larger moves (`dualstage identify --run`)"
            )


def _identify_applied(
    ta: FloatArray,
    y1: ArrayLikeF,
    y2: ArrayLikeF,
    applied: AppliedInputs,
    v1: ArrayLikeF | None,
    v2: ArrayLikeF | None,
    coarse_segment_s: float,
    fine_segment_s: float,
    coarse_order: int,
    fine_order: int,
    max_b_rel_ci: float,
    windows: dict[str, tuple[float, float]] | None,
) -> DualStageFit:
    """:func:`identify` on the period grid of ``applied`` (see there)."""
    tp = applied.t
    m = tp.shape[0]
    if m < 3:
        raise InputError(f"applied inputs: {m} periods, expected at least 3")
    dt = float(np.median(np.diff(tp)))
    if float(np.max(np.abs(np.diff(tp) - dt))) > 1e-6 * dt:
        raise InputError("applied inputs: the periods must be consecutive (a uniform grid)")
    kf = (ta - tp[0]) / dt
    ks = np.rint(kf).astype(np.int64)
    if float(np.max(np.abs(kf - ks))) > 0.05:
        raise InputError(
            f"t: the samples are not on the period grid of the applied inputs (dt = {dt:.3g} s)"
        )
    inside = (ks >= 0) & (ks < m)
    delays = applied.delay
    d_used: list[NDArray[np.int64]] = []
    fits: dict[str, StageFit] = {}
    specs = (
        ("coarse", y1, v1, 0, coarse_segment_s, coarse_order),
        ("fine", y2, v2, 1, fine_segment_s, fine_order),
    )
    for name, y, v, col, seg_s, order in specs:
        yg = np.full(m, np.nan)
        yg[ks[inside]] = np.asarray(y, dtype=np.float64)[inside]
        vg = None
        if v is not None:
            vg = np.full(m, np.nan)
            vg[ks[inside]] = np.asarray(v, dtype=np.float64)[inside]
        ug = applied.u[:, col]
        if windows and name in windows:
            lo, hi = windows[name]
        else:
            ok = np.isfinite(ug)
            lo, hi = excited_window(tp[ok], ug[ok])
        sel = np.flatnonzero((tp >= lo - 1e-9 * dt) & (tp < hi - 1e-9 * dt))
        if sel.size == 0:
            raise ExcitationError(f"{name} stage: no period in its window [{lo:.4g}, {hi:.4g}) s")
        # from the first period with a sample
        first = sel[np.flatnonzero(np.isfinite(yg[sel]))]
        if first.size == 0:
            raise ExcitationError(f"{name} stage: no sample in its window")
        sel = sel[sel >= first[0]]
        fits[name] = fit_stage(
            name, yg[sel], ug[sel], dt, v=None if vg is None else vg[sel],
            segment_s=seg_s, disturbance_order=order, t0=float(tp[sel[0]]),
        )  # fmt: skip
        d_used.append(delays[sel])
    _check_b(fits["coarse"], fits["fine"], max_b_rel_ci)
    dd = np.concatenate(d_used)
    dd = dd[dd >= 0]
    stats: dict[str, float] = {}
    d_med = 0
    if dd.size:
        d_med = int(np.rint(np.median(dd)))
        stats = {
            "median": float(np.median(dd)),
            "p95": float(np.percentile(dd, 95)),
            "max": float(np.max(dd)),
            "periods_known_fraction": float(dd.size) / float(sum(x.size for x in d_used)),
        }
    return DualStageFit(
        coarse=fits["coarse"],
        fine=fits["fine"],
        delay_periods=d_med,
        control_rate_hz=1.0 / dt,
        delay_stats=stats,
    )


def identify_run(run: Any, **kwargs: Any) -> DualStageFit:
    """:func:`identify` on a :class:`~.metrics.RunData` (a bag's or a simulation's record)."""
    return identify(run.t, run.y1, run.y2, run.u, **kwargs)
