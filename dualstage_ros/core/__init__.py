"""ROS-free numeric core of dualstage_ros (numpy + standard library only).

Subpackages: ``model`` (stage models), ``trajectory`` (time-optimal reference), ``plant``
(dual-stage plant and perturbations), ``controller`` (PCSMC, perturbation observer, null motion),
``simulate`` (offline closed loop and metrics), ``sweep`` (robustness batch).
"""

from .errors import ConfigurationError, DualStageError, InputError, StabilityError

__all__ = ["ConfigurationError", "DualStageError", "InputError", "StabilityError"]
