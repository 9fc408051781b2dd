"""Nominal mass-damper models of the two stages (paper eqs 2 and 20).

Each stage obeys ``y'' + a y' = b u`` with ``|u| <= 1`` normalized input; ``a`` [1/s] is the
viscous pole (``B_e/J_e``), ``b`` [m/s^2] the acceleration at full input (``p T / J_e``).
Defaults are the paper's values (section 6) in SI units (ERRATA.md: metres).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .spec import param, validate

__all__ = ["DualStageModel", "StageModel"]


@dataclass(frozen=True)
class StageModel:
    """One stage ``y'' + a y' = b u``."""

    a: float = param(2.146, "viscous pole B_e/J_e of the stage", unit="1/s", lo=0.0, lo_open=True)
    b: float = param(
        10.93, "acceleration at full normalized input p*T/J_e", unit="m/s^2", lo=0.0, lo_open=True
    )

    def __post_init__(self) -> None:
        validate(self)


def _fine() -> StageModel:
    return StageModel(a=2.695, b=40.97)


@dataclass(frozen=True)
class DualStageModel:
    """Coarse (stage 1) and fine (stage 2, mounted on stage 1) models."""

    coarse: StageModel = field(default_factory=StageModel)
    fine: StageModel = field(default_factory=_fine)
