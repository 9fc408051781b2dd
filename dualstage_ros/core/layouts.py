"""Process layouts of the loop and the realtime rates each one holds (ROS-free).

A layout says which of the three loop nodes share a process (``nodes/composed.py``):

- ``separate``: trajectory generator, controller and stage in three processes (DDS between
  every pair: the state -> command round trip crosses two processes);
- ``stage+controller``: the controller beside the stage in one process (as ros2_control's
  controller_manager runs controllers beside the hardware interface), the trajectory generator
  apart -- it publishes the reference ahead of time, so its latency is off the critical path;
- ``all``: the three nodes in one process.

:data:`HELD_RATE_HZ` is the highest realtime rate each layout held on the 2-core development
machine (deadline misses < 0.1 % over 60 s, BENCHMARKS.md "Realtime layouts"); a faster rate
is warned at start with the reason, and one beyond :data:`REFUSE_FACTOR` times it is refused
(``dualstage run --allow-rate`` turns the refusal into a warning, for measurements).
:func:`recommended_layout` gives the layout ``dualstage run --mode realtime`` and the launch
file's ``mode:=realtime`` use when none is given, :func:`recommended_config` the shipped
configuration (gains stable with the realtime delay, ``config/realtime_*.yaml``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from .errors import ConfigurationError

__all__ = [
    "HELD_RATE_HZ",
    "LAYOUTS",
    "REFUSE_FACTOR",
    "LayoutCheck",
    "LayoutVerdict",
    "check_realtime_layout",
    "recommended_config",
    "recommended_layout",
]

LAYOUTS = ("separate", "stage+controller", "all")

#: highest realtime rate [Hz] each layout holds (measured, BENCHMARKS.md)
HELD_RATE_HZ: dict[str, float] = {"separate": 500.0, "stage+controller": 1000.0, "all": 1000.0}

#: a rate above this multiple of the held rate is refused: measured, three processes at 1 kHz
#: (2 x their 500 Hz) missed every deadline, ran 4-8 mm off the reference and put the fine stage
#: on its stop in 2 of 3 runs (BENCHMARKS.md "Tracking of the timer loop")
REFUSE_FACTOR = 1.5


class LayoutCheck(Enum):
    OK = "ok"
    WARN = "warn"  # above the held rate: expect deadline misses
    REFUSE = "refuse"  # far above: the loop would not be closed in time


@dataclass(frozen=True)
class LayoutVerdict:
    check: LayoutCheck
    reason: str


def _layout(layout: str) -> str:
    if layout not in LAYOUTS:
        raise ConfigurationError(f"layout = {layout!r}: expected one of {', '.join(LAYOUTS)}")
    return layout


def recommended_layout(rate_hz: float) -> str:
    """``stage+controller`` at 1 kHz and above (three processes miss deadlines there), else
    ``separate``."""
    return "stage+controller" if rate_hz > HELD_RATE_HZ["separate"] else "separate"


def recommended_config(rate_hz: float) -> str:
    """The shipped realtime configuration file name for ``rate_hz``: ``realtime_1khz.yaml`` at
    1 kHz and above, else ``realtime_500hz.yaml``."""
    return "realtime_1khz.yaml" if rate_hz >= 1000.0 else "realtime_500hz.yaml"


def check_realtime_layout(rate_hz: float, layout: str) -> LayoutVerdict:
    """Whether ``layout`` holds realtime at ``rate_hz`` (:data:`HELD_RATE_HZ`), with the reason."""
    layout = _layout(layout)
    if not (math.isfinite(rate_hz) and rate_hz > 0.0):
        raise ConfigurationError(f"control_rate_hz = {rate_hz!r}: expected a finite value > 0 [Hz]")
    held = HELD_RATE_HZ[layout]
    if rate_hz <= held:
        return LayoutVerdict(LayoutCheck.OK, f"{layout} holds {held:g} Hz")
    better = [n for n in LAYOUTS if HELD_RATE_HZ[n] >= rate_hz]
    hint = f"; use the layout {better[0]}" if better else "; lower control_rate_hz"
    text = (
        f"realtime at {rate_hz:g} Hz with the layout {layout}: it holds {held:g} Hz on the "
        f"reference machine (deadline misses < 0.1 %, BENCHMARKS.md){hint}"
    )
    if rate_hz > REFUSE_FACTOR * held:
        return LayoutVerdict(LayoutCheck.REFUSE, text)
    return LayoutVerdict(LayoutCheck.WARN, text)
