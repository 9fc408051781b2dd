"""``dualstage run`` planning without processes: argv of the children, the run's parameter file,
duration rule, option checks, parsing of the stage's end-of-run summary."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pytest
import yaml

from dualstage_ros.commands import run as run_cmd
from dualstage_ros.config import load_sim_config, load_yaml_sections
from dualstage_ros.core.errors import ConfigurationError
from dualstage_ros.core.simulate import sample_count
from dualstage_ros.core.trajectory import ReferenceGenerator


def _args(tmp_path: Path, *argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers()
    run_cmd.register(sub)
    return parser.parse_args(["run", "--out", str(tmp_path / "out"), *argv])


def test_plan_starts_the_three_nodes_and_the_recorder(tmp_path: Path) -> None:
    plan = run_cmd.build_plan(_args(tmp_path))
    assert list(plan.children) == [
        "bag_recorder",
        "trajectory_generator",
        "pcsmc_controller",
        "stage_simulator",
    ]
    for name, argv in plan.children.items():
        assert argv[:3] == [sys.executable, "-m", f"dualstage_ros.nodes.{name}"]
        assert argv[3:] == ["--ros-args", "--params-file", str(plan.params_file)]
    assert plan.bag_dir == (tmp_path / "out" / "bag").resolve()
    composed = run_cmd.build_plan(_args(tmp_path, "--compose", "--no-bag"))
    assert list(composed.children) == ["dualstage_composed"]
    assert composed.bag_dir is None


def test_duration_follows_the_offline_rule(tmp_path: Path) -> None:
    plan = run_cmd.build_plan(_args(tmp_path, "--target", "0.002", "0.004", "--rate", "2000"))
    cfg = plan.cfg
    assert cfg.trajectory.targets_m == (0.002, 0.004) and cfg.control_rate_hz == 2000.0
    end = ReferenceGenerator(cfg.nominal.coarse, cfg.trajectory).end_time
    assert plan.duration_s == pytest.approx(end + cfg.tail_s, abs=1e-12)
    assert len(plan.move_starts_s) == 2
    # the stage ends at k = floor(duration_ns / period_ns): the simulator's sample count
    last_k = round(plan.duration_s * 1e9) // cfg.period_ns
    assert last_k + 1 == sample_count(cfg, end)
    fixed = run_cmd.build_plan(_args(tmp_path, "--duration", "0.5"))
    assert fixed.duration_s == 0.5


@pytest.mark.parametrize("bad", ["0", "-1", "nan"])
def test_bad_duration_refused(tmp_path: Path, bad: str) -> None:
    with pytest.raises(ConfigurationError, match="--duration"):
        run_cmd.build_plan(_args(tmp_path, "--duration", bad))


def test_bad_rate_refused_naming_the_parameter(tmp_path: Path) -> None:
    with pytest.raises(ConfigurationError, match="control_rate_hz"):
        run_cmd.build_plan(_args(tmp_path, "--rate", "-5"))


def test_run_yaml_holds_every_value_and_the_run_parameters(tmp_path: Path) -> None:
    plan = run_cmd.build_plan(_args(tmp_path, "--mode", "realtime"))
    params = run_cmd._node_params(
        plan.mode, plan.duration_s, plan.bag_dir, plan.ready_file, plan.config_file
    )
    text = run_cmd.run_yaml(plan.cfg, params)
    tree = yaml.safe_load(text)
    stage = tree["stage_simulator"]["ros__parameters"]
    assert stage["duration_s"] == plan.duration_s
    assert stage["exit_when_done"] is True and stage["autostart"] is False
    assert tree["/**"]["ros__parameters"]["mode"] == "realtime"
    assert tree["pcsmc_controller"]["ros__parameters"]["loop_mode"] == "realtime"
    rec = tree["bag_recorder"]["ros__parameters"]
    assert rec["output"] == str(plan.bag_dir) and rec["ready_file"] == str(plan.ready_file)
    # the core values in it are the run's configuration
    path = tmp_path / "run.yaml"
    path.write_text(text)
    sections = load_yaml_sections(path)
    assert sections["pcsmc_controller"]["lambda_end"] == plan.cfg.controller.lambda_end
    assert sections["/**"]["control_rate_hz"] == plan.cfg.control_rate_hz
    assert load_sim_config(None).controller == plan.cfg.controller


def test_rt_priority_reaches_every_node_and_is_range_checked(tmp_path: Path) -> None:
    plan = run_cmd.build_plan(_args(tmp_path, "--rt-priority", "50"))
    assert plan.rt_priority == 50
    params = run_cmd._node_params(
        plan.mode, plan.duration_s, plan.bag_dir, rt_priority=plan.rt_priority
    )
    tree = yaml.safe_load(run_cmd.run_yaml(plan.cfg, params))
    assert tree["/**"]["ros__parameters"]["rt_priority"] == 50
    assert run_cmd.build_plan(_args(tmp_path)).rt_priority == 0
    with pytest.raises(ConfigurationError, match=r"--rt-priority = 100: expected an integer"):
        run_cmd.build_plan(_args(tmp_path, "--rt-priority", "100"))
