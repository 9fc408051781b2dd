"""Time-optimal reference (core/trajectory.py): closed forms, integration, optimality, generator.

Independent checks only: a fine-step RK4 integrator of ``y'' + a y' = b u`` driven by the
segment's bang-bang input, a forward exact-arc propagator with a numeric velocity root for the
brute-force search, the literal (corrected) paper formulas, and finite differences.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np
import pytest
from numpy.testing import assert_allclose

from dualstage_ros.core.errors import ConfigurationError, DualStageError, InputError
from dualstage_ros.core.model import DualStageModel, StageModel
from dualstage_ros.core.trajectory import (
    BangBangSegment,
    ReferenceGenerator,
    RefSample,
    ReplanResult,
    TrajectoryConfig,
    final_time,
    plan_move,
    switching_function,
    switching_time,
)

COARSE = DualStageModel().coarse
FINE = DualStageModel().fine
XF = 0.005  # the paper's 5 mm move [m]


# ---------------------------------------------------------------------------------------------
# independent helpers


def rk4_arc(a: float, c: float, y: float, v: float, duration: float, n: int) -> tuple[float, float]:
    """Fine-step RK4 of ``y' = v, v' = c - a v`` over ``duration`` [s]."""
    if duration <= 0.0:
        return y, v
    h = duration / n
    for _ in range(n):
        k1y, k1v = v, c - a * v
        k2y, k2v = v + 0.5 * h * k1v, c - a * (v + 0.5 * h * k1v)
        k3y, k3v = v + 0.5 * h * k2v, c - a * (v + 0.5 * h * k2v)
        k4y, k4v = v + h * k3v, c - a * (v + h * k3v)
        y += h / 6.0 * (k1y + 2 * k2y + 2 * k3y + k4y)
        v += h / 6.0 * (k1v + 2 * k2v + 2 * k3v + k4v)
    return y, v


def integrate(seg: BangBangSegment, n: int = 2000) -> tuple[float, float, float, float]:
    """RK4 through both arcs with the segment's input: (y, v) at t_switch and at t_final."""
    ys, vs = rk4_arc(seg.a, seg.b * seg.u_first, seg.y0, seg.v0, seg.t_switch - seg.t_start, n)
    yf, vf = rk4_arc(seg.a, seg.b * seg.u_second, ys, vs, seg.t_final - seg.t_switch, n)
    return ys, vs, yf, vf


def arc_exact(a: float, c: float, y: Any, v: Any, tau: Any) -> tuple[Any, Any]:
    """Forward exact solution of one constant-input arc (test-side, plain formula)."""
    e = np.exp(-a * tau)
    return y + (c / a) * tau + (v - c / a) * (1.0 - e) / a, c / a + (v - c / a) * e


def brute_force_check(
    model: StageModel, y0: float, v0: float, target: float, alpha: float, t_opt: float
) -> None:
    """No bang-bang profile (either first arc, any switching time) reaches the target at rest
    faster than ``t_opt``, and the fastest feasible one found numerically takes ``t_opt``.

    For each first-arc sign and switching time ``t1`` on a fine grid, the second arc (opposite
    sign) runs until the velocity is zero (``tau2`` from the exact arc); the miss distance
    ``x(t1 + tau2)`` is continuous in ``t1``, so a feasible profile is a zero of it. A sign change
    of the miss between neighbouring grid points that are both faster than ``t_opt`` would be a
    faster feasible profile.
    """
    a, big_b = model.a, alpha * model.b
    scale = max(abs(target - y0), abs(v0) * max(t_opt, 1e-6), 1e-12)
    best = math.inf
    for sigma in (1.0, -1.0):
        c1, c2 = sigma * big_b, -sigma * big_b
        t1 = np.linspace(0.0, 3.0 * t_opt + 1e-3, 30001)
        y1, v1 = arc_exact(a, c1, y0, v0, t1)
        arg = 1.0 - a * v1 / c2  # v(tau) = 0 under c2 at tau = ln(arg)/a, needs arg >= 1
        ok = arg >= 1.0
        tau2 = np.where(ok, np.log(np.where(ok, arg, 1.0)) / a, np.nan)
        y2, v2 = arc_exact(a, c2, y1, v1, np.where(ok, tau2, 0.0))
        miss = np.where(ok, y2 - target, np.nan)
        total = t1 + tau2
        assert np.all(np.abs(v2[ok]) <= 1e-9 * scale / max(t_opt, 1e-6) + 1e-15)
        fast = ok & (total < t_opt * (1.0 - 1e-7) - 1e-12)
        pair = fast[:-1] & fast[1:]
        flips = pair & (np.sign(miss[:-1]) != np.sign(miss[1:]))
        assert not np.any(flips), f"faster feasible profile near t1={t1[:-1][flips]}"
        assert np.all(np.abs(miss[fast]) > 0.0)
        # fastest feasible profile of this sign: refine every sign change of the miss
        both = ok[:-1] & ok[1:]
        for k in np.nonzero(both & (np.sign(miss[:-1]) != np.sign(miss[1:])))[0]:
            lo, hi = t1[k], t1[k + 1]
            for _ in range(80):
                mid = 0.5 * (lo + hi)
                ym, vm = arc_exact(a, c1, y0, v0, mid)
                tm = math.log(1.0 - a * vm / c2) / a
                yy, _ = arc_exact(a, c2, ym, vm, tm)
                if np.sign(yy - target) == np.sign(miss[k]):
                    lo = mid
                else:
                    hi = mid
            ym, vm = arc_exact(a, c1, y0, v0, lo)
            best = min(best, lo + math.log(1.0 - a * vm / c2) / a)
        # single-arc profile (t1 = 0) exactly on the curve
        if ok[0] and abs(miss[0]) <= 1e-12 * scale:
            best = min(best, float(total[0]))
    assert_allclose(best, t_opt, rtol=1e-7, atol=1e-12)


def check_segment(seg: BangBangSegment, tol: float = 1e-9) -> None:
    """End at target with zero velocity (RK4), sample == RK4 at the switch, continuity."""
    ys, vs, yf, vf = integrate(seg)
    t = np.linspace(seg.t_start, seg.t_final, 401)
    pos, vel, _ = seg.sample(t)
    xscale = max(abs(seg.target - seg.y0), float(np.max(np.abs(pos - seg.target))), 1e-12)
    vscale = max(float(np.max(np.abs(vel))), 1e-12)
    assert abs(yf - seg.target) <= tol * xscale
    assert abs(vf) <= tol * vscale
    assert abs(seg.y_switch - ys) <= tol * xscale
    assert abs(seg.v_switch - vs) <= tol * vscale
    # continuity of position and velocity at the switch and at the end
    eps = 1e-10
    for tc in (seg.t_switch, seg.t_final):
        p, v, _ = seg.sample([tc - eps, tc, tc + eps])
        amax = seg.b * seg.alpha + seg.a * vscale
        assert np.max(np.abs(np.diff(p))) <= vscale * eps * 1.01 + 1e-15 * xscale
        assert np.max(np.abs(np.diff(v))) <= amax * eps * 1.01 + 1e-12 * vscale


# ---------------------------------------------------------------------------------------------
# closed forms


@pytest.mark.parametrize(
    ("model", "ts_ms", "tf_ms"), [(COARSE, 21.88, 42.78), (FINE, 11.21, 22.10)]
)
def test_errata_table(model: StageModel, ts_ms: float, tf_ms: float) -> None:
    assert_allclose(switching_time(model, XF) * 1e3, ts_ms, atol=0.005)
    assert_allclose(final_time(model, XF) * 1e3, tf_ms, atol=0.005)
    seg = plan_move(model, 0.0, 0.0, XF)
    assert_allclose([seg.t_switch, seg.t_final], [ts_ms * 1e-3, tf_ms * 1e-3], atol=5e-6)


@pytest.mark.parametrize("model", [COARSE, FINE])
@pytest.mark.parametrize("xf", [1e-7, 1e-4, 0.005, 0.1, 2.0])
@pytest.mark.parametrize("alpha", [1.0, 0.9, 0.5])
def test_closed_forms_match_paper_and_identity(model: StageModel, xf: float, alpha: float) -> None:
    a, big_b = model.a, alpha * model.b
    ts = switching_time(model, xf, alpha)
    tf = final_time(model, xf, alpha)
    # eq 8 (corrected) literally, and eq 12 with v(t_s) from eq 10
    ts_paper = -(1.0 / a) * math.log(1.0 - math.sqrt(1.0 - math.exp(-(a * a / big_b) * xf)))
    v_ts = (big_b / a) * (1.0 - math.exp(-a * ts_paper))
    tf_paper = ts_paper + (1.0 / a) * math.log(1.0 + (a / big_b) * v_ts)
    rtol = 1e-6 if xf < 1e-5 else 1e-11  # the literal formula cancels for tiny moves
    assert_allclose(ts, ts_paper, rtol=rtol)
    assert_allclose(tf, tf_paper, rtol=rtol)
    assert_allclose(tf, 2.0 * ts - a * xf / big_b, rtol=1e-12)
    # eq 9 at t_s equals the switching curve (eq 15 with |x_2| = v(t_s)) at the same speed
    x1_ts = (big_b / a) * ts + (big_b / a**2) * (math.exp(-a * ts) - 1.0)
    v_ts = (big_b / a) * (1.0 - math.exp(-a * ts))
    x1_curve = xf + (big_b / a**2) * math.log(1.0 + (a / big_b) * v_ts) - v_ts / a
    assert_allclose(x1_ts, x1_curve, rtol=1e-9, atol=1e-15)
    # signed distance: same times either direction; zero distance takes no time
    assert switching_time(model, -xf, alpha) == ts
    assert final_time(model, -xf, alpha) == tf


def test_zero_distance_times() -> None:
    assert switching_time(COARSE, 0.0) == 0.0
    assert final_time(COARSE, 0.0) == 0.0


@pytest.mark.parametrize("model", [COARSE, FINE])
def test_derating_lengthens_the_move(model: StageModel) -> None:
    t1 = final_time(model, XF, 1.0)
    for alpha, pct in ((0.9, 5.0), (0.8, 12.0), (0.7, 20.0)):
        longer = (final_time(model, XF, alpha) / t1 - 1.0) * 100.0
        assert abs(longer - pct) < 0.6, (alpha, longer)
    # and the derated move uses exactly alpha of the input bound
    seg = plan_move(model, 0.0, 0.0, XF, alpha=0.8)
    assert (seg.u_first, seg.u_second) == (0.8, -0.8)
    check_segment(seg)


# ---------------------------------------------------------------------------------------------
# single moves: integration, continuity, optimality

CASES = [
    # (model, y0, v0, target, alpha)                          what it exercises
    (COARSE, 0.0, 0.0, XF, 1.0),  # the paper's move
    (FINE, 0.0, 0.0, XF, 1.0),
    (COARSE, 0.0, 0.0, -XF, 0.9),  # negative move
    (COARSE, 0.012, 0.0, 0.003, 0.9),  # non-zero start, negative
    (COARSE, -0.02, 0.0, 0.01, 0.7),  # non-zero start, positive
    (COARSE, 0.0, 0.15, XF, 0.9),  # moving toward the target, still accelerate
    (COARSE, 0.0, 0.30, 0.004, 0.9),  # too fast: brake, overshoot, come back
    (COARSE, 0.003, 0.1, 0.0, 0.9),  # target behind a moving reference
    (FINE, 0.0, -0.2, 0.002, 1.0),  # moving away from the target
    (COARSE, 0.0, 6.0, 0.01, 1.0),  # faster than the terminal speed B/a (5.09 m/s)
    (COARSE, 0.0, 1e-3, 0.0, 1.0),  # only a residual velocity at the target
    (COARSE, 0.0, 0.0, 1e-9, 1.0),  # a tiny move
]


@pytest.mark.parametrize(("model", "y0", "v0", "target", "alpha"), CASES)
def test_move_reaches_target_at_rest(
    model: StageModel, y0: float, v0: float, target: float, alpha: float
) -> None:
    seg = plan_move(model, y0, v0, target, t_start=0.37, alpha=alpha)
    assert seg.t_start == 0.37 and seg.t_start <= seg.t_switch <= seg.t_final
    check_segment(seg)
    # sample matches the RK4 trajectory inside both arcs
    n = 4000
    for frac in (0.25, 0.5, 0.75):
        t = seg.t_start + frac * seg.duration
        if t < seg.t_switch:
            y, v = rk4_arc(seg.a, seg.b * seg.u_first, y0, v0, t - seg.t_start, n)
        else:
            y, v = rk4_arc(seg.a, seg.b * seg.u_second, seg.y_switch, seg.v_switch,
                           t - seg.t_switch, n)  # fmt: skip
        p, vel, _ = seg.sample(t)
        assert_allclose([p, vel], [y, v], rtol=1e-9, atol=1e-12 * max(abs(target - y0), 1e-3))
    # before the start: start state held; after the end: target at rest
    pe, ve, ae = seg.sample([seg.t_start - 1.0, seg.t_final, seg.t_final + 5.0])
    assert_allclose(pe, [y0, target, target], rtol=0, atol=0)
    assert_allclose(ve, [v0, 0.0, 0.0], rtol=0, atol=0)
    assert_allclose(ae, 0.0, atol=0)


@pytest.mark.parametrize(("model", "y0", "v0", "target", "alpha"), CASES)
def test_move_is_time_optimal(
    model: StageModel, y0: float, v0: float, target: float, alpha: float
) -> None:
    seg = plan_move(model, y0, v0, target, t_start=0.0, alpha=alpha)
    brute_force_check(model, y0, v0, target, alpha, seg.t_final)


@pytest.mark.parametrize(("model", "y0", "v0", "target", "alpha"), CASES)
def test_move_follows_switching_function_eq7(
    model: StageModel, y0: float, v0: float, target: float, alpha: float
) -> None:
    """u = -alpha sgn(s) on the first arc; the second arc runs along s = 0."""
    seg = plan_move(model, y0, v0, target, alpha=alpha)
    t = np.linspace(seg.t_start, seg.t_final, 201)[:-1]
    pos, vel, acc = seg.sample(t)
    u = seg.input(t)
    assert_allclose(acc, model.b * u - model.a * vel, rtol=1e-12, atol=1e-12 * model.b)
    xscale = max(abs(target - y0), abs(v0) * seg.duration, 1e-12)
    for ti, p, v, ui in zip(t, pos, vel, u, strict=True):
        s = switching_function(model, p - target, v, alpha)
        if ti < seg.t_switch - 1e-9 * seg.duration:
            assert ui == -alpha * math.copysign(1.0, s)
            assert abs(s) > 0.0
        elif ti > seg.t_switch:
            assert abs(s) <= 1e-9 * xscale
            assert ui == -alpha * math.copysign(1.0, v)


@pytest.mark.parametrize(
    ("model", "y0", "v0", "target", "alpha"),
    [
        # found by fuzzing against a 50-digit oracle: tiny offset, comparatively large velocity
        (StageModel(a=0.01724985215508435, b=711.595970170161), 4.487e-12, -2.0022e-4, 0.0, 0.45),
        (COARSE, 1e-12, 0.2, 0.0, 1.0),
        (COARSE, -1e-12, 1e-7, 0.0, 1.0),
        (FINE, 0.0, -1e-9, 1e-14, 1.0),
        (StageModel(a=50.0, b=0.5), 0.0, 0.0, 0.01, 1.0),  # damping-dominated stage
        (StageModel(a=1e-3, b=100.0), 0.0, 0.0, -0.3, 1.0),  # almost a double integrator
    ],
)
def test_extreme_states_are_accurate(
    model: StageModel, y0: float, v0: float, target: float, alpha: float
) -> None:
    seg = plan_move(model, y0, v0, target, alpha=alpha)
    check_segment(seg)


@pytest.mark.parametrize("model", [COARSE, FINE])
def test_remainder_of_an_optimal_move_is_optimal(model: StageModel) -> None:
    """Bellman: re-planning from any state of a time-optimal move ends at the same time."""
    seg = plan_move(model, 0.0, 0.0, XF, alpha=0.9)
    for t in np.linspace(0.0, seg.t_final, 23)[1:-1]:
        p, v, _ = seg.sample(t)
        rest = plan_move(model, float(p), float(v), XF, t_start=float(t), alpha=0.9)
        assert_allclose(rest.t_final, seg.t_final, rtol=0, atol=1e-12)
        if t > seg.t_switch:  # on the switching curve: a single arc
            assert rest.t_switch - rest.t_start <= 1e-12
            assert rest.u_second == -0.9
        else:
            assert_allclose(rest.t_switch, seg.t_switch, rtol=0, atol=1e-12)


def test_acceleration_is_derivative_of_velocity() -> None:
    seg = plan_move(COARSE, 0.001, 0.05, -0.004, alpha=0.9)
    h = 1e-7
    t = np.linspace(seg.t_start + 2 * h, seg.t_final - 2 * h, 333)
    t = t[np.abs(t - seg.t_switch) > 2 * h]
    p_m, v_m, _ = seg.sample(t - h)
    p_p, v_p, _ = seg.sample(t + h)
    _, v, acc = seg.sample(t)
    assert_allclose((v_p - v_m) / (2 * h), acc, rtol=1e-5, atol=1e-5)
    assert_allclose((p_p - p_m) / (2 * h), v, rtol=1e-6, atol=1e-9)


def test_negative_move_is_mirror_and_translation_invariant() -> None:
    pos_seg = plan_move(COARSE, 0.0, 0.0, XF, alpha=0.9)
    neg_seg = plan_move(COARSE, 0.0, 0.0, -XF, alpha=0.9)
    shifted = plan_move(COARSE, 0.1, 0.0, 0.1 - XF, alpha=0.9)
    assert neg_seg.u_first == -0.9 and neg_seg.u_second == 0.9
    assert_allclose([neg_seg.t_switch, neg_seg.t_final], [pos_seg.t_switch, pos_seg.t_final])
    assert_allclose([shifted.t_switch, shifted.t_final], [neg_seg.t_switch, neg_seg.t_final])
    t = np.linspace(-0.01, 0.06, 300)
    for a_, b_ in zip(pos_seg.sample(t), neg_seg.sample(t), strict=True):
        assert_allclose(b_, -a_, rtol=1e-12, atol=1e-18)
    ps, vs, _ = shifted.sample(t)
    pn, vn, _ = neg_seg.sample(t)
    assert_allclose(ps - 0.1, pn, atol=1e-15)
    assert_allclose(vs, vn, rtol=1e-9, atol=1e-15)


def test_zero_length_move() -> None:
    seg = plan_move(COARSE, 0.002, 0.0, 0.002, t_start=1.0)
    assert seg.t_start == seg.t_switch == seg.t_final == 1.0
    assert seg.u_first == seg.u_second == 0.0 and seg.duration == 0.0
    p, v, acc = seg.sample([0.0, 1.0, 2.0])
    assert_allclose(p, 0.002, atol=0)
    assert_allclose(v, 0.0, atol=0)
    assert_allclose(acc, 0.0, atol=0)


def test_sample_shapes_and_scalar_path() -> None:
    seg = plan_move(FINE, 0.0, 0.0, XF)
    grid = np.linspace(-0.01, 0.03, 12).reshape(3, 4)
    p, v, acc = seg.sample(grid)
    assert p.shape == v.shape == acc.shape == (3, 4)
    for t, pi, vi, ai in zip(grid.ravel(), p.ravel(), v.ravel(), acc.ravel(), strict=True):
        s = seg.state_at(float(t))
        assert_allclose([s.position, s.velocity, s.acceleration], [pi, vi, ai], rtol=1e-12)
    p0, _, _ = seg.sample(0.005)
    assert p0.shape == ()


# ---------------------------------------------------------------------------------------------
# generator


def make_gen(**kw: object) -> ReferenceGenerator:
    return ReferenceGenerator(COARSE, TrajectoryConfig(**kw))  # type: ignore[arg-type]


def test_generator_default_is_paper_move_derated() -> None:
    gen = ReferenceGenerator(COARSE, TrajectoryConfig())
    (seg,) = gen.segments
    assert seg.alpha == 0.9 and seg.target == XF and seg.t_start == 0.0
    assert_allclose(gen.end_time, final_time(COARSE, XF, 0.9), rtol=1e-14)
    assert gen.sample(-1.0).position == 0.0
    end = gen.sample(gen.end_time)
    assert (end.position, end.velocity, end.acceleration) == (XF, 0.0, 0.0)


def test_generator_scalar_equals_array_and_is_pure() -> None:
    gen = make_gen(targets_m=(0.005, -0.002), dwell_s=0.01, start_position_m=0.001)
    t = np.random.default_rng(1).uniform(-0.01, gen.end_time + 0.02, 500)
    p, v, acc = gen.sample_array(t)
    forward = [gen.sample(float(x)) for x in t]
    backward = [gen.sample(float(x)) for x in t[::-1]][::-1]
    assert forward == backward  # bit-identical whatever the order
    # numpy's and libm's expm1 may differ in the last bit: the scalar path is the reference
    assert_allclose([s.position for s in forward], p, rtol=1e-12, atol=1e-18)
    assert_allclose([s.velocity for s in forward], v, rtol=1e-12, atol=1e-18)
    assert_allclose([s.acceleration for s in forward], acc, rtol=1e-12, atol=1e-15)
    # a fresh generator with the same configuration gives identical samples
    again = make_gen(targets_m=(0.005, -0.002), dwell_s=0.01, start_position_m=0.001)
    assert [again.sample(float(x)) for x in t] == forward


def test_queue_with_dwell() -> None:
    dwell = 0.02
    gen = make_gen(targets_m=(0.005, 0.002, 0.002, -0.001), dwell_s=dwell, alpha=0.8)
    segs = gen.segments
    assert [s.target for s in segs] == [0.005, 0.002, 0.002, -0.001]
    assert segs[0].t_start == 0.0
    for prev, seg in itertools.pairwise(segs):
        assert_allclose(seg.t_start, prev.t_final + dwell, rtol=1e-15)
        assert seg.y0 == prev.target and seg.v0 == 0.0
        # at rest at the previous target during the dwell
        p, v, acc = gen.sample_array(np.linspace(prev.t_final, seg.t_start, 7)[:-1])
        assert_allclose(p, prev.target, atol=0)
        assert_allclose(v, 0.0, atol=0)
        assert_allclose(acc, 0.0, atol=0)
    assert segs[2].duration == 0.0  # the repeated target is a zero-length move
    assert_allclose(segs[1].duration, final_time(COARSE, 0.003, 0.8), rtol=1e-13)
    assert gen.end_time == segs[-1].t_final and gen.final_target == -0.001
    gen.queue_target(0.004, dwell_s=0.1)
    assert_allclose(gen.segments[-1].t_start, segs[-1].t_final + 0.1, rtol=1e-15)
    assert gen.final_target == 0.004
    # continuity over the whole timeline
    t = np.linspace(0.0, gen.end_time, 20001)
    p, v, _ = gen.sample_array(t)
    dt = t[1] - t[0]
    assert np.max(np.abs(np.diff(p))) <= np.max(np.abs(v)) * dt * 1.001
    assert np.max(np.abs(np.diff(v))) <= (COARSE.b * 0.8 + COARSE.a * np.max(np.abs(v))) * dt


def test_empty_queue_rests_at_start() -> None:
    gen = make_gen(targets_m=(), start_position_m=-0.003)
    assert gen.segments == [] and gen.end_time == 0.0
    s = gen.sample(1.0)
    assert (s.position, s.velocity, s.acceleration) == (-0.003, 0.0, 0.0)
    p, _, _ = gen.sample_array([0.0, 1.0])
    assert_allclose(p, -0.003, atol=0)


@pytest.mark.parametrize(("t_replan", "new_target"), [(0.012, -0.002), (0.03, 0.009), (0.02, 0.0)])
def test_replan_mid_move_is_continuous_and_time_optimal(t_replan: float, new_target: float) -> None:
    gen = make_gen()
    before = gen.sample(t_replan)
    assert before.velocity != 0.0
    old_later = gen.sample(t_replan + 0.005)
    assert gen.set_goal(new_target, t_replan) is ReplanResult.ACCEPTED
    seg = gen.segments[-1]
    assert seg.t_start == t_replan and seg.target == new_target
    # the history before the re-plan is unchanged, and position and velocity are continuous
    at = gen.sample(t_replan)
    assert (at.position, at.velocity) == (before.position, before.velocity)
    eps = 1e-9
    p, v, _ = gen.sample_array([t_replan - eps, t_replan, t_replan + eps])
    assert np.max(np.abs(np.diff(p))) <= 1.01 * abs(before.velocity) * eps + 1e-18
    assert np.max(np.abs(np.diff(v))) <= 1.01 * (COARSE.b + COARSE.a) * eps
    assert gen.sample(t_replan + 0.005) != old_later
    check_segment(seg)
    brute_force_check(COARSE, before.position, before.velocity, new_target, 0.9, seg.duration)
    assert gen.end_time == seg.t_final and gen.final_target == new_target


def test_replan_overshoot_target_behind_moving_reference() -> None:
    gen = make_gen(alpha=1.0)
    t = 0.015
    now = gen.sample(t)
    assert now.velocity > 0.1
    assert gen.set_goal(now.position, t) is ReplanResult.ACCEPTED  # stop where we are now
    seg = gen.segments[-1]
    assert seg.u_first == -1.0 and seg.u_second == 1.0  # brake, reverse, come back
    p, v, _ = gen.sample_array(np.linspace(t, seg.t_final, 2001))
    assert p.max() > now.position + 1e-4  # it must overshoot: it cannot stop in place
    assert v.min() < 0.0
    check_segment(seg)
    brute_force_check(COARSE, now.position, now.velocity, now.position, 1.0, seg.duration)


def test_replan_drops_queue_and_results() -> None:
    gen = make_gen(targets_m=(0.005, 0.0, 0.005), dwell_s=0.05)
    end0 = gen.end_time
    assert len(gen.segments) == 3
    # the move under way already goes there: keep it, drop the rest
    assert gen.set_goal(0.005, 0.01) is ReplanResult.ON_COURSE
    assert len(gen.segments) == 1 and gen.end_time < end0
    # during the rest at the target
    assert gen.set_goal(0.005, 0.07) is ReplanResult.ALREADY_THERE
    assert len(gen.segments) == 1
    # invalid goals change nothing
    seg_before = gen.segments
    assert gen.set_goal(math.nan, 0.08) is ReplanResult.REJECTED_NOT_FINITE
    assert gen.set_goal(0.001, math.inf) is ReplanResult.REJECTED_NOT_FINITE
    assert gen.set_goal(0.001, 0.06) is ReplanResult.REJECTED_IN_PAST  # before the last goal
    assert gen.segments == seg_before
    assert not ReplanResult.REJECTED_IN_PAST.ok and ReplanResult.ON_COURSE.ok
    # a new goal while at rest starts right away; a queued target follows it
    assert gen.set_goal(0.001, 0.1) is ReplanResult.ACCEPTED
    assert gen.segments[-1].t_start == 0.1 and gen.segments[-1].v0 == 0.0
    gen.queue_target(0.002, dwell_s=0.01)
    assert_allclose(gen.segments[-1].t_start, gen.segments[-2].t_final + 0.01, rtol=1e-15)
    # a goal before the planned moves start replaces them entirely
    g2 = make_gen(targets_m=(0.005,), start_position_m=0.0)
    g2.queue_target(0.01, dwell_s=1.0)
    assert g2.set_goal(0.0, 0.0) is ReplanResult.ALREADY_THERE
    assert g2.segments == [] and g2.final_target == 0.0
    assert g2.sample(0.5).position == 0.0
    # queued after a goal at t: never starts before t (history is fixed)
    g2.queue_target(0.003)
    assert g2.segments[-1].t_start == 0.0
    g3 = make_gen(targets_m=())
    assert g3.set_goal(0.0, 2.0) is ReplanResult.ALREADY_THERE
    g3.queue_target(0.003)
    assert g3.segments[-1].t_start == 2.0


def test_replan_repeatedly_during_a_move() -> None:
    """A goal every few ms, alternating direction: continuity everywhere, ends at the last goal."""
    gen = make_gen(alpha=0.9)
    goals = [(0.004, -0.003), (0.011, 0.006), (0.017, 0.0005), (0.021, 0.0049)]
    for tg, g in goals:
        assert gen.set_goal(g, tg) is ReplanResult.ACCEPTED
    t = np.linspace(0.0, gen.end_time + 0.01, 40001)
    p, v, _ = gen.sample_array(t)
    dt = t[1] - t[0]
    assert np.max(np.abs(np.diff(p))) <= np.max(np.abs(v)) * dt * 1.001
    assert np.max(np.abs(np.diff(v))) <= (COARSE.b * 0.9 + COARSE.a * np.max(np.abs(v))) * dt
    assert p[-1] == 0.0049 and v[-1] == 0.0
    for seg in gen.segments:
        check_segment(seg)


def test_random_start_states_property() -> None:
    """Seeded random states (both stages, both signs, all alphas): exact end, time-optimal."""
    rng = np.random.default_rng(20261214)
    for _ in range(12):
        model = COARSE if rng.random() < 0.5 else FINE
        alpha = float(rng.uniform(0.3, 1.0))
        vmax = alpha * model.b / model.a
        y0 = float(rng.uniform(-0.01, 0.01))
        v0 = float(rng.uniform(-0.5, 0.5) * vmax)
        target = float(rng.uniform(-0.01, 0.01))
        seg = plan_move(model, y0, v0, target, alpha=alpha)
        check_segment(seg)
        brute_force_check(model, y0, v0, target, alpha, seg.duration)


# ---------------------------------------------------------------------------------------------
# bad inputs


class _Duck:
    def __init__(self, a: float, b: float) -> None:
        self.a, self.b = a, b


@pytest.mark.parametrize(
    ("kw", "words"),
    [
        ({"alpha": 0.0}, ["alpha", "(0, 1]"]),
        ({"alpha": 1.5}, ["alpha", "(0, 1]"]),
        ({"alpha": math.nan}, ["alpha"]),
        ({"dwell_s": -0.1}, ["dwell_s", ">= 0"]),
        ({"start_position_m": math.inf}, ["start_position_m"]),
        ({"targets_m": (0.001, math.nan)}, ["targets_m"]),
        ({"targets_m": 0.005}, ["targets_m"]),
    ],
)
def test_bad_config(kw: dict[str, object], words: list[str]) -> None:
    with pytest.raises(ConfigurationError) as exc:
        TrajectoryConfig(**kw)  # type: ignore[arg-type]
    for w in words:
        assert w in str(exc.value)


@pytest.mark.parametrize(("a", "b", "name"), [(0.0, 10.0, "a"), (-1.0, 10.0, "a"),
                                              (2.0, 0.0, "b"), (2.0, math.nan, "b")])  # fmt: skip
def test_bad_model(a: float, b: float, name: str) -> None:
    with pytest.raises(ConfigurationError, match=name):
        StageModel(a=a, b=b)
    duck = _Duck(a, b)
    for call in (
        lambda: plan_move(duck, 0.0, 0.0, 0.001),  # type: ignore[arg-type]
        lambda: switching_time(duck, 0.001),  # type: ignore[arg-type]
        lambda: final_time(duck, 0.001),  # type: ignore[arg-type]
        lambda: ReferenceGenerator(duck, TrajectoryConfig()),  # type: ignore[arg-type]
    ):
        with pytest.raises(ConfigurationError, match=rf"model\.{name} = .*> 0"):
            call()


@pytest.mark.parametrize("alpha", [0.0, -0.5, 1.0000001, math.nan, math.inf, True, "0.9"])
def test_bad_alpha_argument(alpha: object) -> None:
    for call in (
        lambda: plan_move(COARSE, 0.0, 0.0, 0.001, alpha=alpha),  # type: ignore[arg-type]
        lambda: switching_time(COARSE, 0.001, alpha),  # type: ignore[arg-type]
        lambda: final_time(COARSE, 0.001, alpha),  # type: ignore[arg-type]
    ):
        with pytest.raises(InputError, match="alpha"):
            call()


@pytest.mark.parametrize("name", ["y0", "v0", "target", "t_start"])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, np.array([0.0, 1.0]), None])
def test_bad_plan_arguments(name: str, bad: object) -> None:
    kw: dict[str, object] = {"y0": 0.0, "v0": 0.0, "target": 0.001, "t_start": 0.0}
    kw[name] = bad
    with pytest.raises(InputError, match=rf"{name} = .*finite real scalar"):
        plan_move(COARSE, **kw)  # type: ignore[arg-type]


def test_bad_runtime_inputs() -> None:
    gen = make_gen()
    seg = gen.segments[0]
    for bad in (math.nan, math.inf, np.array([0.1, 0.2]), "0.1", None):
        with pytest.raises(InputError, match="t"):
            gen.sample(bad)  # type: ignore[arg-type]
    for bad_arr in ([0.0, math.nan], np.array([1j]), ["a"], np.array([True])):
        with pytest.raises(InputError, match="t"):
            gen.sample_array(bad_arr)
        with pytest.raises(InputError, match="t"):
            seg.sample(bad_arr)
    with pytest.raises(InputError, match="target_m"):
        gen.queue_target(math.nan)
    with pytest.raises(InputError, match="dwell_s"):
        gen.queue_target(0.001, dwell_s=-1.0)
    with pytest.raises(InputError, match="distance_m"):
        final_time(COARSE, math.nan)
    with pytest.raises(ConfigurationError, match="config"):
        ReferenceGenerator(COARSE, {"alpha": 0.9})  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="t0"):
        ReferenceGenerator(COARSE, TrajectoryConfig(), t0=math.nan)
    # every one of these is a package error (a ValueError)
    assert issubclass(InputError, DualStageError) and issubclass(DualStageError, ValueError)
    # integer and numpy scalars are fine
    assert gen.sample(0).position == 0.0
    assert gen.sample(np.float64(1.0)).position == XF


# ---------------------------------------------------------------------------------------------
# period-average acceleration (average_period_s)


def _velocity_forward(gen: ReferenceGenerator, t: np.ndarray) -> np.ndarray:
    """Velocity of the generator's single rest-to-rest move, propagated forward from rest with
    the test-side exact arc (no use of the module's backward second arc)."""
    (seg,) = gen.segments
    a, b = COARSE.a, COARSE.b
    c1, c2 = b * seg.u_first, b * seg.u_second
    tau1 = np.clip(t - seg.t_start, 0.0, seg.t_switch - seg.t_start)
    _, v1 = arc_exact(a, c1, 0.0, 0.0, tau1)
    _, vs = arc_exact(a, c1, 0.0, 0.0, seg.t_switch - seg.t_start)
    _, v2 = arc_exact(a, c2, 0.0, vs, np.clip(t - seg.t_switch, 0.0, None))
    return np.where(t < seg.t_switch, v1, np.where(t < seg.t_final, v2, 0.0))


@pytest.mark.parametrize("period", [1e-3, 2e-4, 333333e-9])
def test_period_average_acceleration_is_velocity_difference(period: float) -> None:
    """``average_period_s = T``: the acceleration is ``(v(t + T) - v(t)) / T`` with ``v`` from an
    independent forward propagation, and equals the numerical mean of the instantaneous
    acceleration over ``[t, t + T]`` (also for periods straddling the start, switch and end);
    position and velocity are unchanged; scalar and array paths agree."""
    inst = ReferenceGenerator(COARSE, TrajectoryConfig())
    avg = ReferenceGenerator(COARSE, TrajectoryConfig(), average_period_s=period)
    (seg,) = avg.segments
    t = np.concatenate(
        [
            np.arange(-3, round(avg.end_time / period) + 3) * period,
            [seg.t_switch - 0.5 * period, seg.t_final - 0.3 * period, -0.7 * period],
        ]
    )
    v_ind = _velocity_forward(avg, t)
    v_next = _velocity_forward(avg, t + period)
    expect = (v_next - v_ind) / period
    got = np.array([avg.sample(float(x)).acceleration for x in t])
    # 1e-12 m/s of velocity rounding becomes 1e-12 / T of acceleration
    assert_allclose(got, expect, rtol=0.0, atol=1e-12 / period)
    assert np.max(np.abs(got)) > 0.8 * 0.9 * COARSE.b  # not trivially zero
    # mean of the instantaneous acceleration over the period (fine midpoint rule)
    n = 4000
    frac = (np.arange(n) + 0.5) / n
    for x in [*t[:: max(1, len(t) // 40)].tolist(), seg.t_switch - 0.5 * period]:
        mean = float(np.mean(inst.sample_array(x + frac * period)[2]))
        assert abs(avg.sample(x).acceleration - mean) < 2e-3 * COARSE.b, x
    p_i, v_i, _ = inst.sample_array(t)
    p_a, v_a, a_a = avg.sample_array(t)
    assert np.array_equal(p_i, p_a) and np.array_equal(v_i, v_a)
    assert_allclose(a_a, got, rtol=0.0, atol=1e-12 / period)


def test_period_average_equals_instantaneous_away_from_the_switch() -> None:
    """Inside one arc the average over ``[t, t + T]`` is the instantaneous acceleration at the
    mid-period (to O(a^2 T^2)) and at ``t`` to within ``a T`` relative; only the periods that
    contain the start, the switch or the end differ by more (there by up to the full jump)."""
    period = 1e-3
    inst = ReferenceGenerator(COARSE, TrajectoryConfig())
    avg = ReferenceGenerator(COARSE, TrajectoryConfig(), average_period_s=period)
    (seg,) = avg.segments
    t = np.arange(0, round(avg.end_time / period) + 5) * period
    a_avg = avg.sample_array(t)[2]
    a_now = inst.sample_array(t)[2]
    a_mid = inst.sample_array(t + 0.5 * period)[2]
    events = (seg.t_start, seg.t_switch, seg.t_final)
    away = np.array([not any(x - 1e-12 < e < x + period + 1e-12 for e in events) for x in t])
    assert away.sum() > 30 and (~away).sum() >= 2
    assert_allclose(a_avg[away], a_mid[away], rtol=1e-6, atol=1e-9)
    assert np.all(np.abs(a_avg[away] - a_now[away]) <= COARSE.a * period * np.abs(a_now[away]))
    # the period holding the switch: in between the two arcs' values, far from both samples
    k = int(np.searchsorted(t, seg.t_switch)) - 1
    assert min(a_now[k], a_now[k + 1]) < a_avg[k] < max(a_now[k], a_now[k + 1])
    assert abs(a_avg[k] - a_now[k]) > 0.1 * COARSE.b
    # default: instantaneous, the samples of the generator without the option
    assert np.array_equal(ReferenceGenerator(COARSE, TrajectoryConfig()).sample_array(t)[2], a_now)


def test_period_average_after_replan_restart_and_before_start() -> None:
    """The average follows the timeline: a move starting inside the period, a re-plan
    (set_goal) and a measured restart (restart_from) give ``(v(t + T) - v(t)) / T`` of the
    generator's own velocity."""
    period = 1e-3
    gen = ReferenceGenerator(
        COARSE,
        TrajectoryConfig(targets_m=(0.004, 0.001), dwell_s=0.0105),
        t0=0.0004,
        average_period_s=period,
    )
    assert gen.set_goal(-0.002, 0.0201).ok
    t = np.concatenate([np.linspace(-0.002, gen.end_time + 0.002, 301), [0.0194, 0.0201]])
    v_now = np.array([gen.sample(float(x)).velocity for x in t])
    v_next = np.array([gen.sample(float(x) + period).velocity for x in t])
    got = np.array([gen.sample(float(x)).acceleration for x in t])
    assert_allclose(got, (v_next - v_now) / period, rtol=0.0, atol=1e-15)
    assert gen.sample(-0.0001).acceleration > 0.0  # the move starts within the period
    assert_allclose(gen.sample_array(t)[2], got, rtol=0.0, atol=1e-9)
    gen.restart_from(0.003, 0.02, 0.05)
    t2 = np.linspace(0.049, gen.end_time + 0.001, 101)
    v_now = np.array([gen.sample(float(x)).velocity for x in t2])
    v_next = np.array([gen.sample(float(x) + period).velocity for x in t2])
    got = np.array([gen.sample(float(x)).acceleration for x in t2])
    assert_allclose(got, (v_next - v_now) / period, rtol=0.0, atol=1e-15)
    assert_allclose(gen.sample_array(t2)[2], got, rtol=0.0, atol=1e-9)


@pytest.mark.parametrize("bad", [-1e-3, math.nan, math.inf, "1e-3", True, None])
def test_bad_average_period(bad: object) -> None:
    with pytest.raises(ConfigurationError, match="average_period_s"):
        ReferenceGenerator(COARSE, TrajectoryConfig(), average_period_s=bad)  # type: ignore[arg-type]


def test_period_average_feedforward_in_simulate_at_1khz(monkeypatch: pytest.MonkeyPatch) -> None:
    """Closed loop (``simulate``, package-like configuration at 1 kHz, perturbed plant): the
    period-average acceleration the simulator now feeds forward against the instantaneous one
    (the same simulate() with the generator forced to ``average_period_s = 0``). The switch
    inside a period made the stiff end-point loop correct with saturated inputs (~25 um, ~15 %
    saturated); the average removes that."""
    import dataclasses

    import dualstage_ros.core.simulate as sim
    from dualstage_ros.core.metrics import compute_metrics
    from dualstage_ros.core.spec import replace_flat

    base = sim.SimConfig()
    cfg = dataclasses.replace(
        base,
        control_rate_hz=1000.0,
        controller=replace_flat(base.controller, {"observer.q_cutoff_hz": 300.0}),
    )
    run_avg = sim.simulate(cfg)
    dt = cfg.dt
    assert_allclose(run_avg.ar[:-1], np.diff(run_avg.vr) / dt, rtol=0.0, atol=1e-9)

    class Instantaneous(ReferenceGenerator):
        def __init__(self, *args: Any, **kw: Any) -> None:
            kw["average_period_s"] = 0.0
            super().__init__(*args, **kw)

    monkeypatch.setattr(sim, "ReferenceGenerator", Instantaneous)
    run_inst = sim.simulate(cfg)
    m_avg = compute_metrics(run_avg, cfg.settle_tolerance_m)
    m_inst = compute_metrics(run_inst, cfg.settle_tolerance_m)
    e_avg, e_inst = m_avg.max_abs_error_m, m_inst.max_abs_error_m
    s_avg, s_inst = m_avg.saturation_fraction, m_inst.saturation_fraction
    assert e_inst > 15e-6 and s_inst > 0.08  # the problem is there without the average
    assert e_avg < 0.25 * e_inst and e_avg < 6e-6
    assert s_avg <= 0.2 * s_inst and s_avg < 0.01


def test_restart_from_with_hold_stops_at_the_measured_position() -> None:
    """After a safe stop the reference holds the measured end point: a reset never starts a
    motion. From a measured speed the hold brakes time-optimally and returns to the point."""
    gen = ReferenceGenerator(COARSE, TrajectoryConfig(targets_m=(0.005,)))
    gen.restart_from(0.002, 0.0, 0.01, hold=True)
    assert gen.final_target == 0.002
    assert gen.sample(0.01).position == 0.002
    assert gen.sample(1.0) == RefSample(0.002, 0.0, 0.0)
    gen.restart_from(0.003, 0.01, 0.02, hold=True)  # still moving when measured
    assert gen.final_target == 0.003
    assert gen.sample(0.02).position == 0.003 and gen.sample(0.02).velocity == 0.01
    end = gen.sample(gen.end_time + 1e-3)
    assert_allclose([end.position, end.velocity], [0.003, 0.0], rtol=0.0, atol=1e-12)
    gen.restart_from(0.004, 0.0, 0.5)  # without hold: on to the final target
    assert gen.final_target == 0.003
