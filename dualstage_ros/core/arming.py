"""Arm before moving: the start gate of the first move (ROS-free; the trajectory node wraps it).

A realtime loop that starts moving before it is on time integrates its first periods on late,
held commands (issue 8: the first ~100 ms of a separate-process 1 kHz run missed 72 % of its
deadlines). The trajectory generator therefore holds the reference at rest while the loop
exchanges, and starts the first move only when

1. the loop is **armed** (realtime): :class:`ArmingMonitor` has seen ``arm_periods`` clean
   consecutive periods, judged from what the trajectory node observes on the contract topics:

   - ``joint_states`` stamps ``s_k`` (the stage's sample times) and their arrival times ``r_k``
     on the same wall clock (``time.time_ns()``: the stage stamps with it);
   - the answers: ``command`` messages echo the stamp of the state they answer.

   Period ``k`` (judged when state ``k`` arrives) is clean when the state ``k - 1`` was answered
   before state ``k`` arrived (the controller met its deadline), ``|s_k - s_{k-1} - T| <=
   grid_tolerance * T`` (the stage ticked once, on its grid: a skipped period is an overrun)
   and ``r_k - s_k <= max_state_latency_periods * T`` (the state reached the trajectory node
   within its period). Any other period resets the run of clean periods;
2. every **external subscriber** asked for is matched (:class:`StartGate`: ``topic[:count]``
   entries, counting the subscribers that are not the loop's own nodes), so a third-party
   recorder (``ros2 bag record``, Foxglove) sees the whole move;
3. the **start signal** arrived when one is asked for (the node's ``~/start`` service);
4. no node of the loop reports a latched **safe stop** (``safe_stop`` topic,
   :class:`~.safety.SafeStops`): the stage ignores every command until ``~/reset``, so a move
   started then would not be executed, and its following error would trip the controller too.

The move then starts on the stage's sample grid: ``t_start = s_last + lead_periods * T``, a
grid stamp a few periods ahead of the newest state, so every reference sample published ahead
of time (the trajectory publishes the sample for the next grid time, half a period ahead) is
already on the move's time axis. In lockstep the loop is on time by construction: only
conditions 2 to 4 apply, and the gate holds the stage's step 0 (the stage waits for the
``move_start`` event; its origin is sim time 0).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import Enum

from .errors import ConfigurationError

__all__ = [
    "ArmingConfig",
    "ArmingMonitor",
    "PeriodCheck",
    "StartGate",
    "parse_subscriber_list",
]


class PeriodCheck(Enum):
    """Verdict on one period of the loop as the trajectory node saw it."""

    CLEAN = "clean"
    FIRST = "first"  # the first state seen: nothing to judge yet
    UNANSWERED = "unanswered"  # the previous state had no answer before this one arrived
    OFF_GRID = "off_grid"  # stamp step != one period (an overrun, a skipped or repeated tick)
    LATE_STATE = "late_state"  # the state arrived more than the latency bound after its stamp
    STALE = "stale"  # a stamp not newer than the last one (reordered, re-published): ignored

    @property
    def clean(self) -> bool:
        return self is PeriodCheck.CLEAN


@dataclass(frozen=True)
class ArmingConfig:
    """Arming criteria (see module doc). ``arm_periods = 0`` arms at once."""

    period_ns: int
    arm_periods: int = 200
    max_state_latency_periods: float = 1.0
    grid_tolerance: float = 0.1
    lead_periods: int = 5

    def __post_init__(self) -> None:
        if not (isinstance(self.period_ns, int) and self.period_ns > 0):
            raise ConfigurationError(f"period_ns = {self.period_ns!r}: expected an integer > 0")
        if not (isinstance(self.arm_periods, int) and 0 <= self.arm_periods <= 10_000_000):
            raise ConfigurationError(
                f"arm_periods = {self.arm_periods!r}: expected an integer in [0, 10000000]"
            )
        lat = self.max_state_latency_periods
        if not (math.isfinite(lat) and lat > 0.0):
            raise ConfigurationError(
                f"max_state_latency_periods = {lat!r}: expected a finite value > 0 [periods]"
            )
        tol = self.grid_tolerance
        if not (math.isfinite(tol) and 0.0 <= tol < 0.5):
            raise ConfigurationError(
                f"grid_tolerance = {tol!r}: expected a value in [0, 0.5) [periods]"
            )
        if not (isinstance(self.lead_periods, int) and 1 <= self.lead_periods <= 10000):
            raise ConfigurationError(
                f"lead_periods = {self.lead_periods!r}: expected an integer in [1, 10000]"
            )


@dataclass
class ArmingMonitor:
    """Counts clean consecutive periods of the loop (module doc). ``armed`` holds while the
    current run of clean periods is at least ``arm_periods`` (a fault disarms it again: the
    move starts only out of a clean run); ``armed_after`` = periods judged when it first armed.

    Feed :meth:`state` with every ``joint_states`` (stamp, arrival time, both [ns] on the
    stage's wall clock) and :meth:`answer` with the echoed stamp of every ``command``.
    """

    cfg: ArmingConfig
    clean_run: int = 0  # current run of clean consecutive periods
    periods: int = 0  # periods judged (states after the first)
    armed_after: int = -1  # periods judged when it first armed
    last_stamp_ns: int = -1
    counts: dict[str, int] = field(default_factory=dict)  # verdict -> periods
    _answered: set[int] = field(default_factory=set)

    def __post_init__(self) -> None:
        if self.cfg.arm_periods == 0:
            self.armed_after = 0

    @property
    def armed(self) -> bool:
        """The current run of clean periods is at least ``arm_periods``."""
        return self.clean_run >= self.cfg.arm_periods

    def answer(self, stamp_ns: int) -> None:
        """A command answering the state stamped ``stamp_ns`` was seen."""
        if stamp_ns >= self.last_stamp_ns:
            self._answered.add(stamp_ns)

    def state(self, stamp_ns: int, received_ns: int) -> PeriodCheck:
        """Judge the period that ends with the state ``stamp_ns`` received at ``received_ns``."""
        last = self.last_stamp_ns
        if last >= 0 and stamp_ns <= last:
            return self._count(PeriodCheck.STALE)
        self.last_stamp_ns = stamp_ns
        answered = last in self._answered
        self._answered = {s for s in self._answered if s >= stamp_ns}
        if last < 0:
            return self._count(PeriodCheck.FIRST)
        cfg = self.cfg
        pns = cfg.period_ns
        if abs(stamp_ns - last - pns) > cfg.grid_tolerance * pns:
            verdict = PeriodCheck.OFF_GRID
        elif not answered:
            verdict = PeriodCheck.UNANSWERED
        elif received_ns - stamp_ns > cfg.max_state_latency_periods * pns:
            verdict = PeriodCheck.LATE_STATE
        else:
            verdict = PeriodCheck.CLEAN
        self.periods += 1
        if verdict.clean:
            self.clean_run += 1
            if self.armed_after < 0 and self.clean_run >= cfg.arm_periods:
                self.armed_after = self.periods
        else:
            self.clean_run = 0
        return self._count(verdict)

    def _count(self, verdict: PeriodCheck) -> PeriodCheck:
        self.counts[verdict.value] = self.counts.get(verdict.value, 0) + 1
        return verdict

    def start_stamp_ns(self, min_lead_periods: int = 0, now_ns: int | None = None) -> int:
        """The grid stamp the first move starts at: ``s + L * T`` [ns] with
        ``L = max(lead_periods, min_lead_periods)`` and ``s`` the newest state's stamp or, when
        ``now_ns`` (same clock) is later (the states seen lag behind), the first grid stamp at
        or after ``now_ns``: the start is always ahead of now."""
        last = self.last_stamp_ns
        if last < 0:
            raise ConfigurationError("start stamp: no state seen yet (expected a joint_states)")
        pns = self.cfg.period_ns
        if now_ns is not None and now_ns > last:
            last += -(-(now_ns - last) // pns) * pns
        lead = max(self.cfg.lead_periods, min_lead_periods)
        return last + lead * pns

    def summary(self) -> str:
        """``"armed after 212 periods (clean 200 ...)"`` for logs."""
        parts = ", ".join(f"{k} {v}" for k, v in sorted(self.counts.items()))
        state = f"armed after {self.periods} periods" if self.armed else "not armed"
        return f"{state} (clean run {self.clean_run}/{self.cfg.arm_periods}; {parts})"


def parse_subscriber_list(text: str) -> tuple[tuple[str, int], ...]:
    """``"joint_states, reference:2"`` -> ``(("joint_states", 1), ("reference", 2))``.

    Entries are separated by commas (whitespace ignored, empty entries skipped); each is a
    topic name with an optional ``:count`` (an integer >= 1, default 1).
    """
    out: list[tuple[str, int]] = []
    for raw in str(text).split(","):
        entry = raw.strip()
        if not entry:
            continue
        topic, sep, count_text = entry.partition(":")
        topic = topic.strip()
        count = 1
        if sep:
            try:
                count = int(count_text.strip())
            except ValueError:
                count = 0
        if not topic or any(c.isspace() for c in topic) or count < 1:
            raise ConfigurationError(
                f"start_when_subscribed entry {entry!r}: expected 'topic' or 'topic:count' "
                "(count an integer >= 1), entries separated by commas"
            )
        out.append((topic, count))
    return tuple(out)


@dataclass
class StartGate:
    """The conditions that hold the first move (module doc).

    ``subscribers``: ``(topic, count)`` pairs, external subscribers required on each topic;
    ``wait_for_signal``: hold until :meth:`signal`; ``arm``: require an armed loop.
    """

    subscribers: tuple[tuple[str, int], ...] = ()
    wait_for_signal: bool = False
    arm: bool = True
    signalled: bool = False
    opened: bool = False

    def signal(self) -> bool:
        """The start signal; returns False when the gate is already open (nothing changes)."""
        if self.opened:
            return False
        self.signalled = True
        return True

    def waiting_for(
        self, external: Mapping[str, int], armed: bool, safe_stops: str = ""
    ) -> list[str]:
        """What still holds the move (empty: it may start). ``external``: topic -> number of
        external subscribers matched now; ``safe_stops``: the latched safe stops of the loop's
        nodes (:meth:`~.safety.SafeStops.summary`, ``""`` when none)."""
        if self.opened:
            return []
        out: list[str] = []
        if safe_stops:
            out.append(f"the safe stop to be reset ({safe_stops})")
        if self.arm and not armed:
            out.append("the loop to arm (clean periods)")
        for topic, need in self.subscribers:
            have = external.get(topic, 0)
            if have < need:
                out.append(f"{need} subscriber(s) on {topic} (matched {have})")
        if self.wait_for_signal and not self.signalled:
            out.append("the start signal (~/start)")
        return out

    def try_open(self, external: Mapping[str, int], armed: bool, safe_stops: str = "") -> bool:
        """Open (latched) when nothing holds the move; returns whether it is open."""
        if not self.opened and not self.waiting_for(external, armed, safe_stops):
            self.opened = True
        return self.opened
