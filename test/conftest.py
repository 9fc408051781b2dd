"""Shared test set-up: a ROS environment confined to this machine, and no process left behind.

Every test that starts DDS processes must use its own ``ROS_DOMAIN_ID`` (see ``ros_env``) so tests
never see each other's (or a user's) nodes; at the end of the session any child process still
alive is killed and reported as a failure of the test run.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator
from pathlib import Path

import psutil
import pytest

ROOT = Path(__file__).resolve().parents[1]

os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)
if sys.prefix not in os.environ["AMENT_PREFIX_PATH"].split(os.pathsep):
    os.environ["AMENT_PREFIX_PATH"] = os.pathsep.join([sys.prefix, os.environ["AMENT_PREFIX_PATH"]])
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
os.environ["PYTHONUNBUFFERED"] = "1"


def ros_env(domain_id: int, **extra: str) -> dict[str, str]:
    """Environment for a child process on an isolated, localhost-only DDS domain."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.update(extra)
    return env


@pytest.fixture(scope="session", autouse=True)
def _no_process_left_behind() -> Iterator[None]:
    yield
    me = psutil.Process()
    left = [p for p in me.children(recursive=True) if p.is_running()]
    for p in left:
        with contextlib.suppress(psutil.NoSuchProcess):
            p.kill()
    names = []
    for p in left:
        try:
            names.append(" ".join(p.cmdline()[:4]))
        except psutil.Error:
            names.append(str(p.pid))
    assert not names, f"processes left behind by the tests (killed now): {names}"


@contextlib.contextmanager
def rclpy_context(domain_id: int) -> Iterator[object]:
    """An initialized rclpy context on ``domain_id`` for in-process node tests, shut down after."""
    import rclpy

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)
