"""In-process stage host (issue 8): on a late tick the simulated stage applies, period by period,
the pair of the newest command planned for that period (the horizon rule of core.timing), and a
late tick of the stage does not trip its command watchdog. The wall clock is a fake advanced by
the test (no sleeping): the late tick is deterministic."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

rclpy = pytest.importorskip("rclpy")

from conftest import rclpy_context  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from dualstage_ros.conversions import fill_command_plan, make_command  # noqa: E402
from dualstage_ros.nodes import stage_simulator as stage_mod  # noqa: E402
from dualstage_ros.nodes.stage_simulator import StageSimulator  # noqa: E402

pytestmark = pytest.mark.ros

PERIOD_NS = 1_000_000  # 1 kHz


class FakeTime:
    """``time`` for the stage module: monotonic and epoch clocks the test advances."""

    def __init__(self) -> None:
        self.mono = 10_000_000_000
        self.epoch = 1_700_000_000_000_000_000

    def monotonic_ns(self) -> int:
        return self.mono

    def time_ns(self) -> int:
        return self.epoch

    def monotonic(self) -> float:
        return self.mono * 1e-9

    def sleep(self, s: float) -> None:
        self.advance(round(s * 1e9))

    def advance(self, ns: int) -> None:
        self.mono += ns
        self.epoch += ns


@pytest.fixture
def ctx() -> Iterator[object]:
    with rclpy_context(68) as context:
        yield context


def _stage(ctx: object, monkeypatch: pytest.MonkeyPatch) -> tuple[StageSimulator, FakeTime, list]:
    fake = FakeTime()
    monkeypatch.setattr(stage_mod, "time", fake)
    params = [
        Parameter("mode", value="realtime"),
        Parameter("control_rate_hz", value=1000.0),
        Parameter("wait_for_peers", value=False),
        Parameter("autostart", value=False),
        Parameter("perturbation.enabled", value=False),
    ]
    node = StageSimulator(context=ctx, parameter_overrides=params)
    node.trigger_configure()
    node.trigger_activate()
    writes: list[tuple[float, float]] = []
    drv: Any = node.driver
    real_write = drv.write

    def spy(u1: float, u2: float) -> None:
        writes.append((u1, u2))
        real_write(u1, u2)

    drv.write = spy
    return node, fake, writes


def _command(pairs: list[float], stamp: int) -> Any:
    msg = make_command(len(pairs) // 2)
    fill_command_plan(msg, pairs, stamp)
    return msg


def test_late_tick_applies_the_planned_pair_of_each_period(
    ctx: object, monkeypatch: pytest.MonkeyPatch
) -> None:
    node, fake, writes = _stage(ctx, monkeypatch)
    try:
        node._on_tick()  # first tick: sample 0, the time origin
        s0 = node._pub_stamp
        plan = [0.1, -0.01, 0.2, -0.02, 0.3, -0.03, 0.4, -0.04]
        node._on_command(_command(plan, s0))
        fake.advance(PERIOD_NS)
        node._on_tick()  # on time: period 0 gets the first pair
        assert writes == [(0.1, -0.01)]
        assert node._pub_stamp == s0 + PERIOD_NS
        s1 = node._pub_stamp
        node._on_command(_command([0.5, -0.05, 0.6, -0.06, 0.7, -0.07], s1))
        writes.clear()
        fake.advance(4 * PERIOD_NS)  # a late tick: periods 1..4 integrated at once
        node._on_tick()
        # the pairs planned for periods 1, 2, 3, then the last pair held past the horizon;
        # never the held first pair, never zero (the stage's own lateness is no broken loop)
        assert writes == [(0.5, -0.05), (0.6, -0.06), (0.7, -0.07), (0.7, -0.07)]
        assert node.overruns == 3
        assert node._pub_stamp == s0 + 5 * PERIOD_NS  # the sample of the real time
        assert node.driver is not None
        assert node.driver.read().applied == (0.7, -0.07)
    finally:
        node.destroy_node()


def test_late_answer_applies_the_previous_commands_next_pair(
    ctx: object, monkeypatch: pytest.MonkeyPatch
) -> None:
    node, fake, writes = _stage(ctx, monkeypatch)
    try:
        node._on_tick()
        s0 = node._pub_stamp
        node._on_command(_command([0.1, 0.0, 0.2, 0.0, 0.3, 0.0], s0))
        fake.advance(PERIOD_NS)
        node._on_tick()  # period 0: command 0, pair 0
        fake.advance(PERIOD_NS)
        node._on_tick()  # the answer to sample 1 is late: period 1 gets command 0's pair 1
        assert writes == [(0.1, 0.0), (0.2, 0.0)]
        assert node.misses == 1
        # a controller that stops answering: zero after watchdog_periods published samples
        for _ in range(20):
            fake.advance(PERIOD_NS)
            node._on_tick()
        assert writes[-1] == (0.0, 0.0)
        assert (0.3, 0.0) in writes  # the horizon's last pair held until then
    finally:
        node.destroy_node()


def test_a_tick_far_past_the_horizon_zeroes_after_watchdog_periods(
    ctx: object, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A stall of 20 periods (the stage process descheduled): the horizon's pairs, the last pair
    for watchdog_periods (3) more periods, then zero (the command is overdue, as the watchdog
    says between ticks) - never the last pair held open loop for all 20."""
    node, fake, writes = _stage(ctx, monkeypatch)
    try:
        node._on_tick()
        s0 = node._pub_stamp
        plan = [0.5, 0.0, 0.5, 0.0, 0.5, 0.0]  # H = 3: periods 0, 1, 2 planned
        node._on_command(_command(plan, s0))
        writes.clear()
        fake.advance(20 * PERIOD_NS)
        node._on_tick()
        assert len(writes) == 20
        wd = node.cfg.safety.watchdog_periods
        assert writes[: 3 + wd] == [(0.5, 0.0)] * (3 + wd)  # planned, then held wd periods
        assert writes[3 + wd :] == [(0.0, 0.0)] * (20 - 3 - wd)
        assert node.overruns == 19
        assert node.estop.active is False  # an outage, not a latched trip: commands take over
        node._on_command(_command([0.1, 0.0], node._pub_stamp))
        writes.clear()
        fake.advance(PERIOD_NS)
        node._on_tick()
        assert writes == [(0.1, 0.0)]
    finally:
        node.destroy_node()
