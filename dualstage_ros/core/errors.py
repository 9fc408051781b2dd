"""Package errors. Every error raised on bad input is a :class:`DualStageError` (a ``ValueError``).

Messages name the quantity and what was expected, e.g.
``"controller.lambda_end = -5.0: expected a finite value > 0 [rad/s]"``.
"""

from __future__ import annotations

__all__ = ["ConfigurationError", "DualStageError", "InputError", "StabilityError"]


class DualStageError(ValueError):
    """Base class of every error raised by dualstage_ros on bad input or configuration."""


class ConfigurationError(DualStageError):
    """A configuration value (parameter, YAML entry, constructor argument) is invalid."""


class InputError(DualStageError):
    """A run-time input (measurement, reference, command, array argument) is invalid."""


class StabilityError(ConfigurationError):
    """The gains are outside the discrete-time stability bound for the control period."""
