"""Timing of the loop as the stage sees it: the command horizon, the input delay, late ticks.

The rule every stage applies (the simulated stage of the stage node, ``core.simulate`` and a
hardware driver that plays the horizon on its own clock; docs/DESIGN.md "Timing")::

    command answering sample k:  [u1_k, u2_k, u1_k+1, u2_k+1, ..., u1_k+H-1, u2_k+H-1]
    input of period m (the interval [t_m, t_m+1)):
        the newest command k with k + D <= m, pair  min(m - k - D, H - 1)
        (zero input before the first such command)

``D`` = :attr:`DelayConfig.periods` (0: the answer to sample ``k`` drives period ``k``, the
lockstep protocol; 1: it drives period ``k + 1``, a drive that latches commands at its next cycle).
A late answer (the stage integrates period ``m`` before command ``m`` arrived) therefore applies
pair 1 of command ``m - 1``, planned for that period, not a copy of the last input; a late tick
(the stage integrates ``n`` periods at once) applies pairs ``0 .. n-1`` of the newest command.

:class:`LateTicks` is a seeded model of late ticks for the offline prediction (``core.simulate``):
each tick is late with probability ``late_tick_probability``; a late tick integrates
``late_tick_periods`` periods before the next sample is taken (the next sample is that many
periods after the last one).
"""

from __future__ import annotations

import random
from collections.abc import Sequence
from dataclasses import dataclass

from .errors import InputError
from .spec import param, validate

__all__ = ["DelayConfig", "InputSchedule", "LateTicks"]


@dataclass(frozen=True)
class DelayConfig:
    """Delay model of the stage (``stage_simulator`` section, keys ``delay.*``).

    The defaults are "none": lockstep and ``dualstage simulate`` run today's protocol exactly.
    """

    periods: int = param(
        0,
        "input delay of the stage: the command answering sample k drives period k + periods "
        "(0 = the period of its sample, lockstep; 1 = a drive latching at its next cycle)",
        lo=0,
        hi=4,
    )
    late_tick_probability: float = param(
        0.0,
        "offline prediction (dualstage simulate): probability that a tick is late",
        lo=0.0,
        hi=1.0,
    )
    late_tick_periods: int = param(
        3,
        "offline prediction: periods a late tick integrates before the next sample is taken",
        lo=2,
        hi=50,
    )
    seed: int = param(0, "seed of the late-tick model", lo=0, hi=2**31 - 1)

    def __post_init__(self) -> None:
        validate(self)

    @property
    def active(self) -> bool:
        """True when the model differs from the plain lockstep protocol."""
        return self.periods > 0 or self.late_tick_probability > 0.0


class InputSchedule:
    """The horizon rule (module doc) over the commands received so far (bounded memory).

    ``push(k, pairs)`` records the command answering sample ``k`` (flat pairs, at least one);
    ``input_for(m)`` is the input of period ``m``. Commands must arrive with non-decreasing
    ``k`` (an older one is ignored, returns False).
    """

    __slots__ = ("_cmds", "delay")

    def __init__(self, delay_periods: int = 0) -> None:
        if isinstance(delay_periods, bool) or not isinstance(delay_periods, int):
            raise InputError(f"delay_periods = {delay_periods!r}: expected an integer >= 0")
        if delay_periods < 0:
            raise InputError(f"delay_periods = {delay_periods!r}: expected an integer >= 0")
        self.delay = delay_periods
        self._cmds: list[tuple[int, Sequence[float]]] = []

    def clear(self) -> None:
        self._cmds = []

    def push(self, k: int, pairs: Sequence[float]) -> bool:
        """Record the command answering sample ``k``; ``pairs`` = ``[u1, u2, u1', u2', ...]``."""
        n = len(pairs)
        if n < 2 or n % 2:
            raise InputError(f"command of {n} values: expected pairs [u1, u2, ...]")
        cmds = self._cmds
        if cmds and k < cmds[-1][0]:
            return False
        if cmds and k == cmds[-1][0]:
            cmds[-1] = (k, tuple(pairs))
        else:
            cmds.append((k, tuple(pairs)))
        # keep the newest command that is already in effect and everything newer
        d = self.delay
        if len(cmds) > d + 2:
            del cmds[: len(cmds) - (d + 2)]
        return True

    def __len__(self) -> int:
        """Commands held."""
        return len(self._cmds)

    def past_horizon(self, m: int) -> int | None:
        """Periods by which period ``m`` lies past the last pair of the command in effect
        (``m - k - D - (H - 1)``; <= 0: a planned pair drives it); None before any command."""
        d = self.delay
        for k, pairs in reversed(self._cmds):
            if k + d <= m:
                return m - k - d - (len(pairs) // 2 - 1)
        return None

    def input_for(self, m: int, default: tuple[float, float] = (0.0, 0.0)) -> tuple[float, float]:
        """Input of period ``m``: newest command ``k`` with ``k + D <= m``, pair
        ``min(m - k - D, H - 1)``; ``default`` (zero) before any."""
        d = self.delay
        for k, pairs in reversed(self._cmds):
            if k + d <= m:
                j = min(m - k - d, len(pairs) // 2 - 1)
                return pairs[2 * j], pairs[2 * j + 1]
        return default


class LateTicks:
    """Seeded late-tick model: :meth:`next` = periods the next tick integrates (1 or
    ``late_tick_periods``); the same seed gives the same sequence."""

    __slots__ = ("_len", "_p", "_rng")

    def __init__(self, cfg: DelayConfig) -> None:
        self._p = cfg.late_tick_probability
        self._len = cfg.late_tick_periods
        self._rng = random.Random(cfg.seed)

    def next(self) -> int:
        if self._p <= 0.0:
            return 1
        return self._len if self._rng.random() < self._p else 1
