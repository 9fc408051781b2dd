"""``dualstage identify --run`` over real DDS (stage node + excitation node + recorder, lockstep),
then ``dualstage identify BAG`` and ``dualstage tune --from-identify`` on its output.

The simulated stage's own plant differs from the nominal model of the configuration (issue 11):
coarse a = 3.0 1/s, b = 8.744 m/s^2, fine a = 2.0 1/s, b = 49.16 m/s^2, perturbation set on,
10 nm encoder. The identifiable pole is a + b k_v (k_v = 0.05 s/m viscous friction).
Own ROS domain 88, localhost-only discovery (the launcher sets it up).
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DUALSTAGE = Path(sys.executable).parent / "dualstage"
DOMAIN = 88
TRUE = {"coarse": (3.0, 8.744), "fine": (2.0, 49.16)}
KV = 0.05

pytestmark = pytest.mark.timeout(240)


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("ROS_", "AMENT_", "RMW_"))}
    env.pop("PYTHONPATH", None)
    return env


def _dualstage(cwd: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(DUALSTAGE), *args], capture_output=True, text=True, timeout=220, env=_env(), cwd=cwd
    )


def _check_fit(result: dict[str, object]) -> None:
    for stage, (a, b) in TRUE.items():
        st = result[stage]
        assert isinstance(st, dict)
        assert abs(st["b"] / b - 1.0) < 0.05, (stage, st)
        lo, hi = st["b_ci95"]
        assert lo <= b <= hi, (stage, st)
        lo, hi = st["a_ci95"]
        assert lo <= a + b * KV <= hi, (stage, st)
    coarse = result["coarse"]
    assert isinstance(coarse, dict)
    assert abs(coarse["a"] / 3.0 - 1.0) < 0.15


def test_identify_run_then_bag_then_tune(tmp_path: Path) -> None:
    from dualstage_ros.config import dump_yaml, load_sim_config
    from dualstage_ros.core.model import StageModel
    from dualstage_ros.core.plant import EncoderConfig

    cfg = load_sim_config()
    plant = dataclasses.replace(
        cfg.plant,
        coarse=StageModel(*TRUE["coarse"]),
        fine=StageModel(*TRUE["fine"]),
        encoder=EncoderConfig(resolution_m=1e-8),
    )
    config = tmp_path / "true_plant.yaml"
    config.write_text(dump_yaml(dataclasses.replace(cfg, plant=plant)))
    out = tmp_path / "id"
    proc = _dualstage(
        tmp_path,
        "identify",
        "--run",
        "--config",
        str(config),
        "--out",
        str(out),
        "--json",
        "--domain-id",
        str(DOMAIN),
        "--timeout",
        "150",
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    result = json.loads(proc.stdout)
    _check_fit(result)
    assert result["delay_periods"] == 0  # lockstep: the command is applied at once
    assert result["experiment_wall_s"] > 0.0
    assert (out / "identify_fit.png").read_bytes()[:4] == b"\x89PNG"
    assert json.loads((out / "identify.json").read_text()) == result

    # the recorded bag on its own (whole record, no phase windows) gives the model too
    proc = _dualstage(
        tmp_path, "identify", str(out / "bag"), "--json", "--out", str(tmp_path / "b")
    )
    assert proc.returncode == 0, proc.stderr
    _check_fit(json.loads(proc.stdout))

    # tune from it: a complete config with the identified nominal models and the reasons
    tuned = tmp_path / "tuned.yaml"
    proc = _dualstage(
        tmp_path, "tune", "--from-identify", str(out / "identify.json"), "--rate", "5000",
        "--out", str(tuned),
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    text = tuned.read_text()
    assert "tuned by `dualstage tune` for 5000 Hz" in text and "lambda_max" in text
    tcfg = load_sim_config(tuned)
    assert tcfg.nominal.coarse.b == pytest.approx(result["coarse"]["b"])
    assert tcfg.nominal.fine.b == pytest.approx(result["fine"]["b"])
    assert tcfg.controller.lambda_end == 500.0


def test_identify_refuses_bad_arguments(tmp_path: Path) -> None:
    proc = _dualstage(tmp_path, "identify")
    assert proc.returncode == 2 and "give either a BAG to fit or --run" in proc.stderr
    proc = _dualstage(tmp_path, "identify", str(tmp_path / "nope"))
    assert proc.returncode == 2 and "no such file" in proc.stderr
    bad = tmp_path / "m.yaml"
    bad.write_text("coarse: {a: 1.0}\nfine: {a: 1.0, b: 2.0}\n")
    proc = _dualstage(tmp_path, "tune", "--model", str(bad), "--rate", "5000")
    assert proc.returncode == 2 and "coarse" in proc.stderr and "b" in proc.stderr
