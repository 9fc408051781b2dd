"""core.arming: clean-period counting, the start stamp on the grid, the start gate."""

from __future__ import annotations

import pytest

from dualstage_ros.core.arming import (
    ArmingConfig,
    ArmingMonitor,
    PeriodCheck,
    StartGate,
    parse_subscriber_list,
)
from dualstage_ros.core.errors import ConfigurationError
from dualstage_ros.core.safety import SafeStopChange, SafeStops

T = 1_000_000  # 1 kHz
S0 = 1_700_000_000_000_000_000


def _feed(mon: ArmingMonitor, k: int, *, answer: bool = True, latency: int = T // 5) -> PeriodCheck:
    stamp = S0 + k * T
    verdict = mon.state(stamp, stamp + latency)
    if answer:
        mon.answer(stamp)
    return verdict


def test_arms_after_the_stated_number_of_clean_periods() -> None:
    mon = ArmingMonitor(ArmingConfig(T, arm_periods=10))
    assert _feed(mon, 0) is PeriodCheck.FIRST
    for k in range(1, 10):
        assert _feed(mon, k) is PeriodCheck.CLEAN
        assert not mon.armed
    assert _feed(mon, 10) is PeriodCheck.CLEAN
    assert mon.armed and mon.armed_after == 10 and mon.clean_run == 10
    # a fault disarms: the move starts only out of a current clean run
    _feed(mon, 11, answer=False)
    assert _feed(mon, 12) is PeriodCheck.UNANSWERED and not mon.armed
    assert mon.armed_after == 10


def test_each_fault_resets_the_clean_run() -> None:
    mon = ArmingMonitor(ArmingConfig(T, arm_periods=5))
    _feed(mon, 0)
    _feed(mon, 1)
    _feed(mon, 2, answer=False)  # state 2 is not answered ...
    assert _feed(mon, 3) is PeriodCheck.UNANSWERED  # ... seen when state 3 arrives
    assert mon.clean_run == 0
    _feed(mon, 4)
    assert _feed(mon, 6) is PeriodCheck.OFF_GRID  # a skipped period (overrun)
    assert mon.clean_run == 0
    assert _feed(mon, 7, latency=2 * T) is PeriodCheck.LATE_STATE
    assert mon.clean_run == 0
    assert mon.state(S0 + 7 * T, S0 + 8 * T) is PeriodCheck.STALE  # repeated stamp: ignored
    for k in range(8, 13):
        _feed(mon, k)
    assert mon.armed and mon.armed_after == mon.periods
    assert mon.counts == {
        "first": 1,
        "clean": 8,
        "unanswered": 1,
        "off_grid": 1,
        "late_state": 1,
        "stale": 1,
    }


def test_an_answer_after_the_next_state_does_not_count() -> None:
    mon = ArmingMonitor(ArmingConfig(T, arm_periods=2))
    mon.state(S0, S0)
    mon.state(S0 + T, S0 + T)  # state 1 arrives before the answer to state 0
    mon.answer(S0)  # late answer of state 0: too late
    mon.answer(S0 + T)
    assert mon.counts["unanswered"] == 1
    assert mon.state(S0 + 2 * T, S0 + 2 * T) is PeriodCheck.CLEAN


def test_latency_bound_and_grid_tolerance_are_exact() -> None:
    cfg = ArmingConfig(T, arm_periods=100, max_state_latency_periods=0.5, grid_tolerance=0.1)
    mon = ArmingMonitor(cfg)
    mon.state(S0, S0)
    mon.answer(S0)
    assert mon.state(S0 + T, S0 + T + T // 2) is PeriodCheck.CLEAN  # at the bound
    mon.answer(S0 + T)
    assert mon.state(S0 + 2 * T, S0 + 2 * T + T // 2 + 1) is PeriodCheck.LATE_STATE
    mon.answer(S0 + 2 * T)
    assert mon.state(S0 + 3 * T + T // 10, S0 + 3 * T + T // 10) is PeriodCheck.CLEAN  # jitter
    mon.answer(S0 + 3 * T + T // 10)
    assert mon.state(S0 + 4 * T + 3 * T // 10, S0 + 4 * T) is PeriodCheck.OFF_GRID


def test_start_stamp_is_a_grid_stamp_lead_periods_ahead() -> None:
    mon = ArmingMonitor(ArmingConfig(T, arm_periods=0, lead_periods=4))
    assert mon.armed  # arm_periods = 0: armed at once
    with pytest.raises(ConfigurationError, match="no state seen"):
        mon.start_stamp_ns()
    for k in range(3):
        _feed(mon, k)
    start = mon.start_stamp_ns()
    assert start == S0 + 6 * T and (start - S0) % T == 0


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"arm_periods": -1}, "arm_periods"),
        ({"max_state_latency_periods": 0.0}, "max_state_latency_periods"),
        ({"grid_tolerance": 0.5}, "grid_tolerance"),
        ({"lead_periods": 0}, "lead_periods"),
    ],
)
def test_bad_arming_config_is_refused(kwargs: dict[str, float], match: str) -> None:
    with pytest.raises(ConfigurationError, match=match):
        ArmingConfig(T, **kwargs)  # type: ignore[arg-type]


def test_subscriber_list() -> None:
    assert parse_subscriber_list("") == ()
    assert parse_subscriber_list(" joint_states, reference:2 ,,") == (
        ("joint_states", 1),
        ("reference", 2),
    )
    for bad in ("joint_states:0", "reference:x", ":2", "a b"):
        with pytest.raises(ConfigurationError, match="start_when_subscribed"):
            parse_subscriber_list(bad)


def test_start_gate_holds_until_every_condition_holds() -> None:
    gate = StartGate(subscribers=(("joint_states", 1), ("reference", 2)), wait_for_signal=True)
    why = gate.waiting_for({"joint_states": 0}, armed=False)
    assert len(why) == 4 and "reference (matched 0)" in why[2]
    assert not gate.try_open({"joint_states": 1, "reference": 2}, armed=True)  # no signal
    assert gate.signal()
    assert not gate.try_open({"joint_states": 1, "reference": 1}, armed=True)
    assert gate.try_open({"joint_states": 1, "reference": 2}, armed=True)
    # latched: later changes do not close it, a second signal is refused
    assert gate.try_open({}, armed=False) and not gate.signal()


def test_start_gate_without_conditions_opens_at_once_in_lockstep() -> None:
    gate = StartGate(arm=False)
    assert gate.try_open({}, armed=False)


def test_start_stamp_respects_a_minimum_lead() -> None:
    mon = ArmingMonitor(ArmingConfig(T, arm_periods=0, lead_periods=2))
    _feed(mon, 0)
    assert mon.start_stamp_ns(6) == S0 + 6 * T
    assert mon.start_stamp_ns(1) == S0 + 2 * T


def test_start_stamp_is_ahead_of_now_when_the_states_lag() -> None:
    mon = ArmingMonitor(ArmingConfig(T, arm_periods=0, lead_periods=2))
    _feed(mon, 0)
    # the newest state seen is 200 periods old: the start is 2 periods after the grid stamp
    # at or after now, on the same grid
    assert mon.start_stamp_ns(now_ns=S0 + 200 * T + 1) == S0 + 203 * T
    assert mon.start_stamp_ns(now_ns=S0 - 5) == S0 + 2 * T


def test_start_gate_holds_while_a_safe_stop_is_latched() -> None:
    gate = StartGate(arm=False)
    stops = SafeStops()
    assert stops.update("/stage_simulator", "emergency_stop service") is SafeStopChange.LATCHED
    why = gate.waiting_for({}, armed=True, safe_stops=stops.summary())
    assert why == ["the safe stop to be reset (/stage_simulator: emergency_stop service)"]
    assert not gate.try_open({}, armed=True, safe_stops=stops.summary())
    assert stops.update("/stage_simulator", "") is SafeStopChange.ALL_RELEASED
    assert gate.try_open({}, armed=True, safe_stops=stops.summary())


def test_safe_stops_track_each_source_until_all_are_released() -> None:
    stops = SafeStops()
    assert not stops.active and stops.summary() == ""
    assert stops.update("/a", "") is SafeStopChange.UNCHANGED  # released, never latched
    assert stops.update("/b", "following error 2 mm") is SafeStopChange.LATCHED
    assert stops.update("/b", "following error 3 mm") is SafeStopChange.UNCHANGED
    assert stops.update("/a", "travel") is SafeStopChange.LATCHED
    assert stops.latched == {"/a": "travel", "/b": "following error 3 mm"}
    assert stops.summary() == "/a: travel; /b: following error 3 mm"
    assert stops.update("/a", "") is SafeStopChange.RELEASED and stops.active
    assert stops.update("/b", "") is SafeStopChange.ALL_RELEASED and not stops.active
    assert stops.latches_seen == 2
