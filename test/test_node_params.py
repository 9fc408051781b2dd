"""In-process node tests: declared parameter descriptors, start-up validation, refusal of bad
run-time values with reasons naming the parameter and its range, stability re-check, lifecycle
of the stage host."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

rclpy = pytest.importorskip("rclpy")

from conftest import rclpy_context  # noqa: E402
from rcl_interfaces.msg import ParameterType  # noqa: E402
from rclpy.lifecycle import TransitionCallbackReturn  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from dualstage_ros.core.errors import ConfigurationError, DualStageError  # noqa: E402
from dualstage_ros.nodes.pcsmc_controller import PCSMCControllerNode  # noqa: E402
from dualstage_ros.nodes.stage_simulator import StageSimulator  # noqa: E402
from dualstage_ros.nodes.trajectory_generator import TrajectoryGenerator  # noqa: E402

pytestmark = pytest.mark.ros


@pytest.fixture
def ctx() -> Iterator[object]:
    with rclpy_context(67) as context:
        yield context


def _params(**kw: object) -> list[Parameter]:
    return [Parameter(k.replace("__", "."), value=v) for k, v in kw.items()]


def test_controller_descriptors_carry_type_unit_and_range(ctx: object) -> None:
    node = PCSMCControllerNode(context=ctx)
    try:
        d = node.describe_parameter("lambda_end")
        assert d.type == ParameterType.PARAMETER_DOUBLE
        assert "[rad/s]" in d.description
        assert d.floating_point_range[0].from_value == 0.0
        assert d.floating_point_range[0].to_value == 1e5
        assert "(0, 100000]" in d.additional_constraints
        q = node.describe_parameter("observer.q_order")
        assert q.type == ParameterType.PARAMETER_INTEGER
        assert (q.integer_range[0].from_value, q.integer_range[0].to_value) == (0, 4)
        assert node.describe_parameter("control_rate_hz").read_only
        assert node.describe_parameter("nominal.fine.b").type == ParameterType.PARAMETER_DOUBLE
        # every core ControllerConfig field is a parameter
        for name in ("null_motion.kp", "observer.enabled", "velocity_source", "on_unstable"):
            assert node.has_parameter(name), name
    finally:
        node.destroy_node()


def test_controller_refuses_bad_sets_with_parameter_and_range(ctx: object) -> None:
    node = PCSMCControllerNode(context=ctx)
    try:
        before = node.ctrl
        # open lower bound: rclpy's inclusive range lets 0.0 through, the spec check refuses it
        r = node.set_parameters([Parameter("lambda_end", value=0.0)])[0]
        assert not r.successful
        assert "lambda_end = 0.0: expected a finite value in (0, 100000] [rad/s]" in r.reason
        r = node.set_parameters([Parameter("lambda_end", value=-5.0)])[0]
        assert not r.successful and "lambda_end" in r.reason and "100000" in r.reason
        r = node.set_parameters([Parameter("mode", value="triple")])[0]
        assert not r.successful and "one of 'dual', 'coarse_only'" in r.reason
        r = node.set_parameters([Parameter("control_rate_hz", value=100.0)])[0]
        assert not r.successful and "read-only" in r.reason and "control_rate_hz" in r.reason
        # gains beyond the discrete-time stability bound: refused by the re-check
        r = node.set_parameters([Parameter("lambda_end", value=90000.0)])[0]
        assert not r.successful and "stability bound" in r.reason
        assert node.get_parameter("lambda_end").value == node.params.values["lambda_end"]
        assert node.ctrl is before  # nothing changed
        # a good value (an integer for a float parameter is accepted) rebuilds the controller
        r = node.set_parameters([Parameter("lambda_end", value=400)])[0]
        assert r.successful, r.reason
        assert node.get_parameter("lambda_end").value == 400.0
        assert node.ctrl is not before and node.ctrl.config.lambda_end == 400.0
    finally:
        node.destroy_node()


def test_bad_startup_value_raises_before_the_node_exists(ctx: object) -> None:
    with pytest.raises(ConfigurationError, match=r"alpha = 1\.5: expected a finite value in"):
        TrajectoryGenerator(context=ctx, parameter_overrides=_params(alpha=1.5))
    with pytest.raises(ConfigurationError, match="stability bound"):
        PCSMCControllerNode(context=ctx, parameter_overrides=_params(lambda_end=90000.0))
    with pytest.raises(ConfigurationError, match="loop_mode = 'fast': expected one of"):
        PCSMCControllerNode(context=ctx, parameter_overrides=_params(loop_mode="fast"))


def test_trajectory_replans_on_parameter_change_and_goal(ctx: object) -> None:
    node = TrajectoryGenerator(
        context=ctx, parameter_overrides=_params(targets_m=[0.005], alpha=0.9)
    )
    try:
        assert node.gen is not None and node.gen.final_target == 0.005
        r = node.set_parameters([Parameter("targets_m", value=[0.001, 0.003])])[0]
        assert r.successful, r.reason
        assert node.gen.final_target == 0.003
        r = node.set_parameters([Parameter("dwell_s", value=-1.0)])[0]
        assert not r.successful and "dwell_s = -1.0: expected a finite value >= 0 [s]" in r.reason
        from std_msgs.msg import Float64

        node._on_goal(Float64(data=float("nan")))
        assert node.goals_refused == 1
        node._on_goal(Float64(data=0.004))
        assert node.goals_accepted == 1 and node.gen.final_target == 0.004
    finally:
        node.destroy_node()


def test_stage_declares_driver_parameters_and_runs_its_lifecycle(ctx: object) -> None:
    node = StageSimulator(context=ctx, parameter_overrides=_params(autostart=False))
    try:
        # the driver's parameter_specs (SimulatedStage: flat_specs(PlantConfig))
        for name in ("fine_stroke_m", "coarse.b", "perturbation.enabled", "encoder.velocity"):
            assert node.has_parameter(name), name
        assert node.describe_parameter("driver").read_only
        r = node.set_parameters([Parameter("real_time_factor", value=-1.0)])[0]
        assert not r.successful and "real_time_factor" in r.reason
        assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
        assert node.driver is not None
        assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS and node.active
        node._u = (0.5, 0.5)
        assert node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
        assert not node.active and node._u == (0.0, 0.0)
        assert node.driver.read().applied == (0.0, 0.0) or node.driver._u == (0.0, 0.0)
        assert node.trigger_cleanup() == TransitionCallbackReturn.SUCCESS
        assert node.driver is None
    finally:
        node.destroy_node()


def test_stage_refuses_unknown_driver_and_bad_plant(ctx: object) -> None:
    with pytest.raises(DualStageError, match="driver = 'nope'"):
        StageSimulator(context=ctx, parameter_overrides=_params(driver="nope"))
    with pytest.raises(DualStageError, match=r"fine_stroke_m = 0\.0"):
        StageSimulator(context=ctx, parameter_overrides=_params(fine_stroke_m=0.0))
