"""Metrics on synthetic signals with known answers (no simulator involved)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from dualstage_ros.core.errors import InputError
from dualstage_ros.core.metrics import RunData, compute_metrics, detect_move
from dualstage_ros.core.model import StageModel

A, B = 2.146, 10.93


def _bang_bang(t: np.ndarray, xf: float, alpha: float) -> tuple[np.ndarray, ...]:
    """Rest-to-rest bang-bang of y'' + a y' = b u, |u| = alpha, closed form (ERRATA eq 8, 12)."""
    b = B * alpha
    ts = -math.log(1.0 - math.sqrt(1.0 - math.exp(-(A * A / b) * xf))) / A
    tf = 2.0 * ts - A * xf / b
    pos = np.empty_like(t)
    vel = np.empty_like(t)
    acc = np.empty_like(t)
    x_s = (b / A) * ts + (b / A**2) * (math.exp(-A * ts) - 1.0)
    v_s = (b / A) * (1.0 - math.exp(-A * ts))
    for i, ti in enumerate(t):
        if ti <= 0.0:
            pos[i], vel[i], acc[i] = 0.0, 0.0, 0.0
        elif ti <= ts:
            pos[i] = (b / A) * ti + (b / A**2) * (math.exp(-A * ti) - 1.0)
            vel[i] = (b / A) * (1.0 - math.exp(-A * ti))
            acc[i] = b - A * vel[i]
        elif ti < tf:
            tau = ti - ts
            ex = math.exp(-A * tau)
            pos[i] = x_s - (b / A) * tau + (1.0 / A) * (v_s + b / A) * (1.0 - ex)
            vel[i] = v_s * ex - (b / A) * (1.0 - ex)
            acc[i] = -b - A * vel[i]
        else:
            pos[i], vel[i], acc[i] = xf, 0.0, 0.0
    return pos, vel, acc, np.array([ts, tf])


def _run(t: np.ndarray, e: np.ndarray, yr=None, vr=None, ar=None, u=None, info=None) -> RunData:
    n = t.size
    yr = np.zeros(n) if yr is None else yr
    return RunData(
        t=t,
        y1=yr + e,
        y2=np.zeros(n),
        yr=yr,
        vr=np.zeros(n) if vr is None else vr,
        ar=np.zeros(n) if ar is None else ar,
        u=np.zeros((n, 2)) if u is None else u,
        info={} if info is None else info,
    )


@pytest.mark.parametrize("alpha", [1.0, 0.8])
def test_detect_move_recovers_closed_form_times_from_irregular_samples(alpha: float) -> None:
    rng = np.random.default_rng(3)
    h = 1e-3
    # realtime-like jitter: +-30 % of the period, first sample before the move starts
    t = -0.0004 + np.cumsum(h * (1.0 + 0.3 * rng.uniform(-1.0, 1.0, 120)))
    pos, vel, acc, (ts, tf) = _bang_bang(t, 0.005, alpha)
    run = _run(t, np.zeros(t.size), yr=pos, vr=vel, ar=acc)
    mv = detect_move(run, StageModel(A, B))
    assert mv.moves == 1
    assert abs(mv.t_start_s - 0.0) < 2e-6
    assert abs(mv.t_switch_s - ts) < 2e-5
    assert abs(mv.t_final_s - tf) < 2e-5
    assert abs(mv.alpha - alpha) < 1e-3
    # the sample-grid answer would be off by up to a whole period: refinement matters
    m = compute_metrics(run)
    assert abs(m.move_time_s - tf) < 3e-5
    assert math.isnan(m.alpha)  # no model given, nothing in info


def test_info_overrides_detection() -> None:
    t = np.arange(100) * 1e-3
    run = _run(t, np.zeros(100), info={"t_start_s": 0.01, "t_switch_s": 0.02, "t_final_s": 0.03})
    m = compute_metrics(run)
    assert (m.t_start_s, m.t_switch_s, m.t_final_s, m.move_time_s) == (
        0.01,
        0.02,
        0.03,
        0.03 - 0.01,
    )


def test_settle_time_of_an_exponential_decay() -> None:
    h, tf, tau = 1e-4, 0.05, 0.004
    t = np.arange(2000) * h
    e = np.where(t < tf, 2e-4, 1e-4 * np.exp(-(t - tf) / tau))
    m = compute_metrics(_run(t, e, info={"t_start_s": 0.0, "t_switch_s": 0.0, "t_final_s": tf}))
    expected = tau * math.log(1e-4 / 1e-6)  # |e| = 1 um
    assert m.settled
    assert expected <= m.settle_time_s <= expected + h + 1e-12
    # a looser tolerance settles sooner, by the known amount
    m10 = compute_metrics(_run(t, e, info={"t_final_s": tf}), settle_tolerance_m=1e-5)
    assert abs((m.settle_time_s - m10.settle_time_s) - tau * math.log(10.0)) < 2 * h
    assert m.max_abs_error_m == pytest.approx(2e-4)
    assert m.max_abs_error_after_m == pytest.approx(1e-4 * math.exp(-h / tau), rel=1e-9)
    assert m.final_abs_error_m == pytest.approx(1e-4 * math.exp(-(t[-1] - tf) / tau))


def test_settle_time_zero_inside_and_nan_when_never_settled() -> None:
    t = np.arange(50) * 1e-3
    inside = compute_metrics(_run(t, np.full(50, 5e-7), info={"t_final_s": 0.01}))
    assert inside.settled and inside.settle_time_s == 0.0
    never = compute_metrics(_run(t, np.full(50, 5e-6), info={"t_final_s": 0.01}))
    assert not never.settled and math.isnan(never.settle_time_s)
    d = never.to_dict()
    assert d["settle_time_s"] is None
    json.loads(json.dumps(d, allow_nan=False))  # strict JSON


def test_rms_max_and_windows_of_a_sine() -> None:
    h = 1e-4
    t = np.arange(10000) * h  # 1 s, 10 whole periods of 10 Hz
    amp = 3e-6
    e = amp * np.sin(2 * math.pi * 10.0 * t)
    m = compute_metrics(_run(t, e, info={"t_start_s": 0.0, "t_switch_s": 0.25, "t_final_s": 0.5}))
    assert m.rms_error_m == pytest.approx(amp / math.sqrt(2.0), rel=1e-6)
    assert m.rms_error_during_m == pytest.approx(amp / math.sqrt(2.0), rel=1e-3)
    assert m.rms_error_after_m == pytest.approx(amp / math.sqrt(2.0), rel=1e-3)
    assert m.max_abs_error_m == pytest.approx(amp, rel=1e-6)
    assert m.samples == 10000


def test_saturation_effort_and_fine_stroke() -> None:
    n, h = 1000, 1e-3
    t = np.arange(n) * h
    u = np.full((n, 2), 0.5)
    u[:100, 0] = 1.0  # coarse saturated 10 % of samples
    u[50:250, 1] = -1.0  # fine saturated 20 %, overlapping 50 samples
    y2 = 1e-5 * np.sin(np.linspace(0.0, math.pi, n))
    run = RunData(t, -y2, y2, np.zeros(n), np.zeros(n), np.zeros(n), u, info={"t_final_s": 0.0})
    m = compute_metrics(run)
    assert m.saturation_fraction_coarse == pytest.approx(0.1)
    assert m.saturation_fraction_fine == pytest.approx(0.2)
    assert m.saturation_fraction == pytest.approx(0.25)
    expected = h * (100 * 1.0 + 900 * 0.25) + h * (200 * 1.0 + 800 * 0.25)
    assert m.control_effort == pytest.approx(expected)
    assert m.rms_u1 == pytest.approx(math.sqrt((100 + 900 * 0.25) / 1000))
    assert m.max_abs_fine_m == pytest.approx(1e-5, rel=1e-5)
    assert m.max_abs_error_m == 0.0  # y1 + y2 - yr = 0


def test_step_reference_is_detected_as_a_jump() -> None:
    t = np.arange(100) * 1e-3
    yr = np.where(t >= 0.02, 1e-3, 0.0)
    mv = detect_move(_run(t, np.zeros(100), yr=yr))
    assert mv.t_start_s == pytest.approx(0.02) and mv.t_final_s == pytest.approx(0.02)
    assert mv.moves == 1
    still = detect_move(_run(t, np.zeros(100)))
    assert still.moves == 0 and still.t_final_s == 0.0


def test_to_dict_has_the_contract_keys() -> None:
    t = np.arange(10) * 1e-3
    d = compute_metrics(_run(t, np.zeros(10), info={"t_final_s": 0.0, "alpha": 0.9})).to_dict()
    for key in (
        "t_switch_s",
        "t_final_s",
        "alpha",
        "move_time_s",
        "settle_time_s",
        "max_abs_error_m",
        "rms_error_m",
        "max_abs_error_after_m",
        "rms_error_after_m",
        "final_abs_error_m",
        "max_abs_fine_m",
        "saturation_fraction",
        "control_effort",
        "samples",
    ):
        assert key in d, key
    assert d["alpha"] == 0.9


def test_bad_run_data_and_tolerance_are_refused_naming_the_quantity() -> None:
    t = np.arange(5) * 1e-3
    with pytest.raises(InputError, match=r"RunData\.u"):
        RunData(t, t, t, t, t, t, np.zeros((5, 3)))
    with pytest.raises(InputError, match=r"RunData\.y2"):
        RunData(t, t, t[:4], t, t, t, np.zeros((5, 2)))
    with pytest.raises(InputError, match="increasing"):
        RunData(t[::-1], t, t, t, t, t, np.zeros((5, 2)))
    with pytest.raises(InputError, match="internals"):
        RunData(
            t, t, t, t, t, t, np.zeros((5, 2)), internals=np.zeros((5, 2)), internal_labels=("e",)
        )
    with pytest.raises(InputError, match="settle_tolerance_m"):
        compute_metrics(_run(t, np.zeros(5)), settle_tolerance_m=0.0)


def test_detect_move_on_a_replanned_queue_from_the_real_generator() -> None:
    """A goal mid-move and a queued second move with dwell: start of the first move, its switch,
    and the end of the last move are found from the samples (as in a bag of a ROS run)."""
    from dualstage_ros.core.trajectory import ReferenceGenerator, TrajectoryConfig

    model = StageModel(A, B)
    gen = ReferenceGenerator(model, TrajectoryConfig(alpha=0.9, targets_m=(0.005,)))
    assert gen.set_goal(0.002, 0.01).ok  # re-plan during the acceleration of the 5 mm move
    gen.queue_target(-0.001, dwell_s=0.02)
    t = np.arange(0, gen.end_time + 0.05, 5e-4)
    pos, vel, acc = gen.sample_array(t)
    mv = detect_move(_run(t, np.zeros(t.size), yr=pos, vr=vel, ar=acc), model)
    first = gen.segments[0]
    assert abs(mv.t_start_s - first.t_start) < 1e-9
    assert abs(mv.t_final_s - gen.end_time) < 2e-6
    # the first switch is that of the re-planned move (the velocity peak), not of the 5 mm plan
    replanned = next(s for s in gen.segments if s.target == 0.002)
    assert abs(mv.t_switch_s - replanned.t_switch) < 2e-6
    assert mv.moves == 2  # the dwell separates two moves
    assert mv.alpha == pytest.approx(0.9, rel=1e-9)


@pytest.mark.parametrize("offset", [0.0, 0.13, 0.5, 0.77, 0.999])
def test_detect_move_with_period_average_acceleration(offset: float) -> None:
    """The reference of the simulator and the nodes carries the period-average acceleration
    ``(v_{k+1} - v_k) / h`` (``average_period_s``): the periods holding the start, the switch and
    the end blend two phases, yet the detector still finds the times to well below a period
    (without the blend handling the switch and the end fall on the sample grid)."""
    from dualstage_ros.core.trajectory import ReferenceGenerator, TrajectoryConfig

    model = StageModel(A, B)
    h = 1e-3
    t_move = (3.0 + offset) * h  # the move starts inside the 4th period
    cfg = TrajectoryConfig(alpha=0.9, targets_m=(0.005,))
    gen = ReferenceGenerator(model, cfg, t0=t_move, average_period_s=h)
    t = np.arange(120) * h
    pos, vel, acc = gen.sample_array(t)
    np.testing.assert_allclose(acc[:-1], np.diff(vel) / h, rtol=0.0, atol=1e-9)
    mv = detect_move(_run(t, np.zeros(t.size), yr=pos, vr=vel, ar=acc), model)
    (seg,) = gen.segments
    assert mv.moves == 1
    assert abs(mv.t_start_s - seg.t_start) < 0.01 * h
    assert abs(mv.t_switch_s - seg.t_switch) < 0.02 * h
    assert abs(mv.t_final_s - seg.t_final) < 0.02 * h
    assert mv.alpha == pytest.approx(0.9, rel=1e-3)


def test_detect_move_period_average_on_a_replanned_queue() -> None:
    """The re-planned queue of the test above, with the period-average acceleration."""
    from dualstage_ros.core.trajectory import ReferenceGenerator, TrajectoryConfig

    model = StageModel(A, B)
    h = 5e-4
    cfg = TrajectoryConfig(alpha=0.9, targets_m=(0.005,))
    gen = ReferenceGenerator(model, cfg, average_period_s=h)
    assert gen.set_goal(0.002, 0.01).ok
    gen.queue_target(-0.001, dwell_s=0.02)
    t = np.arange(0, gen.end_time + 0.05, h)
    pos, vel, acc = gen.sample_array(t)
    mv = detect_move(_run(t, np.zeros(t.size), yr=pos, vr=vel, ar=acc), model)
    assert abs(mv.t_start_s - gen.segments[0].t_start) < 1e-9
    assert abs(mv.t_final_s - gen.end_time) < 0.02 * h
    replanned = next(s for s in gen.segments if s.target == 0.002)
    assert abs(mv.t_switch_s - replanned.t_switch) < 0.02 * h
    assert mv.moves == 2
    assert mv.alpha == pytest.approx(0.9, rel=1e-6)


def test_loop_timing_counts_misses_overruns_and_latency() -> None:
    from dualstage_ros.core.metrics import loop_timing, loop_timing_metrics

    period = 1_000_000
    stamps = np.array([0, 1, 2, 4, 5, 6], dtype=np.int64) * period  # one skipped period
    sent = stamps + 100_000
    ans = sent + np.array([200_000, 300_000, 5 * period // 2, 400_000, -1 - sent[4], 5 * period])
    ans[4] = -1  # sample 4 never answered
    lt = loop_timing(stamps, sent, ans, period)
    # tick 3 (sample 2 answered after sample 3 was sent) and tick 5 (sample 4 unanswered)
    assert lt.ticks == 5 and lt.deadline_misses == 2 and lt.overruns == 1
    assert lt.deadline_miss_fraction == pytest.approx(0.4)
    lat = np.array([0.2, 0.3, 2.5, 0.4])  # the last sample (5 ms) is judged by no tick
    assert lt.latency_max_ms == pytest.approx(2.5)
    assert lt.latency_p50_ms == pytest.approx(float(np.percentile(lat, 50)))
    d = loop_timing_metrics({k: float(v) for k, v in lt.to_dict().items()})
    assert d["deadline_misses"] == 2 and isinstance(d["overruns"], int)
    assert loop_timing_metrics({})["latency_p99_ms"] is None
    with pytest.raises(InputError, match="publish times"):
        loop_timing(stamps, sent[:3], ans, period)


@pytest.mark.parametrize("average", [True, False])
@pytest.mark.parametrize("offset", [0.0, 0.3, 0.999])
@pytest.mark.parametrize("missing", [0, 1, 2])
def test_move_start_is_exact_when_the_first_samples_are_missing(
    average: bool, offset: float, missing: int
) -> None:
    """A realtime run's bag may lack the samples right after the start (a late tick integrates
    several periods and publishes one): the start is extrapolated back from the first moving
    sample along the mass-damper arc, exactly (the constant-acceleration ``v / a`` missed it by
    ``a h^2`` = 8.6 us at 500 Hz: a CI run reported ``t_start_s = -8.6e-06``)."""
    from dualstage_ros.core.trajectory import ReferenceGenerator, TrajectoryConfig

    h = 2e-3  # 500 Hz
    t_move = (5.0 + offset) * h
    cfg = TrajectoryConfig(alpha=0.9, targets_m=(0.005,))
    gen = ReferenceGenerator(
        StageModel(A, B), cfg, t0=t_move, average_period_s=h if average else 0.0
    )
    t = np.arange(60) * h
    keep = np.ones(t.size, dtype=bool)
    first = int(np.ceil(t_move / h - 1e-12))  # the first sample at or after the start
    keep[first : first + missing] = False
    t = t[keep]
    pos, vel, acc = gen.sample_array(t)
    mv = detect_move(_run(t, np.zeros(t.size), yr=pos, vr=vel, ar=acc))
    assert abs(mv.t_start_s - t_move) < 1e-12, mv.t_start_s - t_move
