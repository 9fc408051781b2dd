"""Garbage on ``joint_states`` and missing measurements: the controller holds zero and reports.

The real ``pcsmc_controller`` process (realtime pairing) gets a reference and hand-made
``joint_states`` from an in-test probe over real DDS: valid samples (answered with a non-zero
command: the stage is 1 mm off the reference), samples with wrong names, wrong lengths, NaN and
non-monotonic stamps (answered with zero or not at all; never a crash), then silence (the
controller's measurement watchdog zeroes the command).
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import ros_env
from fixtures.faults import CONTROLLER_1KHZ, Probe, node_argv

from dualstage_ros.launcher import Supervisor

pytestmark = [pytest.mark.dds, pytest.mark.timeout(120)]

DOMAIN = 73
RATE = 1000.0
CTRL = "/pcsmc_controller"


@pytest.fixture
def controller(tmp_path: Path) -> Iterator[tuple[Supervisor, Probe]]:
    with Supervisor(tmp_path / "logs", env=ros_env(DOMAIN)) as sup:
        sup.start(
            "pcsmc_controller",
            node_argv(
                "pcsmc_controller",
                *CONTROLLER_1KHZ,
                "watchdog_periods:=50",
                # the probe's stage sits 1 mm off the reference at rest by construction: beyond
                # the following-error rest window (test_dds_safety.py tests that trip)
                "limits.following_error.enabled:=false",
                rate=RATE,
            ),
        )
        with Probe(DOMAIN) as probe:
            try:
                yield sup, probe
            finally:
                print(sup["pcsmc_controller"].log_tail(30))
        assert sup["pcsmc_controller"].alive(), sup["pcsmc_controller"].log_tail()


class Feeder:
    """Publishes reference and joint_states like a trajectory node and a stage would."""

    def __init__(self, probe: Probe) -> None:
        from sensor_msgs.msg import JointState

        self.probe = probe
        self.js_pub = probe.publisher(JointState, "joint_states")
        self.ref_pub = probe.publisher(JointState, "reference")
        self.JointState = JointState
        self.stamp = time.time_ns()

    def reference(self) -> None:
        m = self.JointState()
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(time.time_ns(), 1_000_000_000)
        m.name = ["endpoint"]
        m.position, m.velocity, m.effort = [0.0], [0.0], [0.0]
        self.ref_pub.publish(m)

    def state(
        self,
        names: list[str] | None = None,
        pos: list[float] | None = None,
        vel: list[float] | None = None,
        stamp: int | None = None,
    ) -> int:
        if stamp is None:
            self.stamp = max(self.stamp + 1_000_000, time.time_ns())
            stamp = self.stamp
        m = self.JointState()
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
        m.name = ["coarse", "fine"] if names is None else names
        m.position = [0.001, 0.0] if pos is None else pos
        m.velocity = [0.0, 0.0] if vel is None else vel
        m.effort = [0.0, 0.0]
        self.js_pub.publish(m)
        return stamp

    def answer(self, stamp: int, timeout: float = 2.0) -> tuple[float, ...] | None:
        """The command echoing ``stamp`` (None if none arrives within ``timeout``)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for data, st, _t in reversed(self.probe.commands):
                if st == stamp:
                    return data
            self.probe.executor.spin_once(timeout_sec=0.005)
        return None


def test_garbage_measurements_hold_zero_without_crash(
    controller: tuple[Supervisor, Probe],
) -> None:
    sup, probe = controller
    feed = Feeder(probe)
    # discovery: keep sending valid states until the controller answers one
    deadline = time.monotonic() + 30.0
    answered = None
    while answered is None and time.monotonic() < deadline:
        sup.check()  # fail fast (with its log) if the controller refused to start
        feed.reference()
        answered = feed.answer(feed.state(), timeout=0.2)
    assert answered is not None, "the controller never answered a valid state"
    feed.reference()
    good = feed.answer(feed.state())
    assert good is not None and abs(good[0]) + abs(good[1]) > 0.01, good

    garbage = {
        "wrong names": {"names": ["fine", "coarse"]},
        "missing name": {"names": ["coarse"]},
        "wrong position length": {"pos": [0.001]},
        "wrong velocity length": {"vel": [0.0, 0.0, 0.0]},
        "NaN position": {"pos": [math.nan, 0.0]},
        "inf velocity": {"vel": [0.0, math.inf]},
    }
    for what, kwargs in garbage.items():
        stamp = feed.state(**kwargs)
        cmd = feed.answer(stamp)
        assert cmd == (0.0, 0.0), f"{what}: expected a zero command, got {cmd}"
        assert sup["pcsmc_controller"].alive(), what

    # a stamp older than the last answered one is refused: never answered, never stepped
    old = feed.stamp - 50_000_000
    feed.state(stamp=old)
    assert feed.answer(old, timeout=0.3) is None

    # valid samples are answered normally again: the controller survived all of it
    feed.reference()
    again = feed.answer(feed.state())
    assert again is not None and abs(again[0]) + abs(again[1]) > 0.01, again

    probe.spin_until(
        lambda: "refused" in str(probe.diag_values(CTRL)), 5.0, "controller /diagnostics"
    )
    diag = probe.diag_values(CTRL)
    refused = sum(int(v) for k, v in diag.items() if k.startswith("refused."))
    assert refused >= len(garbage) + 1, diag
    assert sup["pcsmc_controller"].alive()


def test_missing_measurements_trip_the_watchdog_and_resume_bumplessly(
    controller: tuple[Supervisor, Probe],
) -> None:
    sup, probe = controller
    feed = Feeder(probe)
    deadline = time.monotonic() + 30.0
    answered = None
    while answered is None and time.monotonic() < deadline:
        sup.check()
        feed.reference()
        answered = feed.answer(feed.state(), timeout=0.2)
    assert answered is not None, "the controller never answered a valid state"
    # a steady 1 kHz stream with a few samples lost on the way (best effort / dropped)
    period = 1_000_000
    stamp = feed.stamp
    lost = 0
    for k in range(300):
        stamp += period
        if k % 50 == 25:
            lost += 1
            continue
        feed.state(stamp=stamp)
        t_next = time.monotonic() + 0.001
        while time.monotonic() < t_next:
            probe.executor.spin_once(timeout_sec=0.0005)
    last = feed.answer(stamp)
    assert last is not None and abs(last[0]) + abs(last[1]) > 0.01, last
    # silence: after 50 periods (50 ms) the watchdog publishes a zero command
    n0 = len(probe.commands)
    t_silence = time.monotonic()
    probe.spin_until(
        lambda: any(d == (0.0, 0.0) for d, _s, _t in probe.commands[n0:]),
        5.0,
        "the watchdog's zero command",
    )
    t_zero = next(t for d, _s, t in probe.commands[n0:] if d == (0.0, 0.0))
    assert t_zero - t_silence < 0.5, f"zeroed only after {t_zero - t_silence:.3f} s"
    probe.spin_until(
        lambda: probe.diag_values(CTRL).get("watchdog_trips") == "1", 5.0, "watchdog trip"
    )
    diag = probe.diag_values(CTRL)
    assert diag["watchdog_expired"] == "True"
    assert int(diag["dropped_samples"]) == lost, diag
    st = probe.diagnostics[CTRL][-1]
    assert st.level == b"\x01" and "watchdog" in st.message  # type: ignore[attr-defined]
    # measurements resume at the position where the reference is: the controller restarts
    # there (reset at the measured state), so its first command has no bump
    feed.reference()
    resumed = feed.answer(feed.state(pos=[0.0, 0.0]))
    assert resumed is not None and max(abs(resumed[0]), abs(resumed[1])) < 1e-6, resumed
    end = time.monotonic() + 10.0  # keep measuring: the node reports the recovery
    while probe.diag_values(CTRL).get("watchdog_expired") != "False":
        assert time.monotonic() < end, "the controller did not report the recovery"
        feed.state(pos=[0.0, 0.0])
        probe.spin_for(0.002)
    assert sup["pcsmc_controller"].alive()
