"""Simulated stage driver: :class:`core.plant.DualStagePlant` behind the :class:`StageDriver` API.

The host advances it one control period per step (lockstep) or per wall-clock tick (realtime);
the sample stamp is ``k * period_ns`` (integer nanoseconds, the offline simulator's sample times).
Its node parameters are exactly ``core.spec.flat_specs(PlantConfig)`` (the ``stage_simulator``
section of the YAML).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from ..core.errors import DualStageError
from ..core.plant import DualStagePlant, PlantConfig
from ..core.spec import ParamSpec, flat_specs, from_flat
from ..core.timing import InputSchedule
from .base import DriverError, StageDriver, StageSample

__all__ = ["SimulatedStage"]


class SimulatedStage(StageDriver):
    """The core plant model (with its perturbation set and encoder model) as a stage driver."""

    name = "sim"
    simulated = True

    def __init__(self) -> None:
        self._plant: DualStagePlant | None = None
        self._period_ns = 0
        self._k = 0
        self._u = (0.0, 0.0)
        self._sched = InputSchedule(0)
        self._status = "unconfigured"
        self.config: PlantConfig | None = None

    @classmethod
    def parameter_specs(cls) -> dict[str, ParamSpec]:
        return flat_specs(PlantConfig)

    def configure(self, params: Mapping[str, Any], period_ns: int) -> None:
        if period_ns <= 0:
            raise DriverError(f"period_ns = {period_ns}: expected an integer > 0 [ns]")
        specs = flat_specs(PlantConfig)
        try:
            cfg = from_flat(PlantConfig, {k: v for k, v in params.items() if k in specs})
        except DualStageError as exc:
            raise DriverError(f"simulated stage: {exc}") from exc
        self.config = cfg
        self._period_ns = int(period_ns)
        self._plant = DualStagePlant(cfg, self._period_ns * 1e-9)
        self._k = 0
        self._u = (0.0, 0.0)
        self._sched.clear()
        self._status = "OK"

    def _require(self) -> DualStagePlant:
        if self._plant is None:
            raise DriverError("simulated stage: configure() was not called")
        return self._plant

    def read(self) -> StageSample:
        plant = self._require()
        m = plant.measure()
        vel = None if m.v1 is None or m.v2 is None else (m.v1, m.v2)
        return StageSample(self._k * self._period_ns, (m.y1, m.y2), vel, plant.applied)

    def write(self, u1: float, u2: float) -> None:
        """Hold ``(u1, u2)`` from the current period on."""
        self._u = (u1, u2)
        self._sched.clear()

    def write_horizon(self, pairs: Sequence[float], start_ns: int, period_ns: int) -> None:
        """Play the horizon on the simulated clock: pair ``j`` drives period
        ``start_ns // period_ns + j`` (``core.timing.InputSchedule``), the last pair holds."""
        if period_ns != self._period_ns:
            raise DriverError(
                f"period_ns = {period_ns}: expected the configured period {self._period_ns} ns"
            )
        self._sched.clear()
        self._sched.push(start_ns // period_ns, pairs)
        self._u = (pairs[0], pairs[1])

    def advance(self, period_ns: int) -> None:
        """Integrate one period with the held input (ZOH) or the horizon's pair of this period;
        ``period_ns`` must be the configured period (the plant's step size is fixed at
        configure)."""
        plant = self._require()
        if period_ns != self._period_ns:
            raise DriverError(
                f"period_ns = {period_ns}: expected the configured period {self._period_ns} ns"
            )
        if len(self._sched):
            self._u = self._sched.input_for(self._k, self._u)
        status = plant.step(self._u[0], self._u[1])
        self._status = getattr(status, "name", str(status))
        self._k += 1

    def stop(self) -> None:
        self._u = (0.0, 0.0)
        self._sched.clear()

    def close(self) -> None:
        self._plant = None
        self._status = "closed"

    def status(self) -> dict[str, str]:
        out = {"driver": self.name, "plant_status": self._status, "step": str(self._k)}
        if self._plant is not None:
            out["fine_limit_hits"] = str(self._plant.fine_limit_hits)
        return out
