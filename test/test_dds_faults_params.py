"""Bad parameters at start-up and at run time: refused with a reason naming the parameter and its
range; a node with a bad configuration never starts moving (the safety parameters of issue 5)."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import ros_env
from fixtures.faults import CONTROLLER_1KHZ, Probe, node_argv

from dualstage_ros.launcher import Supervisor

pytestmark = [pytest.mark.dds, pytest.mark.timeout(180)]

DOMAIN = 76


@pytest.fixture
def sup(tmp_path: Path) -> Iterator[Supervisor]:
    with Supervisor(tmp_path / "logs", env=ros_env(DOMAIN)) as s:
        yield s


@pytest.mark.parametrize(
    ("node", "param", "reason"),
    [
        (
            "stage_simulator",
            "watchdog_periods:=0",
            "watchdog_periods = 0: expected an integer in [1, 1000]",
        ),
        (
            "stage_simulator",
            "command_limit:=1.5",
            "command_limit = 1.5: expected a finite value in (0, 1]",
        ),
        (
            "stage_simulator",
            "stop_margin_m:=-0.001",
            "stop_margin_m = -0.001: expected a finite value >= 0 [m]",
        ),
        (
            "pcsmc_controller",
            "watchdog_periods:=-3",
            "watchdog_periods = -3: expected an integer in [1, 1000]",
        ),
        (
            "trajectory_generator",
            "outage_periods:=0",
            "outage_periods = 0: expected an integer in [1, 100000]",
        ),
    ],
)
def test_bad_safety_parameter_refused_at_startup(
    sup: Supervisor, tmp_path: Path, node: str, param: str, reason: str
) -> None:
    extra = CONTROLLER_1KHZ if node == "pcsmc_controller" else ()
    with Probe(DOMAIN) as probe:
        sup.start(
            node,
            node_argv(node, *extra, param, "wait_for_peers:=false", rate=1000.0, workdir=tmp_path),
        )
        child = sup[node]
        end = time.monotonic() + 60.0
        while child.alive() and time.monotonic() < end:
            probe.spin_for(0.05)
        assert child.returncode == 2, child.log_tail()
        assert reason in child.log_tail(), child.log_tail()
        probe.spin_for(0.2)
        assert not probe.states and not probe.commands, "a node with a bad configuration moved"


def _set(probe: Probe, node: str, name: str, value: object) -> tuple[bool, str]:
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    cli = probe.node.create_client(SetParameters, f"{node}/set_parameters")
    probe.spin_until(cli.service_is_ready, 30.0, f"{node}/set_parameters")
    pv = ParameterValue()
    if isinstance(value, int):
        pv.type, pv.integer_value = ParameterType.PARAMETER_INTEGER, value
    else:
        pv.type, pv.double_value = ParameterType.PARAMETER_DOUBLE, float(value)  # type: ignore[arg-type]
    req = SetParameters.Request(parameters=[Parameter(name=name, value=pv)])
    fut = cli.call_async(req)
    probe.spin_until(fut.done, 10.0, "set_parameters answer")
    res = fut.result().results[0]  # type: ignore[union-attr]
    probe.node.destroy_client(cli)
    return res.successful, res.reason


def _names_range(reason: str, name: str, value: str, lo: str, hi: str) -> bool:
    return name in reason and value in reason and lo in reason and hi in reason


def test_bad_safety_parameter_refused_at_run_time(sup: Supervisor, tmp_path: Path) -> None:
    with Probe(DOMAIN) as probe:
        sup.start(
            "stage_simulator",
            node_argv("stage_simulator", "wait_for_peers:=false", rate=500.0, workdir=tmp_path),
        )
        sup.start(
            "pcsmc_controller",
            node_argv("pcsmc_controller", *CONTROLLER_1KHZ, rate=1000.0, workdir=tmp_path),
        )
        # refused by the descriptor range or by the spec check: either way the reason names the
        # parameter, the value and the allowed range
        ok, why = _set(probe, "/stage_simulator", "command_limit", 2.0)
        assert not ok and _names_range(why, "command_limit", "2.0", "0", "1"), why
        ok, why = _set(probe, "/stage_simulator", "command_limit", 0.0)  # lo is open
        assert not ok and _names_range(why, "command_limit", "0", "0", "1"), why
        ok, why = _set(probe, "/stage_simulator", "watchdog_periods", 0)
        assert not ok and _names_range(why, "watchdog_periods", "0", "1", "1000"), why
        ok, why = _set(probe, "/stage_simulator", "watchdog_periods", 5)
        assert ok, why
        ok, why = _set(probe, "/pcsmc_controller", "watchdog_periods", 100000)
        assert not ok and _names_range(why, "watchdog_periods", "100000", "1", "1000"), why
        ok, why = _set(probe, "/pcsmc_controller", "watchdog_periods", 20)
        assert ok, why
        for name in ("stage_simulator", "pcsmc_controller"):
            assert sup[name].alive(), sup[name].log_tail()
