"""``dualstage run --live [PORT]`` planning without processes: the option, the live_view section of
the run's parameter file (it starts the node from the same file as the loop's nodes)."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest
import yaml

from dualstage_ros.commands import run as run_cmd
from dualstage_ros.core.errors import ConfigurationError


def _args(tmp_path: Path, *argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers()
    run_cmd.register(sub)
    return parser.parse_args(["run", "--out", str(tmp_path / "out"), *argv])


@pytest.mark.parametrize(
    ("argv", "port"), [((), None), (("--live",), 8765), (("--live", "9001"), 9001)]
)
def test_live_option_sets_the_port(tmp_path: Path, argv: tuple[str, ...], port: int | None) -> None:
    plan = run_cmd.build_plan(_args(tmp_path, *argv))
    assert plan.live_port == port
    assert "live_view" not in plan.children  # started by execute(), before the stage is activated


def test_live_port_out_of_range_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ConfigurationError, match="--live"):
        run_cmd.build_plan(_args(tmp_path, "--live", "70000"))


def test_run_yaml_has_the_live_view_section_only_with_live(tmp_path: Path) -> None:
    plan = run_cmd.build_plan(_args(tmp_path, "--live", "0", "--mode", "realtime"))
    ready = tmp_path / "live.ready"
    params = run_cmd._node_params(
        plan.mode, plan.duration_s, plan.bag_dir, plan.ready_file, plan.config_file, 0, 0, ready
    )
    tree = yaml.safe_load(run_cmd.run_yaml(plan.cfg, params))
    live = tree["live_view"]["ros__parameters"]
    assert live == {"port": 0, "ready_file": str(ready)}
    assert tree["/**"]["ros__parameters"]["control_rate_hz"] == plan.cfg.control_rate_hz
    plain = run_cmd._node_params(plan.mode, plan.duration_s, plan.bag_dir)
    assert "live_view" not in plain
