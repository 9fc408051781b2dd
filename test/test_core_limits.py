"""Core layer: the motion safety envelope (core/limits.py) and where it is enforced offline."""

from __future__ import annotations

import dataclasses
import math
import tempfile
from pathlib import Path

import pytest
from numpy.testing import assert_allclose

from dualstage_ros.core.errors import ConfigurationError
from dualstage_ros.core.limits import (
    FollowingErrorConfig,
    FollowingErrorMonitor,
    LimitsConfig,
    LoopHealthConfig,
    LoopHealthMonitor,
    MonitorResult,
    TravelCheck,
    TravelConfig,
    TravelLimits,
    check_work,
    move_peaks,
    reference_limits,
)
from dualstage_ros.core.model import StageModel
from dualstage_ros.core.simulate import SimConfig, safety_verdict, sample_count, simulate
from dualstage_ros.core.spec import replace_flat
from dualstage_ros.core.sweep import SweepConfig, run_sweep
from dualstage_ros.core.trajectory import (
    ReferenceGenerator,
    ReplanResult,
    TrajectoryConfig,
    plan_move,
)

COARSE = StageModel(a=2.146, b=10.93)
MS = 1_000_000  # ns


# -- travel -----------------------------------------------------------------------------------


def test_travel_config_defaults_and_order() -> None:
    t = TravelConfig()
    assert (t.min_m, t.max_m) == (-0.1, 0.1)
    with pytest.raises(ConfigurationError, match="min_m < max_m"):
        TravelConfig(min_m=0.1, max_m=0.1)
    with pytest.raises(ConfigurationError, match=r"travel\.max_m"):
        TravelConfig(max_m=math.inf)


def test_travel_check_results_and_reason() -> None:
    lim = TravelLimits()
    assert lim.check(0.1) is TravelCheck.OK  # the limits themselves are inside
    assert lim.check(-0.1) is TravelCheck.OK
    assert lim.check(0.1000001) is TravelCheck.ABOVE_MAX
    assert lim.check(-1e9) is TravelCheck.BELOW_MIN
    assert lim.check(math.nan) is TravelCheck.NOT_FINITE
    text = lim.reason("goal", 1e9, TravelCheck.ABOVE_MAX)
    assert "travel.max_m = 0.1 m" in text and "1e+09" in text
    with pytest.raises(ConfigurationError, match=r"target 0.2 m above .*travel.max_m = 0.1"):
        lim.require("target", 0.2)


def test_travel_check_position_coarse_and_end_point() -> None:
    lim = TravelLimits(TravelConfig(margin_m=0.001))
    assert lim.check_position(0.05, 0.0004)[0] is TravelCheck.OK
    # within the margin: a target on the limit, the coarse stage off it by the fine stroke
    assert lim.check_position(0.1005, -0.0005)[0] is TravelCheck.OK and lim.inside(0.1005, -5e-4)
    res, which, value = lim.check_position(0.1011, -0.0004)  # coarse out, end point in
    assert (res, which) == (TravelCheck.ABOVE_MAX, "coarse position")
    assert value == 0.1011 and not lim.inside(0.1011, -0.0004)
    res, which, value = lim.check_position(0.1009, 0.0004)  # coarse in, end point out
    assert (res, which) == (TravelCheck.ABOVE_MAX, "end point")
    assert_allclose(value, 0.1013)
    res, which, _ = lim.check_position(-0.2, 0.0)
    assert res is TravelCheck.BELOW_MIN
    assert "(+- travel.margin_m = 0.001 m)" in lim.reason("measured coarse position", -0.2, res)
    assert lim.check_position(math.nan, 0.0)[0] is TravelCheck.NOT_FINITE


def test_full_travel_move_does_not_trip() -> None:
    # a move from limit to limit overshoots the limit by < 1 um (coarse); inside the margin
    cfg = SimConfig(trajectory=TrajectoryConfig(start_position_m=0.0, targets_m=(0.1, -0.1)))
    data = simulate(cfg)
    assert max(data.y1) > 0.1  # it does overshoot the target limit
    assert safety_verdict(cfg, data).trip == ""


# -- reference limits -------------------------------------------------------------------------


def test_reference_limits_are_the_bounds_of_every_move() -> None:
    lim = reference_limits(COARSE, 0.9)
    big_b = 0.9 * COARSE.b
    assert_allclose(lim.max_velocity_mps, big_b / COARSE.a)
    assert_allclose(lim.max_acceleration_mps2, 2 * big_b)
    gen = ReferenceGenerator(COARSE, TrajectoryConfig(targets_m=(0.1, -0.1)))
    for seg in gen.segments:
        t = [seg.t_start + i * 1e-4 for i in range(int((seg.t_final - seg.t_start) / 1e-4))]
        _, v, a = seg.sample(t)
        v_pk, a_pk = move_peaks(seg)
        assert max(abs(v)) <= v_pk * (1 + 1e-9) < lim.max_velocity_mps
        assert max(abs(a)) <= a_pk * (1 + 1e-9) < lim.max_acceleration_mps2
        assert_allclose(max(abs(v)), v_pk, rtol=1e-3)  # the peak is reached (at the switch)
    # a rest-to-rest move: peak acceleration alpha b + a |v_s| just after the switch
    seg = plan_move(COARSE, 0.0, 0.0, 0.005, 0.0, 0.9)
    assert_allclose(move_peaks(seg)[1], big_b + COARSE.a * abs(seg.v_switch))


# -- following error --------------------------------------------------------------------------


def test_following_error_trips_after_time_and_latches() -> None:
    mon = FollowingErrorMonitor(FollowingErrorConfig(moving_m=1e-3, rest_m=1e-4, time_s=0.0004))
    period = 200_000  # 5 kHz [ns]
    assert mon.update(0, 5e-4, True) is MonitorResult.OK
    # beyond the moving window on samples at 0.2, 0.4 ms: counting; at 0.6 ms (0.4 ms later) trip
    assert mon.update(period, 2e-3, True) is MonitorResult.BEYOND
    assert mon.update(2 * period, 2e-3, True) is MonitorResult.BEYOND
    assert mon.update(3 * period, -2.5e-3, True) is MonitorResult.TRIPPED
    assert mon.latched and mon.value_m == 2.5e-3 and mon.limit_m == 1e-3
    assert "following_error.moving_m = 0.001 m" in mon.reason and "0.0025" in mon.reason
    # latched: stays so even when the error is gone, until reset
    assert mon.update(4 * period, 0.0, True) is MonitorResult.LATCHED
    assert mon.reset() is None and not mon.latched


def test_following_error_short_excursion_does_not_trip() -> None:
    mon = FollowingErrorMonitor(FollowingErrorConfig(moving_m=1e-3, rest_m=1e-4, time_s=0.0004))
    for k in range(100):  # beyond for 2 samples out of every 3: the run restarts each time
        e = 2e-3 if k % 3 else 0.0
        assert mon.update(k * 200_000, e, True) is not MonitorResult.TRIPPED
    assert mon.trips == 0 and mon.max_abs_m == 2e-3


def test_following_error_rest_window_after_settle_time() -> None:
    cfg = FollowingErrorConfig(moving_m=1e-3, rest_m=1e-4, time_s=0.0, settle_s=0.05)
    mon = FollowingErrorMonitor(cfg)
    assert mon.update(0, 0.0, True) is MonitorResult.OK  # the reference moved at t = 0
    assert mon.update(50 * MS, 5e-4, False) is MonitorResult.OK  # within settle_s: moving window
    # after settle_s, a stage still arriving (never within rest_m yet) keeps the moving window
    assert mon.update(51 * MS, 5e-4, False) is MonitorResult.OK
    assert mon.update(52 * MS, 2e-3, False) is MonitorResult.TRIPPED  # beyond the moving one
    assert "following_error.moving_m = 0.001 m" in mon.reason
    mon.update(53 * MS, 0.0, False)
    assert mon.reset() is None
    # an overshoot passing through the rest window: not settled yet, the moving window applies
    assert mon.update(60 * MS, 5e-5, False) is MonitorResult.OK
    assert mon.update(61 * MS, 5e-4, False) is MonitorResult.OK
    # settled: within rest_m for settle_s (62 .. 112 ms); from then on the rest window applies
    for t in range(62, 113):
        assert mon.update(t * MS, 5e-5, False) is MonitorResult.OK
    assert mon.update(113 * MS, 5e-4, False) is MonitorResult.TRIPPED
    assert "following_error.rest_m = 0.0001 m" in mon.reason
    # reset refused while the error is beyond the window that applies now
    assert mon.update(114 * MS, 3e-4, False) is MonitorResult.LATCHED
    why = mon.reset()
    assert why is not None and "still beyond" in why and mon.latched
    mon.update(115 * MS, 5e-5, False)
    assert mon.reset() is None and not mon.latched
    # a new move disarms the rest window again
    mon.update(116 * MS, 0.0, True)
    assert mon.update(300 * MS, 5e-4, False) is MonitorResult.OK


def test_following_error_nan_counts_as_beyond_and_disabled_never_trips() -> None:
    mon = FollowingErrorMonitor(FollowingErrorConfig(time_s=0.0))
    assert mon.update(0, math.nan, False) is MonitorResult.TRIPPED
    off = FollowingErrorMonitor(FollowingErrorConfig(enabled=False))
    assert all(off.update(k * MS, 1.0, False) is MonitorResult.OK for k in range(10))


# -- loop health ------------------------------------------------------------------------------


def test_loop_health_trips_beyond_fraction_of_a_full_window() -> None:
    mon = LoopHealthMonitor(LoopHealthConfig(window=100, max_fraction=0.5))
    for _ in range(100):  # a full healthy window
        assert mon.update(False) is MonitorResult.OK
    for _ in range(50):  # 50 of the last 100 bad: at the fraction, not beyond
        assert mon.update(True) is MonitorResult.OK
    assert mon.update(True) is MonitorResult.TRIPPED
    assert mon.latched and "51 of the last 100 periods" in mon.reason, mon.reason
    assert "51.0% of the 100-period window" in mon.reason
    assert "loop_health.max_fraction = 0.5" in mon.reason


def test_loop_health_trips_before_the_window_fills_when_the_loop_is_that_broken() -> None:
    """A loop missing every period trips once more than max_fraction x window of them are bad
    (51 of a 100-period window), not after the whole window: the full window would trip on
    those same periods anyway."""
    mon = LoopHealthMonitor(LoopHealthConfig(window=100, max_fraction=0.5))
    for _ in range(50):  # 50 bad: not beyond 50 % of the window
        assert mon.update(True) is MonitorResult.OK
    assert mon.update(True) is MonitorResult.TRIPPED
    assert mon.latched and "51 of the last 51 periods" in mon.reason, mon.reason
    assert "51.0% of the 100-period window" in mon.reason
    assert "loop_health.max_fraction = 0.5" in mon.reason
    # the same periods after a healthy start: trips when the count, not the window, says so
    mon = LoopHealthMonitor(LoopHealthConfig(window=100, max_fraction=0.5))
    for _ in range(20):
        mon.update(False)
    results = [mon.update(True) for _ in range(51)]
    assert results[-1] is MonitorResult.TRIPPED and MonitorResult.TRIPPED not in results[:-1]


def test_loop_health_at_the_fraction_does_not_trip() -> None:
    mon = LoopHealthMonitor(LoopHealthConfig(window=100, max_fraction=0.5))
    for k in range(10_000):  # exactly every other period bad: 50 %, not beyond
        assert mon.update(k % 2 == 0) is MonitorResult.OK
    assert_allclose(mon.fraction, 0.5)
    assert mon.update(True) is MonitorResult.OK  # 50 % again (the oldest one was bad)
    assert mon.update(True) is MonitorResult.TRIPPED  # 51 %


def test_loop_health_multi_period_ticks_and_reset_needs_a_healthy_window() -> None:
    mon = LoopHealthMonitor(LoopHealthConfig(window=100, max_fraction=0.3))
    # one late tick covering 40 periods of which 39 overrun: 39 % of a full window after 60 good
    for _ in range(60):
        mon.update(False)
    assert mon.update(39, periods=40) is MonitorResult.TRIPPED
    assert mon.reset() is not None  # nothing observed since the trip
    for _ in range(99):
        mon.update(False)
    assert "99 of 100" in (mon.reset() or "")
    mon.update(False)
    assert mon.reset() is None and not mon.latched


# -- targets enter: the generator, SimConfig, simulate, sweep ----------------------------------


def test_generator_refuses_goals_outside_the_travel() -> None:
    gen = ReferenceGenerator(COARSE, TrajectoryConfig(targets_m=(0.005,)), travel=TravelLimits())
    before = (gen.segments, gen.end_time, gen.final_target)
    for goal in (1e9, -1e9, 0.1000001, -0.2):
        assert gen.set_goal(goal, 0.01) is ReplanResult.REJECTED_OUT_OF_TRAVEL
        assert not ReplanResult.REJECTED_OUT_OF_TRAVEL.ok
        assert "travel.m" in gen.last_refusal and f"{goal:.9g}" in gen.last_refusal
    assert (gen.segments, gen.end_time, gen.final_target) == before  # nothing changed
    assert gen.set_goal(0.1, 0.01) is ReplanResult.ACCEPTED  # the limit itself is inside
    with pytest.raises(ConfigurationError, match=r"targets_m\[1\] 0.5 m above"):
        ReferenceGenerator(COARSE, TrajectoryConfig(targets_m=(0.0, 0.5)), travel=TravelLimits())
    with pytest.raises(ConfigurationError, match="target_m -1 m below"):
        gen.queue_target(-1.0)


def test_simconfig_refuses_targets_outside_the_travel() -> None:
    with pytest.raises(ConfigurationError, match=r"targets_m\[0\] 1000 m above .*0.1 m"):
        SimConfig(trajectory=TrajectoryConfig(targets_m=(1e3,)))
    with pytest.raises(ConfigurationError, match="targets_m"):
        dataclasses.replace(SimConfig(), trajectory=TrajectoryConfig(targets_m=(1e9,)))
    wide = LimitsConfig(travel=TravelConfig(min_m=-2.0, max_m=2.0))
    assert SimConfig(trajectory=TrajectoryConfig(targets_m=(1.5,)), limits=wide)


def test_bounded_work_refused_before_allocation() -> None:
    assert check_work("x", 10, 10) == 10
    with pytest.raises(ConfigurationError, match=r"x = 11 samples: .*limits.max_samples = 10"):
        check_work("x", 11, 10)
    with pytest.raises(ConfigurationError, match=r"limits\.max_samples"):
        check_work("x", math.inf, 10)
    # a long run within the travel limits: refused by the sample count, nothing allocated
    cfg = SimConfig(duration_s=3600.0)  # 18e6 samples at 5 kHz
    with pytest.raises(ConfigurationError, match=r"run of 3600 s at 5000 Hz = 1.8e\+07 samples"):
        simulate(cfg)
    small = dataclasses.replace(cfg, limits=LimitsConfig(max_samples=100), duration_s=0.0)
    with pytest.raises(ConfigurationError, match=r"limits\.max_samples = 100"):
        sample_count(small, 1.0)
    with pytest.raises(ConfigurationError, match="sweep of 64 plants"):
        run_sweep(dataclasses.replace(small, limits=LimitsConfig(max_samples=10_000)))


def test_simulate_reports_reference_limits_and_no_trip_for_the_nominal_move() -> None:
    cfg = SimConfig()
    data = simulate(cfg)
    lim = reference_limits(cfg.nominal.coarse, cfg.trajectory.alpha)
    assert_allclose(data.info["ref_velocity_bound_mps"], lim.max_velocity_mps)
    assert 0.0 < data.info["ref_peak_velocity_mps"] < lim.max_velocity_mps
    verdict = safety_verdict(cfg, data)
    assert verdict.trip == "" and math.isnan(verdict.t_trip_s)
    # the nominal error is far inside the windows (docs/hardware.md: the margins)
    assert verdict.max_following_error_m < cfg.limits.following_error.rest_m / 10


def test_simulate_says_when_the_nodes_would_trip() -> None:
    # a plant with a tenth of the nominal coarse gain cannot follow an 80 mm move
    base = SimConfig(trajectory=TrajectoryConfig(targets_m=(0.08,)))
    weak = replace_flat(base.plant, {"coarse.b": base.plant.coarse.b * 0.1})
    cfg = dataclasses.replace(base, plant=weak)
    data = simulate(cfg)
    verdict = safety_verdict(cfg, data)
    assert "following error |e|" in verdict.trip and "moving_m = 0.002 m" in verdict.trip
    e = abs(data.yr - data.y1 - data.y2)
    k = round(verdict.t_trip_s / cfg.dt)
    window = cfg.limits.following_error.moving_m
    assert e[k] > window
    # the trip comes within time_s (+ one period) of the first sample beyond the window
    first = int((e > window).argmax())
    assert (k - first) * cfg.dt <= cfg.limits.following_error.time_s + cfg.dt * 1.001
    # the end-point error grows only once the fine stage is at its stop ...
    stroke = cfg.plant.fine_stroke_m
    assert abs(data.y2[:k]).max() >= stroke * (1 - 1e-9)
    # ... the coarse window trips before it gets there
    fe = replace_flat(cfg.limits, {"following_error.coarse_m": 0.8 * stroke})
    cfg2 = dataclasses.replace(cfg, limits=fe)
    v2 = safety_verdict(cfg2, data)
    assert "coarse_m = 0.0004 m" in v2.trip
    k2 = round(v2.t_trip_s / cfg.dt)
    assert abs(data.y2[: k2 + 3]).max() < stroke  # 3 periods after the trip: still off the stop
    # nominal plant: no trip with the coarse window either (lockstep |r - y1| is a few um)
    nominal = dataclasses.replace(SimConfig(), limits=fe)
    assert safety_verdict(nominal, simulate(nominal)).trip == ""
    # a start outside the travel is refused like a target
    with pytest.raises(ConfigurationError, match="start_position_m"):
        dataclasses.replace(base, trajectory=TrajectoryConfig(start_position_m=0.3))


def test_stop_input_brakes_holds_and_clips() -> None:
    from dualstage_ros.core.limits import StopConfig, stop_input

    cfg = StopConfig()
    assert stop_input(cfg, 0.0, 0.0, 0.0) == (0.0, 0.0)
    assert stop_input(cfg, 0.1, 0.0, 0.0) == (-1.0, 0.0)  # -20 * 0.1 clipped
    assert_allclose(stop_input(cfg, 0.01, 1e-4, 0.0), (-0.2, -0.1))
    assert_allclose(stop_input(cfg, 0.0, 0.0, 0.0, 1.0, 1e-4), (-0.1, 0.0))  # hold: -kp dy
    assert stop_input(StopConfig(mode="zero"), 1.0, 1e-4, 1.0) == (0.0, 0.0)
    assert stop_input(cfg, math.nan, 0.0, 0.0) == (0.0, 0.0)
    # the quick stop of the coarse model from 0.2 m/s: braked within 0.1 s, within 3 mm, and
    # held there against a constant disturbance of 0.04 (the default step) by the hold term
    a, b, dt = 2.146, 10.93, 2e-4
    y, v, hold = 0.0, 0.2, 0.0
    for k in range(5000):
        u, _ = stop_input(cfg, v, 0.0, 0.0, 1.0, y - hold)
        acc = b * (u + 0.04) - a * v
        v += acc * dt
        y += v * dt
        if k == 500:
            assert abs(v) < 1e-2  # braked (then the hold pulls back the 1.8 mm braking distance)
    assert abs(v) < 1e-6 and abs(y) < 3e-3
    assert_allclose(y, 0.04 / cfg.coarse_kp, rtol=1e-3)  # the offset of a P hold: F / kp


def test_following_error_coarse_window() -> None:
    mon = FollowingErrorMonitor(FollowingErrorConfig(coarse_m=4e-4, time_s=0.0))
    assert mon.update(0, 1e-6, True, 3.9e-4) is MonitorResult.OK
    assert mon.update(MS, 1e-6, True, -4.1e-4) is MonitorResult.TRIPPED
    assert "|r - y1| = 0.00041 m beyond following_error.coarse_m = 0.0004 m" in mon.reason
    assert "coarse" in (mon.reset() or "")
    mon.update(2 * MS, 0.0, True, 1e-5)
    assert mon.reset() is None


def test_limits_config_in_the_yaml_round_trip() -> None:
    from dualstage_ros.config import dump_yaml, load_yaml_sections, sim_config_from_dict

    cfg = dataclasses.replace(
        SimConfig(), limits=LimitsConfig(travel=TravelConfig(min_m=-0.05, max_m=0.2))
    )
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "c.yaml"
        p.write_text(dump_yaml(cfg))
        sections = load_yaml_sections(p)
        assert sections["/**"]["limits.travel.max_m"] == 0.2
        assert sim_config_from_dict(sections) == cfg
        sections["/**"]["limits.travel.max_m"] = 0.001  # below the configured target 5 mm
        with pytest.raises(ConfigurationError, match=r"targets_m\[0\] 0.005 m above"):
            sim_config_from_dict(sections)


def test_sweep_default_is_within_the_work_bound() -> None:
    cfg = SimConfig()
    n = sample_count(cfg, ReferenceGenerator(COARSE, cfg.trajectory).end_time)
    assert n * SweepConfig().size <= cfg.limits.max_samples
