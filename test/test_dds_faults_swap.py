"""Swapping the stage: a third-party driver in the stage node, and a whole replacement process.

- The ``acme_stage_driver`` fixture package (another package, installed into a temporary
  prefix and put on the stage process's ``PYTHONPATH``) is selected by the stage node's
  ``driver`` parameter, by entry point name and by ``module:Class``; dualstage_ros is not
  changed. The real controller and trajectory nodes complete the 5 mm move on it (lockstep).
- ``test/fixtures/minimal_stage.py``, a separate minimal process that knows only the topic
  contract (it imports nothing from dualstage_ros), replaces the whole stage node in realtime
  and in lockstep mode; the controller and the trajectory node complete the move with it.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import ros_env
from fixtures.faults import (
    CONTROLLER_1KHZ,
    CONTROLLER_500HZ,
    MINIMAL_STAGE,
    Probe,
    install_acme,
    node_argv,
)

from dualstage_ros.launcher import Supervisor

pytestmark = [pytest.mark.dds, pytest.mark.timeout(180)]

DOMAIN = 75
TARGET = 0.005


@pytest.fixture(scope="module")
def acme_site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return install_acme(tmp_path_factory.mktemp("acme"))


@pytest.fixture
def sup(tmp_path: Path) -> Iterator[Supervisor]:
    with Supervisor(tmp_path / "logs", env=ros_env(DOMAIN)) as s:
        try:
            yield s
        finally:
            for child in s:
                print(f"--- {child.name} ---\n{child.log_tail(12)}")


def _wait_exit(sup: Supervisor, name: str, probe: Probe, timeout: float) -> int:
    child = sup[name]
    probe.spin_until(lambda: not child.alive(), timeout, f"{name} to finish")
    rc = child.returncode
    assert rc == 0, child.log_tail()
    return rc


@pytest.mark.parametrize(
    ("driver", "position_only"),
    [("acme", False), ("acme_stage_driver.driver:AcmeStage", True)],
)
def test_third_party_driver_runs_the_loop(
    sup: Supervisor, tmp_path: Path, acme_site: Path, driver: str, position_only: bool
) -> None:
    rate = 1000.0
    with Probe(DOMAIN) as probe:
        sup.start(
            "pcsmc_controller",
            node_argv(
                "pcsmc_controller", *CONTROLLER_1KHZ, rate=rate, mode="lockstep", workdir=tmp_path
            ),
        )
        sup.start(
            "trajectory_generator",
            node_argv("trajectory_generator", rate=rate, mode="lockstep", workdir=tmp_path),
        )
        stage_env = {
            "PYTHONPATH": os.pathsep.join([str(acme_site), os.environ.get("PYTHONPATH", "")])
        }
        sup.start(
            "stage_simulator",
            node_argv(
                "stage_simulator",
                f"driver:={driver}",
                f"acme.position_only:={'true' if position_only else 'false'}",
                "acme.fine_stroke_m:=0.0005",
                "duration_s:=0.2",
                "wait_for_recorder:=true",  # the probe: it records every state
                "exit_when_done:=true",
                rate=rate,
                mode="lockstep",
                workdir=tmp_path,
            ),
            env=stage_env,
        )
        _wait_exit(sup, "stage_simulator", probe, 90.0)
        probe.spin_for(0.3)
    log = sup["stage_simulator"].log_tail(40)
    assert "driver 'acme'" in log, log
    # the loop ran to its end: the probe (a normal-priority listener) may drop samples when the
    # machine stalls it (173 of 200 seen once), so the stamp of the last one is what counts
    assert len(probe.states) >= 50, len(probe.states)
    assert probe.states[-1][0] >= 190 * 1_000_000, probe.states[-1][0]
    last = probe.states[-1]
    assert (len(last[2]) == 0) == position_only  # velocities as the driver reports them
    assert abs(last[1][0] + last[1][1] - TARGET) < 2e-5, last
    assert sup["pcsmc_controller"].alive() and sup["trajectory_generator"].alive()


def test_unknown_driver_is_refused_with_reason(sup: Supervisor, tmp_path: Path) -> None:
    sup.start(
        "stage_simulator",
        node_argv("stage_simulator", "driver:=no_such_driver", workdir=tmp_path),
    )
    child = sup["stage_simulator"]
    end = time.monotonic() + 60.0
    while child.alive() and time.monotonic() < end:
        time.sleep(0.1)
    assert child.returncode == 2, child.log_tail()
    text = child.log_tail()
    assert "driver = 'no_such_driver'" in text and "dualstage_ros.drivers" in text, text


@pytest.mark.parametrize(("mode", "rate"), [("realtime", 500.0), ("lockstep", 1000.0)])
def test_minimal_replacement_stage_process(
    sup: Supervisor, tmp_path: Path, mode: str, rate: float
) -> None:
    gains = CONTROLLER_500HZ if rate == 500.0 else CONTROLLER_1KHZ
    gains = (*gains, "rt_priority:=20")  # SCHED_FIFO where permitted: timing off the shared load
    # the minimal stage ignores the move start (arm_periods 0 below): the move can begin with the
    # stage a whole move behind the reference, which the following-error trip (2 mm) rightly
    # stops; this test is about the topic contract, so the trip is off here (test_dds_safety)
    gains = (*gains, "limits.following_error.enabled:=false")
    out = tmp_path / "minimal_stage.json"
    with Probe(DOMAIN) as probe:
        sup.start(
            "pcsmc_controller",
            node_argv("pcsmc_controller", *gains, rate=rate, mode=mode, workdir=tmp_path),
        )
        sup.start(
            "trajectory_generator",
            # arm_periods 0: the minimal stage runs a fixed time from its own start and does not
            # wait for the move start (no wait_for_move_start), so the move starts at once
            node_argv(
                "trajectory_generator",
                "rt_priority:=20",
                "arm_periods:=0",
                rate=rate,
                mode=mode,
                workdir=tmp_path,
            ),
        )
        sup.start(
            "minimal_stage",
            [
                sys.executable,
                str(MINIMAL_STAGE),
                "--mode",
                mode,
                "--rate",
                str(rate),
                "--duration",
                "1.5" if mode == "realtime" else "0.2",
                "--out",
                str(out),
                "--subscribers",
                # controller + the probe (+ realtime: the trajectory node, which starts the
                # move on the stage's clock once it sees the states)
                "3" if mode == "realtime" else "2",
            ],
        )
        _wait_exit(sup, "minimal_stage", probe, 90.0)
    res = json.loads(out.read_text())
    assert res["refused"] == 0
    assert res["steps"] >= (1.4 if mode == "realtime" else 0.19) * rate
    # realtime on a shared 2-core machine: commands may miss their period; most must arrive
    assert res["received"] >= 0.5 * res["steps"], (res["received"], res["steps"])
    y = res["y1"] + res["y2"]
    assert abs(y - TARGET) < 2e-5, f"{mode}: the move ended at {y} m"
    assert sup["pcsmc_controller"].alive() and sup["trajectory_generator"].alive()
