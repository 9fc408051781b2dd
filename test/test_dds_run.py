"""``dualstage run`` over real DDS: lockstep equals the offline simulator, composed too, a dying
child is named, SIGINT stops everything, and no process is ever left behind.

Every test runs the real console script by its path (nothing sourced: the launcher makes its own
ROS environment) on its own ROS domain (50-59) with localhost-only discovery.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

ROOT = Path(__file__).resolve().parents[1]
DUALSTAGE = Path(sys.executable).parent / "dualstage"

pytestmark = pytest.mark.timeout(180)

# metrics: lengths and dimensionless values equal to 1e-9, counts exactly; times (t_switch_s,
# t_final_s, move/settle times) to 1e-6 s: the bag's report detects the move from the sampled
# reference (sub-sample), the simulator knows it in closed form; 1e-6 s is 0.5 % of a period.
TOL = 1e-9
TOL_TIME_S = 1e-6


def _clean_env() -> dict[str, str]:
    """A shell's environment with nothing ROS sourced (the launcher must set it up itself)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("ROS_", "AMENT_", "RMW_"))}
    env.pop("PYTHONPATH", None)
    return env


def _simulate_json(*extra: str) -> dict[str, float]:
    out = subprocess.run(
        [str(DUALSTAGE), "simulate", "--json", *extra],
        capture_output=True,
        text=True,
        timeout=120,
        env=_clean_env(),
        cwd=ROOT,
    )
    assert out.returncode == 0, out.stderr
    return dict(json.loads(out.stdout))


def _run_json(tmp_path: Path, domain_id: int, *extra: str) -> tuple[dict[str, float], str]:
    proc = subprocess.run(
        [
            str(DUALSTAGE),
            "run",
            "--json",
            "--out",
            str(tmp_path / "run"),
            "--domain-id",
            str(domain_id),
            "--timeout",
            "120",
            *extra,
        ],
        capture_output=True,
        text=True,
        timeout=170,
        env=_clean_env(),
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return dict(json.loads(proc.stdout)), proc.stderr


def _assert_same_keys(ros: dict[str, float], sim: dict[str, float]) -> None:
    """The keys of `dualstage simulate`, plus the loop timing from the bag (added, none renamed)."""
    from dualstage_ros.core.metrics import LOOP_TIMING_KEYS

    assert set(sim) <= set(ros), set(sim) - set(ros)
    assert set(ros) - set(sim) == set(LOOP_TIMING_KEYS), set(ros) - set(sim)


def _assert_same_metrics(ros: dict[str, float], sim: dict[str, float]) -> None:
    _assert_same_keys(ros, sim)
    # lockstep: the stage waits for every answer, on its grid
    assert ros["deadline_misses"] == 0 and ros["overruns"] == 0, ros
    for key, want in sim.items():
        got = ros[key]
        if want is None or got is None or key == "samples":
            assert got == want, (key, got, want)
        else:
            tol = TOL_TIME_S if key.endswith("_s") else TOL * max(1.0, abs(want))
            assert abs(got - want) <= tol, (key, got, want)


def _assert_same_samples(bag: Path, config: Path) -> None:
    """Every sample of the recorded run equals the offline simulation to 1e-9 m."""
    import numpy as np

    from dualstage_ros.bag import load_run
    from dualstage_ros.config import load_sim_config
    from dualstage_ros.core.simulate import simulate

    ros = load_run(bag)
    sim = simulate(load_sim_config(config))
    assert ros.t.shape == sim.t.shape
    np.testing.assert_allclose(ros.t, sim.t, rtol=0, atol=1e-12)
    for name in ("y1", "y2", "yr", "vr"):
        np.testing.assert_allclose(getattr(ros, name), getattr(sim, name), rtol=0, atol=1e-9)
    np.testing.assert_allclose(ros.u, sim.u, rtol=0, atol=1e-9)


@pytest.mark.parametrize(("compose", "domain_id"), [(False, 50), (True, 51)])
def test_lockstep_run_equals_simulate(tmp_path: Path, compose: bool, domain_id: int) -> None:
    extra = ("--compose",) if compose else ()
    ros, stderr = _run_json(tmp_path, domain_id, *extra)
    sim = _simulate_json()
    out = tmp_path / "run"
    _assert_same_samples(out / "bag", out / "config.yaml")
    _assert_same_metrics(ros, sim)
    # progress was shown, the bag, plots, metrics and stats were written
    assert "stage active" in stderr
    assert (out / "bag" / "metadata.yaml").is_file()
    assert list(out.glob("*.png")), sorted(p.name for p in out.iterdir())
    assert json.loads((out / "metrics.json").read_text()) == ros
    # the run's configuration is stored in the bag (MCAP metadata dualstage_config/yaml)
    from dualstage_ros.bag import read_config_yaml

    assert read_config_yaml(out / "bag") == (out / "config.yaml").read_text()
    stats = json.loads((out / "stats.json").read_text())
    assert stats["steps"] == sim["samples"]
    assert stats["steps_per_s"] and stats["steps_per_s"] > 50


def _launcher_children(proc: subprocess.Popen[str]) -> list[psutil.Process]:
    try:
        return psutil.Process(proc.pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return []


def _left_alive(procs: list[psutil.Process], timeout_s: float = 10.0) -> list[str]:
    _, alive = psutil.wait_procs(procs, timeout=timeout_s)
    return [f"{p.pid}" for p in alive]


def _start_long_run(tmp_path: Path, domain_id: int, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [
            str(DUALSTAGE),
            "run",
            "--out",
            str(tmp_path / "run"),
            "--domain-id",
            str(domain_id),
            "--duration",
            "600",
            "--timeout",
            "150",
            *extra,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=_clean_env(),
        cwd=tmp_path,
    )


def _wait_running(tmp_path: Path, proc: subprocess.Popen[str], timeout_s: float = 60.0) -> None:
    """Until the stage has stepped (its diagnostics show steps), or fail."""
    deadline = time.monotonic() + timeout_s
    log = tmp_path / "run" / "logs" / "stage_simulator.log"
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()
        if log.exists() and "starting lockstep" in log.read_text(errors="replace"):
            time.sleep(0.5)
            return
        time.sleep(0.1)
    raise AssertionError("the stage never started stepping")


def _finish(proc: subprocess.Popen[str], timeout_s: float = 60.0) -> tuple[str, str]:
    try:
        return proc.communicate(timeout=timeout_s)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def test_child_that_dies_makes_the_launcher_fail_naming_it(tmp_path: Path) -> None:
    proc = _start_long_run(tmp_path, 52, "--no-bag")
    try:
        _wait_running(tmp_path, proc)
        kids = _launcher_children(proc)
        names = {p.pid: " ".join(p.cmdline()) for p in kids}
        ctrl = [p for p in kids if "nodes.pcsmc_controller" in names[p.pid]]
        assert len(ctrl) == 1, names
        assert len(kids) == 3, names  # the three nodes
        ctrl[0].send_signal(signal.SIGKILL)
        _, err = _finish(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1, err
    assert "process 'pcsmc_controller' was killed by SIGKILL" in err
    assert "last lines of its log" in err
    assert not _left_alive(kids), "children left behind after a child died"


@pytest.mark.parametrize(("sig", "domain_id"), [(signal.SIGINT, 53), (signal.SIGTERM, 54)])
def test_signal_to_launcher_stops_every_child(
    tmp_path: Path, sig: signal.Signals, domain_id: int
) -> None:
    proc = _start_long_run(tmp_path, domain_id)
    try:
        _wait_running(tmp_path, proc)
        kids = _launcher_children(proc)
        assert len(kids) == 4, [p.cmdline() for p in kids]  # 3 nodes + the recorder
        proc.send_signal(sig)
        _, err = _finish(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "interrupted" in err
    assert not _left_alive(kids), "children left behind after Ctrl-C"
    # the stage was deactivated (zero output) and shut down through its lifecycle
    stage_log = (tmp_path / "run" / "logs" / "stage_simulator.log").read_text()
    assert "deactivated: output zeroed" in stage_log, stage_log[-2000:]
    # the recorder finalized the bag on SIGINT
    assert (tmp_path / "run" / "bag" / "metadata.yaml").is_file()


def test_realtime_run_completes_with_loop_statistics(tmp_path: Path) -> None:
    """Realtime at 500 Hz (gains stable there, docs/controller.md) end to end: exit 0, the
    metrics keys of `dualstage simulate`, the stage's loop statistics in stats.json."""
    import dataclasses

    from dualstage_ros.config import dump_yaml, load_sim_config
    from dualstage_ros.core.spec import replace_flat

    cfg = load_sim_config(None)
    ctrl = replace_flat(
        cfg.controller,
        {
            "lambda_end": 250.0,
            "p_end": 250.0,
            "observer.q_cutoff_hz": 50.0,
            "null_motion.kp": 1000.0,  # the package's null motion is tuned for 5 kHz
            "null_motion.kd": 20.0,
        },
    )
    config = tmp_path / "config_500.yaml"
    config.write_text(dump_yaml(dataclasses.replace(cfg, control_rate_hz=500.0, controller=ctrl)))
    ros, _ = _run_json(
        tmp_path, 55, "--mode", "realtime", "--config", str(config), "--duration", "1.0"
    )
    _assert_same_keys(ros, _simulate_json())
    stats = json.loads((tmp_path / "run" / "stats.json").read_text())
    assert stats["mode"] == "realtime" and stats["control_rate_hz"] == 500.0
    # the stage's periods cover the whole second: ticks + overruns (periods a late tick
    # integrated in one go, on a loaded machine)
    summary = stats["stage_summary"]
    assert summary["ticks"] + summary.get("overruns", 0.0) >= 495
    assert 0.0 <= stats["deadline_miss_fraction"] <= 1.0
    assert stats["latency_p50_ms"] is not None and stats["latency_p50_ms"] > 0.0
    # the metrics cover the run from the move start (duration_s counts from it): 500 periods;
    # the stage's ticks also hold the arming before it
    assert ros["samples"] + ros["overruns"] >= 495 and abs(ros["t_start_s"]) < 1e-9  # 1 ns
    assert ros["ticks"] <= summary["ticks"]
    assert 0 <= ros["deadline_misses"] <= ros["ticks"]
