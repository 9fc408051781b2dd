"""The node executables' signal handling (nodes/_shutdown.py) in-process, without ROS."""

from __future__ import annotations

import os
import signal
import time

import pytest

from dualstage_ros.nodes import _shutdown


@pytest.mark.parametrize(
    ("argv", "name"),
    [
        (["/v/bin/python3", "/v/bin/stage_simulator", "--ros-args"], "stage_simulator"),
        (["/v/bin/python", "-m", "dualstage_ros.nodes.bag_recorder", "--ros-args"], "bag_recorder"),
        (["python", "-u", "-m", "dualstage_ros.nodes.composed"], "composed"),
        (["python", "/x/lib/dualstage_ros/pcsmc_controller.py"], "pcsmc_controller"),
        (["python", "-c", "import dualstage_ros.nodes"], "python"),
        (["/v/bin/python", "/v/bin/pytest", "-q"], "pytest"),
    ],
)
def test_executable_name(argv: list[str], name: str) -> None:
    assert _shutdown.executable_name(argv) == name
    assert (name in _shutdown.EXECUTABLES) == (name not in ("python", "pytest"))


def _wait_for_signal() -> None:
    deadline = time.monotonic() + 2.0
    while not _shutdown.requested() and time.monotonic() < deadline:
        time.sleep(0.001)  # Python runs the handler between bytecodes of the main thread


def test_signals_are_recorded_never_raised_and_defaults_come_back() -> None:
    assert not _shutdown.requested()  # a library import installs nothing
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    try:
        assert _shutdown.install()
        os.kill(os.getpid(), signal.SIGINT)  # no KeyboardInterrupt
        _wait_for_signal()
        os.kill(os.getpid(), signal.SIGTERM)  # and no termination
        deadline = time.monotonic() + 2.0
        while len(_shutdown.received()) < 2 and time.monotonic() < deadline:
            time.sleep(0.001)
        assert _shutdown.received() == (signal.SIGINT, signal.SIGTERM)
        assert _shutdown.requested()
    finally:
        _shutdown.finish()  # not an executable: the defaults again, the requests forgotten
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL
    assert not _shutdown.requested()
