"""``ros2 run dualstage_ros <exe>`` resolution on a colcon install, checked as ros2run does it.

colcon (from the venv) builds the package into a temporary install; with the environment that
``install/setup.sh`` would give (AMENT_PREFIX_PATH, PYTHONPATH), ``ament_index_python`` resolves
the package prefix to the install, every console script of setup.py is an executable file in
``<prefix>/lib/dualstage_ros/`` (what ``ros2run.api.get_executable_path`` returns), and the node
executables start: they refuse a bad parameter with a reason naming it, and a good start runs
until SIGINT and then exits cleanly.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dualstage_ros.launcher import Supervisor

ROOT = Path(__file__).resolve().parents[1]
PY = f"python{sys.version_info.major}.{sys.version_info.minor}"
DOMAIN_ID = 53

pytestmark = pytest.mark.timeout(120)

NODE_EXES = ("trajectory_generator", "pcsmc_controller", "stage_simulator")


def _console_block() -> str:
    """The ``console_scripts`` list of setup.py (not the other entry point groups)."""
    text = (ROOT / "setup.py").read_text()
    start = text.index('"console_scripts": [')
    return text[start : text.index("]", start)]


def _console_scripts() -> list[str]:
    return re.findall(r'"(\w+) = [\w.]+:\w+"', _console_block())


@pytest.fixture(scope="module")
def install(tmp_path_factory: pytest.TempPathFactory) -> Path:
    base = tmp_path_factory.mktemp("colcon")
    colcon = Path(sys.executable).parent / "colcon"
    proc = subprocess.run(
        [
            str(colcon),
            "--log-base",
            str(base / "log"),
            "build",
            "--base-paths",
            str(ROOT),
            "--build-base",
            str(base / "build"),
            "--install-base",
            str(base / "install"),
        ],
        cwd=base,
        capture_output=True,
        text=True,
        timeout=90,
        env={**os.environ, "AMENT_PREFIX_PATH": sys.prefix},
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return base / "install"


def _sourced_env(install: Path) -> dict[str, str]:
    """What ``. install/setup.sh`` sets for this package (over the venv's ROS)."""
    prefix = install / "dualstage_ros"
    env = dict(os.environ)
    env["AMENT_PREFIX_PATH"] = os.pathsep.join([str(prefix), sys.prefix])
    env["PYTHONPATH"] = str(prefix / "lib" / PY / "site-packages")
    env["ROS_DOMAIN_ID"] = str(DOMAIN_ID)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _get_executable_path(env: dict[str, str], exe: str) -> str:
    """ros2run.api.get_executable_path, run in a process that has the sourced environment."""
    code = (
        "import os, sys\n"
        "from ament_index_python.packages import get_package_prefix\n"
        "prefix = get_package_prefix('dualstage_ros')\n"
        f"path = os.path.join(prefix, 'lib', 'dualstage_ros', {exe!r})\n"
        "print(prefix); print(path if os.path.isfile(path) and os.access(path, os.X_OK) else '')\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=30
    )
    assert out.returncode == 0, out.stderr
    prefix, path = out.stdout.splitlines()
    return path or f"NOT FOUND under {prefix}"


def test_every_console_script_resolves_in_the_install(install: Path) -> None:
    env = _sourced_env(install)
    prefix = install / "dualstage_ros"
    assert (prefix / "share/ament_index/resource_index/packages/dualstage_ros").is_file()
    assert (prefix / "share/dualstage_ros/package.xml").is_file()
    assert (prefix / "share/dualstage_ros/config/dualstage.yaml").is_file()
    assert (prefix / "share/dualstage_ros/launch/dualstage.launch.py").is_file()
    scripts = _console_scripts()
    assert set(NODE_EXES) <= set(scripts)
    for exe in scripts:
        path = _get_executable_path(env, exe)
        assert path == str(prefix / "lib" / "dualstage_ros" / exe), path


def test_installed_cli_runs_from_the_install(install: Path) -> None:
    env = _sourced_env(install)
    exe = install / "dualstage_ros/lib/dualstage_ros/dualstage"
    # (in this venv the editable install of the source tree shadows the install's copy of the
    # Python package; on a plain Jazzy machine the install's site-packages is what is imported)
    out = subprocess.run([str(exe), "--help"], env=env, capture_output=True, text=True, timeout=30)
    assert out.returncode == 0 and "run" in out.stdout, out.stderr


@pytest.mark.parametrize("exe", NODE_EXES)
def test_node_executable_refuses_a_bad_parameter(install: Path, exe: str) -> None:
    env = _sourced_env(install)
    path = _get_executable_path(env, exe)
    proc = subprocess.run(
        [path, "--ros-args", "-p", "control_rate_hz:=-5.0"],
        env=env,
        capture_output=True,
        text=True,
        timeout=40,
    )
    text = proc.stdout + proc.stderr
    assert proc.returncode != 0, text
    assert "control_rate_hz" in text, text
    assert "Traceback" not in text, text  # a refusal with a reason, not a crash


def test_trajectory_generator_starts_and_stops_on_sigint(install: Path, tmp_path: Path) -> None:
    env = _sourced_env(install)
    path = _get_executable_path(env, "trajectory_generator")
    with Supervisor(tmp_path, env=env) as sup:
        child = sup.start("trajectory_generator", [path])
        time.sleep(3.0)
        assert child.alive(), child.log_tail()
        child.signal_group(signal.SIGINT)
        rc = child.wait(15)
        log = child.log_tail(40)
    assert rc == 0, f"exit {rc}: {log}"
    assert "Traceback" not in log, log


def test_installed_launcher_runs_the_nodes(install: Path, tmp_path: Path) -> None:
    """``<install>/lib/dualstage_ros/dualstage run`` (what ``ros2 run dualstage_ros dualstage
    run`` starts) runs the loop to the end with the installed configuration."""
    env = _sourced_env(install)
    exe = _get_executable_path(env, "dualstage")
    out = subprocess.run(
        [exe, "run", "--no-bag", "--quiet", "--out", str(tmp_path / "run"), "--duration", "0.02"],
        env={**env, "ROS_DOMAIN_ID": ""},  # the launcher picks a free domain itself
        capture_output=True,
        text=True,
        timeout=90,
        cwd=tmp_path,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert "steps per second" in out.stdout
    run_yaml = (tmp_path / "run" / "run.yaml").read_text()
    assert "stage_simulator" in run_yaml and "duration_s: 0.02" in run_yaml
