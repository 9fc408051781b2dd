"""Bad commands never reach the driver; the e-stop zeroes the output and latches (over real DDS).

The real ``stage_simulator`` process (realtime mode, ideal plant) is driven by an in-test probe
that answers every ``joint_states`` like a controller would, with good and bad commands. The
stage reports the input it applied in ``joint_states.effort``: that is what reached the driver.
Good commands use ``u2 = 0``: any constant fine input drives the ideal fine stage into its end stop
within tens of milliseconds, where the host clips it (see test_dds_faults_loop.py).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import pytest
from fixtures.faults import Probe, node_argv

from dualstage_ros.launcher import Supervisor

pytestmark = [pytest.mark.dds, pytest.mark.timeout(120)]

DOMAIN = 72
RATE = 200.0
STAGE = "/stage_simulator"


@pytest.fixture
def stage(tmp_path: Path) -> Iterator[tuple[Supervisor, Probe]]:
    from conftest import ros_env

    with Supervisor(tmp_path / "logs", env=ros_env(DOMAIN)) as sup:
        sup.start(
            "stage_simulator",
            node_argv(
                "stage_simulator",
                "perturbation.enabled:=false",
                "watchdog_periods:=3",
                "wait_for_peers:=false",
                # the probe drives the stage open loop (u1 = 0.2 for seconds): a travel far
                # beyond that, so the envelope (test_dds_safety.py) stays out of these checks
                "limits.travel.min_m:=-100.0",
                "limits.travel.max_m:=100.0",
                # the probe answers from Python on a shared machine: its late answers are not
                # what these checks are about (loop health: test_dds_safety.py)
                "limits.loop_health.enabled:=false",
                rate=RATE,
            ),
        )
        with Probe(DOMAIN) as probe:
            try:
                probe.spin_until(lambda: len(probe.states) > 5, 30.0, "joint_states")
                yield sup, probe
            finally:
                print(sup["stage_simulator"].log_tail(30))
        assert sup["stage_simulator"].alive(), sup["stage_simulator"].log_tail()


def _phase(probe: Probe, data: list[float], seconds: float = 0.4) -> list[tuple[float, ...]]:
    """Answer every state with ``data`` for ``seconds``; the efforts applied in that time
    (skipping the first few samples, which still carry the previous input)."""
    probe.responder = lambda _stamp: data
    n0 = len(probe.efforts)
    probe.spin_for(seconds)
    return probe.efforts[n0 + 3 :]


def test_bad_commands_are_refused_and_zero_input_is_held(
    stage: tuple[Supervisor, Probe],
) -> None:
    sup, probe = stage
    good = _phase(probe, [0.2, 0.0])
    assert len(good) > 0.2 * RATE, "the stage did not publish at its rate"
    assert all(e == (0.2, 0.0) for e in good[-10:]), good[-10:]

    bad_inputs = {
        "not finite": [[math.nan, 0.0], [0.0, math.inf], [-math.inf, math.nan]],
        "wrong length": [[0.1], [0.1, 0.2, 0.3], []],
        "out of range": [[1.5, 0.0], [0.0, -1.0000001]],
    }
    for reason, cases in bad_inputs.items():
        for data in cases:
            applied = _phase(probe, data, 0.25)
            assert applied, f"no joint_states while commanding {data}"
            assert all(e == (0.0, 0.0) for e in applied), (reason, data, applied[:5])
        # back to good commands in between: the stage follows again at once
        again = _phase(probe, [0.2, 0.0], 0.25)
        assert again and again[-1] == (0.2, 0.0)

    # the driver never saw a bad value: every applied effort is finite and within [-1, 1]
    assert all(
        len(e) == 2 and all(math.isfinite(v) and abs(v) <= 1.0 for v in e) for e in probe.efforts
    )
    probe.responder = None
    keys = [f"refused.{reason}" for reason in bad_inputs]
    probe.spin_until(
        lambda: all(k in probe.diag_values(STAGE) for k in keys), 5.0, "refusals on /diagnostics"
    )
    diag = probe.diag_values(STAGE)
    for reason, cases in bad_inputs.items():
        # every state of each bad phase was answered with a bad command: one refusal each
        assert int(diag[f"refused.{reason}"]) >= len(cases) * 0.1 * RATE, diag
    assert sup["stage_simulator"].alive()


def test_emergency_stop_zeroes_at_once_and_latches_until_reset(
    stage: tuple[Supervisor, Probe],
) -> None:
    sup, probe = stage
    moving = _phase(probe, [0.3, 0.0])
    assert moving and moving[-1] == (0.3, 0.0)
    res = probe.call_trigger(f"{STAGE}/emergency_stop")
    assert res.success and "latched" in res.message  # type: ignore[attr-defined]
    n_stop = len(probe.efforts)
    # the very next periods already apply zero, and good commands keep being ignored
    latched = _phase(probe, [0.3, 0.0], 0.5)
    after = probe.efforts[n_stop + 2 :]
    assert after and all(e == (0.0, 0.0) for e in after), after[:5]
    assert latched and all(e == (0.0, 0.0) for e in latched)
    again = probe.call_trigger(f"{STAGE}/emergency_stop")
    assert again.success and "already latched" in again.message  # type: ignore[attr-defined]
    probe.spin_until(
        lambda: probe.diag_values(STAGE).get("estop", "") != "", 5.0, "e-stop on /diagnostics"
    )
    st = probe.diagnostics[STAGE][-1]
    assert st.level == b"\x02" and "emergency stop" in st.message  # type: ignore[attr-defined]
    # still latched after a while: it never clears by itself
    assert all(e == (0.0, 0.0) for e in _phase(probe, [0.3, 0.0], 0.3))
    res = probe.call_trigger(f"{STAGE}/reset")
    assert res.success and "released" in res.message  # type: ignore[attr-defined]
    resumed = _phase(probe, [0.3, 0.0], 0.3)
    assert resumed and resumed[-1] == (0.3, 0.0)
    assert sup["stage_simulator"].alive()
