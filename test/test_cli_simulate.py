"""Config YAML loading and ``dualstage simulate`` as a subprocess (no ROS)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from dualstage_ros.config import (
    NODE_ONLY_PARAMETERS,
    default_config_path,
    dump_yaml,
    load_sim_config,
)
from dualstage_ros.core.errors import ConfigurationError
from dualstage_ros.core.simulate import SimConfig

ROOT = Path(__file__).resolve().parents[1]
DUALSTAGE = Path(sys.executable).parent / "dualstage"
CONTRACT_KEYS = (
    "t_switch_s",
    "t_final_s",
    "alpha",
    "settle_time_s",
    "max_abs_error_m",
    "rms_error_m",
    "final_abs_error_m",
    "max_abs_fine_m",
    "saturation_fraction",
    "move_time_s",
    "max_abs_error_after_m",
    "rms_error_after_m",
    "control_effort",
    "samples",
)


def _simulate(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(
        [str(DUALSTAGE), "simulate", *args],
        capture_output=True,
        text=True,
        timeout=120,
        cwd="/",  # works from anywhere: the config is found via the package, not the cwd
    )
    if check:
        assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc


# ----------------------------------------------------------------------------- config


def test_package_config_loads_with_the_paper_values() -> None:
    assert default_config_path() == ROOT / "config" / "dualstage.yaml"
    cfg = load_sim_config()
    assert (cfg.nominal.coarse.a, cfg.nominal.coarse.b) == (2.146, 10.93)
    assert (cfg.nominal.fine.a, cfg.nominal.fine.b) == (2.695, 40.97)
    c = cfg.controller
    assert (c.lambda_coarse, c.p_coarse, c.lambda_end, c.p_end) == (100.0, 100.0, 500.0, 500.0)
    assert cfg.trajectory.targets_m == (0.005,)
    assert cfg.control_rate_hz == 5000.0
    assert cfg.plant.coarse == cfg.nominal.coarse  # the true plant is the paper's by default


def test_dump_yaml_round_trips_a_changed_config(tmp_path: Path) -> None:
    cfg = load_sim_config()
    from dualstage_ros.core.spec import replace_flat

    changed = SimConfig(
        control_rate_hz=2500.0,
        trajectory=replace_flat(cfg.trajectory, {"targets_m": [0.001, -0.002], "dwell_s": 0.01}),
        controller=replace_flat(cfg.controller, {"observer.q_order": 2, "mode": "coarse_only"}),
        plant=replace_flat(cfg.plant, {"perturbation.fine.sine.frequency_hz": 33.0}),
        tail_s=0.05,
    )
    path = tmp_path / "c.yaml"
    path.write_text(dump_yaml(changed))
    assert load_sim_config(path) == changed
    assert "# control rate of the whole loop" in path.read_text()


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "x.yaml"
    path.write_text(text)
    return path


def test_unknown_key_under_a_node_is_an_error_naming_it(tmp_path: Path) -> None:
    text = (ROOT / "config" / "dualstage.yaml").read_text()
    bad = text.replace("      q_order: 1", "      q_order: 1\n      q_cutof_hz: 3.0", 1)
    assert bad != text
    with pytest.raises(ConfigurationError, match=r"pcsmc_controller.*observer\.q_cutof_hz"):
        load_sim_config(_write(tmp_path, bad))
    with pytest.raises(ConfigurationError, match="unknown node key 'stage_simulatr'"):
        load_sim_config(_write(tmp_path, "stage_simulatr:\n  ros__parameters: {}\n"))
    with pytest.raises(ConfigurationError, match=r"dualstage.*tail"):
        load_sim_config(_write(tmp_path, "dualstage:\n  ros__parameters: {tail: 1.0}\n"))


def test_bad_value_is_an_error_naming_the_parameter(tmp_path: Path) -> None:
    text = "trajectory_generator:\n  ros__parameters:\n    alpha: 1.5\n"
    with pytest.raises(ConfigurationError, match=r"trajectory_generator.*alpha = 1\.5.*\(0, 1\]"):
        load_sim_config(_write(tmp_path, text))
    text = "stage_simulator:\n  ros__parameters:\n    coarse: {b: -1.0}\n"
    with pytest.raises(ConfigurationError, match=r"coarse\.b = -1\.0"):
        load_sim_config(_write(tmp_path, text))
    with pytest.raises(ConfigurationError, match="not valid YAML"):
        load_sim_config(_write(tmp_path, "a: [1,\n"))
    with pytest.raises(ConfigurationError, match="cannot read"):
        load_sim_config(tmp_path / "missing.yaml")


def test_node_only_parameters_are_accepted_and_ignored(tmp_path: Path) -> None:
    assert "real_time_factor" in NODE_ONLY_PARAMETERS["stage_simulator"]
    text = (
        "/**:\n  ros__parameters:\n    use_sim_time: true\n    control_rate_hz: 2000\n"
        "stage_simulator:\n  ros__parameters:\n    real_time_factor: 0.0\n    mode: lockstep\n"
        "    duration_s: 1.0\n    watchdog_periods: 5\n"
        "/axis_x/pcsmc_controller:\n  ros__parameters:\n    lambda_end: 400.0\n"
        "    loop_mode: realtime\n"
        "bag_recorder:\n  ros__parameters:\n    output: /tmp/x\n"
    )
    cfg = load_sim_config(_write(tmp_path, text))
    assert cfg.control_rate_hz == 2000.0 and isinstance(cfg.control_rate_hz, float)
    assert cfg.controller.lambda_end == 400.0  # namespaced node key
    assert cfg.duration_s == 0.0  # the node's duration_s is not the offline option
    # a hardware driver's own parameters are not the simulator's business ...
    hw = "stage_simulator:\n  ros__parameters:\n    driver: acme:Stage\n    acme_port: 3\n"
    assert load_sim_config(_write(tmp_path, hw)).plant == SimConfig().plant
    # ... but with the simulated driver an unknown key is a typo
    with pytest.raises(ConfigurationError, match="acme_port"):
        load_sim_config(_write(tmp_path, hw.replace("acme:Stage", "sim")))


# ----------------------------------------------------------------------------- CLI


def test_cli_json_has_the_contract_keys_and_flags_change_the_run() -> None:
    base = json.loads(_simulate("--json").stdout)
    for key in CONTRACT_KEYS:
        assert key in base, key
    assert base["alpha"] == 0.9
    assert base["t_final_s"] == pytest.approx(0.0451, abs=1e-4)
    assert base["max_abs_error_m"] < 5e-6
    no_obs = json.loads(_simulate("--json", "--no-observer").stdout)
    assert no_obs["max_abs_error_m"] > 3 * base["max_abs_error_m"]
    no_nm = json.loads(_simulate("--json", "--no-null-motion").stdout)
    assert no_nm["max_abs_fine_m"] > 1.25 * base["max_abs_fine_m"]  # 2.0 vs 1.4 um
    ideal = json.loads(_simulate("--json", "--no-perturbation").stdout)
    assert ideal["max_abs_error_m"] < base["max_abs_error_m"]
    coarse = json.loads(_simulate("--json", "--coarse-only").stdout)
    # no fast fine correction: with the period-average feedforward the coarse-only peak during
    # the move is small too (1.1 vs 1.45 um); after the move it keeps more error (1.05 vs 0.90 um:
    # the package's null motion, tuned for Fig 6, pulls the fine stage home within the 1 um band)
    # and settles to 1 um only 66 ms after the reference ends (dual stage: at once)
    assert coarse["max_abs_error_after_m"] > 1.1 * base["max_abs_error_after_m"]
    assert coarse["settle_time_s"] > base["settle_time_s"] + 0.02
    short = json.loads(_simulate("--json", "--target", "0.001").stdout)
    assert short["t_final_s"] < base["t_final_s"]


def test_cli_table_plot_and_config_file(tmp_path: Path) -> None:
    cfg = tmp_path / "c.yaml"
    cfg.write_text(
        (ROOT / "config" / "dualstage.yaml")
        .read_text()
        .replace("targets_m: [0.005]", "targets_m: [0.002]")
    )
    proc = _simulate("--config", str(cfg), "--plot", str(tmp_path / "plots"))
    assert "settle time" in proc.stdout and "2 mm" in proc.stdout
    pngs = sorted(p.name for p in (tmp_path / "plots").glob("*.png"))
    assert pngs == sorted(
        ["tracking.png", "error.png", "fine_stroke.png", "inputs.png", "perturbation.png"]
    )
    for p in (tmp_path / "plots").glob("*.png"):
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000


def test_cli_bad_config_exits_2_naming_the_key(tmp_path: Path) -> None:
    cfg = tmp_path / "c.yaml"
    cfg.write_text("pcsmc_controller:\n  ros__parameters:\n    lambda_endd: 1.0\n")
    proc = _simulate("--config", str(cfg), check=False)
    assert proc.returncode == 2
    assert "lambda_endd" in proc.stderr


def test_paper_figures_and_table(tmp_path: Path) -> None:
    from dualstage_ros.paper import paper_cases, write_paper

    paths = write_paper(load_sim_config(), tmp_path)
    names = sorted(p.name for p in paths)
    assert names == [
        "fig3_step_response.png",
        "fig4_perturbations.png",
        "fig5_observer.png",
        "fig6_null_motion.png",
        "metrics.md",
    ]
    for p in paths[:-1]:
        assert p.read_bytes()[:4] == b"\x89PNG" and p.stat().st_size > 30_000
    table = (tmp_path / "metrics.md").read_text()
    rows = [line for line in table.splitlines() if line.startswith("| Fig")]
    assert len(rows) == len(paper_cases(load_sim_config())) == 5
    assert "not settled" in rows[2]  # without the observer the 1 um band is never reached
