"""Lint layer: ruff over the whole project, mypy --strict over the ROS-free core."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def _run(*cmd: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=240)


def test_ruff_clean() -> None:
    proc = _run(str(BIN / "ruff"), "check", "dualstage_ros", "test", "bench", "launch", "setup.py")
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_core_is_mypy_strict_clean() -> None:
    proc = _run(str(BIN / "mypy"), "--strict", "--no-incremental", "dualstage_ros/core")
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_core_imports_only_numpy_and_stdlib() -> None:
    """The core must stay ROS-free: no rclpy, no message packages, no yaml/matplotlib."""
    allowed_third_party = {"numpy"}
    stdlib = set(sys.stdlib_module_names)
    bad: list[str] = []
    for path in sorted((ROOT / "dualstage_ros" / "core").glob("*.py")):
        for lineno, line in enumerate(path.read_text().splitlines(), 1):
            words = line.strip().split()
            if len(words) >= 2 and words[0] in ("import", "from") and not line.startswith(" "):
                top = words[1].split(".")[0]
                if top and top not in stdlib and top not in allowed_third_party:
                    bad.append(f"{path.name}:{lineno}: {line.strip()}")
    assert not bad, "non-core imports in dualstage_ros/core:\n" + "\n".join(bad)
