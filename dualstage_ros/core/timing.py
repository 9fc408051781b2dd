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

:class:`AppliedInputs` is the input each period actually got, on the period grid (what the fit of
``core.identify`` uses); :func:`reconstruct_applied` rebuilds it from a record: the input the
stage reports with each sample (``joint_states.effort``: the input of the period before it) and
the commands (the horizon rule: every period of a late tick is driven by the newest command at
the stage, the one whose planned pair matches the reported input).
"""

from __future__ import annotations

import math
import random
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from .errors import InputError
from .spec import param, validate

__all__ = ["AppliedInputs", "DelayConfig", "InputSchedule", "LateTicks", "reconstruct_applied"]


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


@dataclass(frozen=True)
class AppliedInputs:
    """The input applied in each period of a run, on the period grid.

    ``t``: (M,) start times [s] of consecutive periods (uniform, on the samples' time axis);
    ``u``: (M, 2) input applied over ``[t_m, t_m + dt)`` (normalized; NaN = unknown);
    ``delay``: (M,) periods from the sample whose command drove the period to the period
    (``m - k``; -1 = unknown).
    """

    t: NDArray[np.float64]
    u: NDArray[np.float64]
    delay: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    def __post_init__(self) -> None:
        t = np.asarray(self.t, dtype=np.float64)
        u = np.asarray(self.u, dtype=np.float64)
        d = np.asarray(self.delay, dtype=np.int64)
        if d.size == 0:
            d = np.full(t.shape[0], -1, dtype=np.int64)
        if t.ndim != 1 or u.shape != (t.shape[0], 2) or d.shape != t.shape:
            raise InputError(
                f"applied inputs: expected t (M,), u (M, 2), delay (M,); got {t.shape}, "
                f"{u.shape}, {d.shape}"
            )
        if t.shape[0] > 1 and not np.all(np.diff(t) > 0.0):
            raise InputError("applied inputs: period times must be strictly increasing")
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "u", u)
        object.__setattr__(self, "delay", d)

    @property
    def known(self) -> NDArray[np.bool_]:
        """Periods whose input is known."""
        out: NDArray[np.bool_] = np.all(np.isfinite(self.u), axis=1)
        return out


def reconstruct_applied(
    sample_k: Sequence[int] | NDArray[np.int64],
    reported: NDArray[np.float64],
    commands: dict[int, Sequence[float]],
    period_s: float,
    t0_s: float = 0.0,
    search_periods: int = 200,
    tol: float = 1e-12,
) -> AppliedInputs:
    """The input of every period from ``sample_k[0]`` to ``sample_k[-1] - 1``.

    ``sample_k``: (N,) period index of each sample (strictly increasing; a gap is a late tick
    that integrated several periods); ``reported``: (N, 2) the input each sample reports for the
    period before it (``joint_states.effort``; NaN = not reported); ``commands``: the horizon
    (flat pairs) answering sample ``k``, by ``k``; times ``t_m = t0_s + m period_s``.

    Periods ``K' .. K - 1`` between two samples were integrated by one tick with the newest
    command at the stage: the one answering some ``k <= K'``; it is found, newest first within
    ``search_periods``, as the command whose pair for period ``K - 1`` equals the input sample
    ``K`` reports (within ``tol``, relative). The gap's periods then get that command's pairs,
    with the delay ``m - k``; without a match (a safe stop, a clipped input) only period ``K - 1``
    is known (the reported input), the others are unknown. Where several commands planned the
    same input (zero: before the first command, after the experiment) the newest is taken (the
    inputs are right, the delay of such a period may be short).
    """
    ks = np.asarray(sample_k, dtype=np.int64)
    rep = np.asarray(reported, dtype=np.float64)
    n = ks.shape[0]
    if ks.ndim != 1 or rep.shape != (n, 2) or n < 2:
        raise InputError(
            f"sample_k (N >= 2,) and reported (N, 2) expected: {ks.shape}, {rep.shape}"
        )
    if not np.all(np.diff(ks) > 0):
        raise InputError("sample_k: period indices must be strictly increasing")
    k0 = int(ks[0])
    m_all = int(ks[-1]) - k0
    u = np.full((m_all, 2), np.nan)
    delay = np.full(m_all, -1, dtype=np.int64)
    for i in range(1, n):
        k_prev, k_cur = int(ks[i - 1]), int(ks[i])
        e1, e2 = float(rep[i, 0]), float(rep[i, 1])
        if not (math.isfinite(e1) and math.isfinite(e2)):
            continue
        last = k_cur - 1
        found: tuple[int, Sequence[float]] | None = None
        for kc in range(k_prev, max(k0, k_prev - search_periods) - 1, -1):
            pairs = commands.get(kc)
            if pairs is None or len(pairs) < 2:
                continue
            j = min(last - kc, len(pairs) // 2 - 1)
            c1, c2 = float(pairs[2 * j]), float(pairs[2 * j + 1])
            if abs(c1 - e1) <= tol * max(1.0, abs(e1)) and abs(c2 - e2) <= tol * max(1.0, abs(e2)):
                found = (kc, pairs)
                break
        if found is None:
            u[last - k0] = (e1, e2)
            continue
        kc, pairs = found
        h = len(pairs) // 2
        for m in range(k_prev, k_cur):
            j = min(m - kc, h - 1)
            u[m - k0] = (float(pairs[2 * j]), float(pairs[2 * j + 1]))
            delay[m - k0] = m - kc
        u[last - k0] = (e1, e2)  # the reported input itself (bit for bit)
    t = t0_s + (k0 + np.arange(m_all, dtype=np.float64)) * period_s
    return AppliedInputs(t=t, u=u, delay=delay)
