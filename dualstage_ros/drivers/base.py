"""Stage driver interface: what the stage node (the host) needs from a stage, real or simulated.

A driver reads stamped measurements and writes normalized inputs. The host
(``nodes/stage_simulator``) owns timing (lockstep or wall clock), command validation and limiting,
the emergency stop, diagnostics and the topic contract, so a driver stays small:

- ``configure(params, period_ns)`` opens the device / allocates (``params`` holds the values of the
  node parameters named by :meth:`StageDriver.parameter_specs`),
- ``read()`` returns the latest :class:`StageSample`,
- ``write(u1, u2)`` sets the normalized inputs (already finite and within [-1, 1]),
- ``write_horizon(pairs, start_ns, period_ns)`` (optional) hands over a command's horizon
  ``[u1, u2, u1', u2', ...]``: pair ``j`` is for the period starting ``start_ns + j period_ns``
  on the driver's clock (the rule of ``core.timing``: hold the last pair past the end); the
  default writes the first pair, so a driver that plays the horizon on its own clock overrides
  it and a simple one needs nothing,
- ``advance(period_ns)`` integrates one period (simulated drivers only, ``simulated = True``),
- ``stop()`` zeroes the output at once (idempotent), ``close()`` releases the device,
- ``status()`` gives key/values for ``/diagnostics``.

Drivers are found by :func:`load_driver`: ``"sim"`` (the built-in :class:`SimulatedStage`), an entry
point name in the group ``dualstage_ros.drivers`` (a third-party package registers
``my_driver = my_pkg.driver:MyDriver``), or ``"module:Class"``.
"""

from __future__ import annotations

import importlib
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import metadata
from typing import Any

from ..core.errors import DualStageError
from ..core.spec import ParamSpec

__all__ = ["ENTRY_POINT_GROUP", "DriverError", "StageDriver", "StageSample", "load_driver"]

ENTRY_POINT_GROUP = "dualstage_ros.drivers"


class DriverError(DualStageError):
    """A driver could not be found, loaded, configured or operated."""


@dataclass(frozen=True, slots=True)
class StageSample:
    """One stamped measurement of the two stages.

    ``stamp_ns``: sample time [ns] (sim time in simulation); ``positions``: (y1, y2) [m], y2
    relative to the coarse carriage; ``velocities``: (v1, v2) [m/s] or ``None`` on position-only
    hardware; ``applied``: normalized input (u1, u2) applied over the last period.
    """

    stamp_ns: int
    positions: tuple[float, float]
    velocities: tuple[float, float] | None
    applied: tuple[float, float]


class StageDriver(ABC):
    """Interface of a stage (hardware or simulation) hosted by the stage node."""

    #: short name for logs and diagnostics
    name: str = "driver"
    #: True: the host advances the driver (lockstep or its wall timer); False: real hardware
    simulated: bool = False

    @classmethod
    def parameter_specs(cls) -> dict[str, ParamSpec]:
        """Extra node parameters the driver needs, by name (declared by the host)."""
        return {}

    @abstractmethod
    def configure(self, params: Mapping[str, Any], period_ns: int) -> None:
        """Open / allocate with the node parameters of :meth:`parameter_specs` and the period."""

    @abstractmethod
    def read(self) -> StageSample:
        """Latest measurement."""

    @abstractmethod
    def write(self, u1: float, u2: float) -> None:
        """Set the normalized inputs (the host has checked them: finite, |u| <= 1)."""

    def write_horizon(self, pairs: Sequence[float], start_ns: int, period_ns: int) -> None:
        """A command's horizon (flat pairs, checked like :meth:`write`): pair ``j`` drives the
        period from ``start_ns + j * period_ns`` [ns, the stamps of :meth:`read`]; past the end
        the last pair holds. Default: ``write`` the first pair (drivers without a clock of
        their own)."""
        self.write(pairs[0], pairs[1])

    def advance(self, period_ns: int) -> None:  # noqa: B027 - optional for hardware
        """Integrate one period (simulated drivers); hardware drivers ignore it."""

    @abstractmethod
    def stop(self) -> None:
        """Safe stop: zero the output now (and, for a loaded axis, the drive's brake or quick
        stop, so it does not drift). Idempotent."""

    def close(self) -> None:  # noqa: B027 - optional
        """Release the device. The host calls :meth:`stop` first."""

    def status(self) -> dict[str, str]:
        """Key/values for ``/diagnostics``."""
        return {}


def load_driver(spec: str) -> type[StageDriver]:
    """Driver class for ``spec``: ``"sim"``, an entry point name in group ``dualstage_ros.drivers``,
    or ``"module:Class"``. Raises :class:`DriverError` naming ``spec`` when it cannot be loaded."""
    spec = spec.strip()
    if not spec:
        raise DriverError("driver = '': expected 'sim', an entry point name or 'module:Class'")
    if spec == "sim":
        from .sim import SimulatedStage

        return SimulatedStage
    if ":" in spec:
        module_name, _, attr = spec.partition(":")
        try:
            module = importlib.import_module(module_name)
            obj: Any = module
            for part in attr.split("."):
                obj = getattr(obj, part)
        except (ImportError, AttributeError) as exc:
            raise DriverError(f"driver = {spec!r}: cannot load 'module:Class' ({exc})") from exc
    else:
        eps = [ep for ep in metadata.entry_points(group=ENTRY_POINT_GROUP) if ep.name == spec]
        if not eps:
            known = sorted(ep.name for ep in metadata.entry_points(group=ENTRY_POINT_GROUP))
            raise DriverError(
                f"driver = {spec!r}: no entry point of that name in group {ENTRY_POINT_GROUP!r}"
                f" (known: {', '.join(known) or 'none'}); or give 'module:Class'"
            )
        try:
            obj = eps[0].load()
        except Exception as exc:  # a broken third-party package: report, do not crash oddly
            raise DriverError(f"driver = {spec!r}: loading entry point failed ({exc})") from exc
    if not (isinstance(obj, type) and issubclass(obj, StageDriver)):
        raise DriverError(f"driver = {spec!r}: {obj!r} is not a StageDriver subclass")
    return obj
