"""Unit tests of dualstage_ros.core.safety (pure, no rclpy)."""

from __future__ import annotations

import itertools
import math

import pytest

from dualstage_ros.core.errors import ConfigurationError, DualStageError
from dualstage_ros.core.safety import (
    JOINT_NAMES,
    CommandCheck,
    EStopLatch,
    MeasurementCheck,
    SafetyConfig,
    SampleCounter,
    Watchdog,
    check_command,
    check_measurement,
    clip_into_stop,
)
from dualstage_ros.core.spec import flat_specs

NAN = math.nan
INF = math.inf


@pytest.mark.parametrize(
    ("data", "expected"),
    [
        ([0.0, 0.0], CommandCheck.OK),
        ([1.0, -1.0], CommandCheck.OK),
        ((0.3, -0.7), CommandCheck.OK),
        ([], CommandCheck.WRONG_LENGTH),
        ([0.1], CommandCheck.WRONG_LENGTH),
        ([0.1, 0.2, 0.3], CommandCheck.WRONG_LENGTH),
        ([NAN], CommandCheck.WRONG_LENGTH),
        ([NAN, 0.0], CommandCheck.NOT_FINITE),
        ([0.0, INF], CommandCheck.NOT_FINITE),
        ([-INF, 2.0], CommandCheck.NOT_FINITE),
        ([1.0000001, 0.0], CommandCheck.OUT_OF_RANGE),
        ([0.0, -1.5], CommandCheck.OUT_OF_RANGE),
    ],
)
def test_check_command(data: list[float], expected: CommandCheck) -> None:
    assert check_command(data) is expected


def test_check_command_custom_limit() -> None:
    assert check_command([0.5, 0.5], limit=0.5) is CommandCheck.OK
    assert check_command([0.51, 0.0], limit=0.5) is CommandCheck.OUT_OF_RANGE
    assert check_command([0.0, -0.51], limit=0.5) is CommandCheck.OUT_OF_RANGE


def _meas(
    names: tuple[str, ...] = JOINT_NAMES,
    pos: tuple[float, ...] = (0.001, -0.0002),
    vel: tuple[float, ...] = (),
    stamp: int = 2_000_000,
    last: int | None = 1_000_000,
) -> MeasurementCheck:
    return check_measurement(list(names), list(pos), list(vel), stamp, last)


def test_check_measurement_accepts_contract_samples() -> None:
    assert _meas() is MeasurementCheck.OK
    assert _meas(vel=(0.1, -0.2)) is MeasurementCheck.OK
    assert _meas(last=None, stamp=0) is MeasurementCheck.OK


@pytest.mark.parametrize(
    ("kwargs", "expected"),
    [
        ({"names": ("fine", "coarse")}, MeasurementCheck.WRONG_NAMES),
        ({"names": ("coarse",)}, MeasurementCheck.WRONG_NAMES),
        ({"names": ("coarse", "fine", "x")}, MeasurementCheck.WRONG_NAMES),
        ({"names": ()}, MeasurementCheck.WRONG_NAMES),
        ({"pos": (0.0,)}, MeasurementCheck.WRONG_LENGTH),
        ({"pos": (0.0, 0.0, 0.0)}, MeasurementCheck.WRONG_LENGTH),
        ({"vel": (0.0,)}, MeasurementCheck.WRONG_LENGTH),
        ({"pos": (NAN, 0.0)}, MeasurementCheck.NOT_FINITE),
        ({"pos": (0.0, -INF)}, MeasurementCheck.NOT_FINITE),
        ({"vel": (0.0, NAN)}, MeasurementCheck.NOT_FINITE),
        ({"stamp": 1_000_000}, MeasurementCheck.NON_MONOTONIC_STAMP),
        ({"stamp": 999_999}, MeasurementCheck.NON_MONOTONIC_STAMP),
    ],
)
def test_check_measurement_refuses_garbage(
    kwargs: dict[str, object], expected: MeasurementCheck
) -> None:
    assert _meas(**kwargs) is expected  # type: ignore[arg-type]


def test_watchdog_expires_after_timeout_periods() -> None:
    period = 1_000_000  # 1 kHz
    wd = Watchdog(3, period)
    assert wd.expired(0)  # never fed: hold zero, but no trip
    assert wd.trips == 0 and not wd.armed
    wd.feed(10 * period)
    assert wd.armed and wd.last_feed_ns == 10 * period
    assert not wd.expired(10 * period)
    assert not wd.expired(13 * period)  # exactly 3 periods: still fresh
    assert wd.expired(13 * period + 1)
    assert wd.trips == 1
    assert wd.expired(20 * period)  # still the same trip
    assert wd.trips == 1
    wd.feed(21 * period)
    assert not wd.expired(22 * period)
    assert wd.expired(30 * period)
    assert wd.trips == 2
    wd.disarm()
    assert wd.expired(30 * period) and wd.trips == 2 and not wd.armed


def test_watchdog_simulated_tick_sequence() -> None:
    """A consumer ticking every period stops at the 4th tick without input (timeout 3)."""
    period = 2_000_000
    wd = Watchdog(3, period)
    wd.feed(0)
    first_expired = next(k for k in range(1, 20) if wd.expired(k * period))
    assert first_expired == 4


@pytest.mark.parametrize(("periods", "period_ns"), [(0, 1000), (-1, 1000), (3, 0), (3, -5)])
def test_watchdog_refuses_bad_arguments(periods: int, period_ns: int) -> None:
    with pytest.raises(ConfigurationError, match="watchdog"):
        Watchdog(periods, period_ns)


def test_watchdog_refuses_non_integers() -> None:
    with pytest.raises(DualStageError, match="timeout_periods"):
        Watchdog(2.5, 1000)  # type: ignore[arg-type]
    with pytest.raises(DualStageError, match="period_ns"):
        Watchdog(3, 1e6)  # type: ignore[arg-type]


def test_estop_latch_latches_until_reset() -> None:
    latch = EStopLatch()
    assert not latch.active and latch.reason == ""
    assert latch.trip("operator")
    assert latch.active and latch.reason == "operator"
    assert not latch.trip("second")  # already latched: first reason kept
    assert latch.reason == "operator" and latch.count == 1
    assert latch.reset()
    assert not latch.active and latch.reason == ""
    assert not latch.reset()
    assert latch.trip("")
    assert latch.reason == "emergency stop" and latch.count == 2


def test_sample_counter_counts_losses_and_reordering() -> None:
    period = 1_000_000
    c = SampleCounter(period)
    assert c.update(0) == 0
    assert c.update(period) == 0
    assert c.update(4 * period) == 2  # samples 2 and 3 lost
    assert c.update(5 * period + period // 3) == 0  # jitter below half a period
    assert c.update(3 * period) == 0  # late sample: out of order, not counted as received
    assert c.update(7 * period) == 1
    assert (c.received, c.lost, c.out_of_order) == (5, 3, 1)
    assert c.loss_fraction == pytest.approx(3 / 8)
    with pytest.raises(ConfigurationError, match="period_ns"):
        SampleCounter(0)


def test_sample_counter_is_not_fooled_by_jitter() -> None:
    """Late samples followed by early ones (grid jitter below half a period) lose nothing; a
    real gap in a jittery stream is still counted exactly."""
    period = 1_000_000
    c = SampleCounter(period)
    jitter = [0, 450_000, -400_000, 300_000, 0, 420_000, -450_000, 100_000]
    for k in range(80):
        if 40 <= k < 43:
            continue  # three samples missing
        c.update(k * period + jitter[k % len(jitter)])
    assert (c.lost, c.received, c.out_of_order) == (3, 77, 0)


def test_clip_into_stop() -> None:
    stroke = 1e-3
    # away from the stops: unchanged
    assert clip_into_stop(0.7, 0.5e-3, stroke) == 0.7
    # at the + stop: pushing further (+) is removed, pulling back (-) kept
    assert clip_into_stop(0.7, 1e-3, stroke) == 0.0
    assert clip_into_stop(-0.7, 1e-3, stroke) == -0.7
    # at the - stop, symmetric
    assert clip_into_stop(-0.2, -1e-3, stroke) == 0.0
    assert clip_into_stop(0.2, -1e-3, stroke) == 0.2
    # within the margin counts as at the stop
    assert clip_into_stop(0.3, 0.99e-3, stroke, margin_m=0.02e-3) == 0.0
    assert clip_into_stop(0.3, 0.97e-3, stroke, margin_m=0.02e-3) == 0.3
    with pytest.raises(ConfigurationError, match="stroke_m"):
        clip_into_stop(0.1, 0.0, 0.0)


def test_safety_config_specs_and_validation() -> None:
    specs = flat_specs(SafetyConfig)
    assert set(specs) == {"watchdog_periods", "command_limit", "stop_margin_m"}
    assert SafetyConfig().watchdog_periods == 3
    with pytest.raises(ConfigurationError, match=r"watchdog_periods = 0: expected an integer in"):
        SafetyConfig(watchdog_periods=0)
    with pytest.raises(ConfigurationError, match=r"command_limit = 1.5"):
        SafetyConfig(command_limit=1.5)
    with pytest.raises(ConfigurationError, match=r"stop_margin_m"):
        SafetyConfig(stop_margin_m=-1.0)


def test_reference_restart_from_measured_state_is_bumpless() -> None:
    """``ReferenceGenerator.restart_from``: the resume plan of a broken loop starts exactly at
    the measured state and ends at rest at the final target (supports the trajectory node's
    bumpless re-plan after a controller restart)."""
    from dualstage_ros.core.model import StageModel
    from dualstage_ros.core.trajectory import ReferenceGenerator, TrajectoryConfig

    gen = ReferenceGenerator(StageModel(), TrajectoryConfig(targets_m=(0.02,), alpha=0.9))
    gen.restart_from(0.15, 0.05, 1.0)
    at = gen.sample(1.0)
    assert at.position == pytest.approx(0.15, abs=1e-12)
    assert at.velocity == pytest.approx(0.05, abs=1e-12)
    assert gen.final_target == 0.02
    end = gen.sample(gen.end_time + 0.01)
    assert end.position == pytest.approx(0.02, abs=1e-12) and end.velocity == 0.0
    # continuity along the resume plan (no jump anywhere)
    ts = [1.0 + k * 1e-4 for k in range(int((gen.end_time - 1.0) / 1e-4))]
    ps = [gen.sample(t).position for t in ts]
    assert max(abs(b - a) for a, b in itertools.pairwise(ps)) < 5e-4
    # before the (delayed) start: rests at the measured position
    gen.restart_from(0.1, 0.0, 2.0)
    assert gen.sample(1.99).position == 0.1 and gen.sample(1.99).velocity == 0.0
    with pytest.raises(DualStageError, match="position_m"):
        gen.restart_from(math.nan, 0.0, 3.0)
