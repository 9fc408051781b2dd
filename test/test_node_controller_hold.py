"""In-process controller, realtime, before any reference (the reference topic not discovered yet
at start-up): a stage at rest is held at its first measured end point by the control law; a
moving one (a controller restarted mid-motion) gets zero input, as before. Callbacks are called
directly with stamped states (no spinning)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

rclpy = pytest.importorskip("rclpy")

from conftest import rclpy_context  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from dualstage_ros.conversions import fill_joint_states, make_joint_states  # noqa: E402
from dualstage_ros.drivers.base import StageSample  # noqa: E402
from dualstage_ros.nodes.pcsmc_controller import PCSMCControllerNode  # noqa: E402

pytestmark = pytest.mark.ros

PERIOD_NS = 1_000_000  # 1 kHz
GAINS_1KHZ = {"observer.q_cutoff_hz": 100.0, "null_motion.kp": 3500.0, "null_motion.kd": 23.0}


@pytest.fixture
def ctx() -> Iterator[object]:
    with rclpy_context(70) as context:
        yield context


def _node(ctx: object) -> PCSMCControllerNode:
    params = [
        Parameter("loop_mode", value="realtime"),
        Parameter("control_rate_hz", value=1000.0),
        *(Parameter(k, value=v) for k, v in GAINS_1KHZ.items()),
    ]
    return PCSMCControllerNode(context=ctx, parameter_overrides=params)


def _answer(node: PCSMCControllerNode, k: int, y1: float, v1: float) -> tuple[float, float]:
    msg = make_joint_states(True)
    fill_joint_states(
        msg, StageSample(1_000_000_000 + k * PERIOD_NS, (y1, 0.0), (v1, 0.0), (0.0, 0.0))
    )
    node._on_state(msg)
    data = node._cmd.data
    return float(data[0]), float(data[1])


def test_a_stage_at_rest_is_held_before_the_reference_comes(ctx: object) -> None:
    node = _node(ctx)
    try:
        assert _answer(node, 0, 0.002, 0.0) == pytest.approx((0.0, 0.0), abs=1e-12)  # e = 0
        # pushed 10 um beyond the hold point: the law pushes back (coarse and fine)
        u1, u2 = _answer(node, 1, 0.002 + 1e-5, 0.0)
        assert u1 < 0.0 and u2 < 0.0, (u1, u2)
        assert node.steps == 2
    finally:
        node.destroy_node()


def test_a_moving_stage_gets_zero_until_the_reference_comes(ctx: object) -> None:
    node = _node(ctx)
    try:
        for k in range(3):  # coasting at 20 mm/s (a controller restarted mid-motion)
            assert _answer(node, k, 0.002 + 2e-5 * k, 0.02) == (0.0, 0.0)
        assert node.steps == 0
    finally:
        node.destroy_node()
