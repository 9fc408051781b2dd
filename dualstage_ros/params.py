"""Core parameter specs -> declared, range-checked, re-validated ROS 2 parameters.

One source of truth: the ``core.spec.param`` metadata of the config dataclasses. For a node,
:class:`ParameterGuard`

1. declares every spec once, with a ``ParameterDescriptor`` (type, description with the unit and
   the allowed range, ``FloatingPointRange`` / ``IntegerRange`` when the spec has bounds,
   ``read_only`` for start-up-only parameters such as ``control_rate_hz`` or ``mode``),
2. validates the start-up values (parameter overrides from ``--params-file`` / ``-p``) against the
   specs and builds the node's whole configuration object with the node's ``build`` function
   (which constructs the core config dataclasses and may run cross checks such as the controller
   stability bound); any failure raises :class:`ConfigurationError` naming the parameter and the
   range, so a node with a bad configuration never starts,
3. on every later ``set_parameters`` re-validates the whole candidate configuration (current
   values with the candidate ones applied) by the same ``build`` and refuses with the reason, or
   accepts and hands the new configuration to the node (``on_change``, after the set).

Integers given for floating-point parameters (``lambda_end: 500`` in YAML) are accepted and
converted, at start-up and at run time.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any, Generic, TypeVar

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)
from rclpy.node import Node
from rclpy.parameter import Parameter

from .core.errors import ConfigurationError, DualStageError
from .core.spec import ParamSpec, flat_specs

__all__ = [
    "ParameterGuard",
    "descriptor_for",
    "node_spec",
    "prefixed_specs",
]

T = TypeVar("T")

_TYPES = {
    "float": ParameterType.PARAMETER_DOUBLE,
    "int": ParameterType.PARAMETER_INTEGER,
    "bool": ParameterType.PARAMETER_BOOL,
    "str": ParameterType.PARAMETER_STRING,
    "float_array": ParameterType.PARAMETER_DOUBLE_ARRAY,
}


def node_spec(
    name: str,
    default: Any,
    description: str,
    *,
    unit: str = "",
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
    choices: tuple[str, ...] = (),
) -> ParamSpec:
    """A node-only parameter spec (mode, driver, timeouts ...), same semantics as ``param()``."""
    kind = {bool: "bool", int: "int", float: "float", str: "str"}.get(type(default), "float_array")
    return ParamSpec(name, kind, default, description, unit, lo, hi, lo_open, hi_open, choices)


def prefixed_specs(cls: type, prefix: str = "") -> dict[str, ParamSpec]:
    """``flat_specs(cls, prefix)`` (dotted ROS names of a core config dataclass)."""
    return flat_specs(cls, prefix)


def descriptor_for(spec: ParamSpec, read_only: bool = False) -> ParameterDescriptor:
    """``ParameterDescriptor`` of a spec: type, description "<text> [unit]; allowed: <range>",
    additional constraints, numeric range (inclusive; open ends are enforced by the spec check)."""
    desc = ParameterDescriptor()
    desc.name = spec.name
    desc.type = _TYPES[spec.type]
    unit = f" [{spec.unit}]" if spec.unit else ""
    desc.description = f"{spec.description}{unit}"
    desc.additional_constraints = f"allowed: {spec.range_text()}"
    desc.read_only = read_only
    # FloatingPointRange / IntegerRange are closed two-sided intervals: declared when the spec
    # has both bounds (open ends and one-sided bounds are enforced by the spec check, whose
    # refusal names the parameter and the exact range)
    if spec.lo is not None and spec.hi is not None:
        if spec.type == "float":
            desc.floating_point_range = [
                FloatingPointRange(from_value=float(spec.lo), to_value=float(spec.hi), step=0.0)
            ]
        elif spec.type == "int":
            desc.integer_range = [
                IntegerRange(from_value=math.ceil(spec.lo), to_value=math.floor(spec.hi), step=0)
            ]
    return desc


def _coerce(spec: ParamSpec, value: Any) -> Any:
    """Ints for float parameters -> float; int lists for float arrays -> float lists."""
    if spec.type == "float" and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if spec.type == "float_array" and isinstance(value, (list, tuple)):
        return [float(v) if isinstance(v, int) and not isinstance(v, bool) else v for v in value]
    return value


def _overrides(node: Node) -> dict[str, Any]:
    """The node's start-up parameter overrides (``--params-file``, ``-p``) by name."""
    raw = getattr(node, "_parameter_overrides", {}) or {}
    return {name: p.value for name, p in raw.items()}


class ParameterGuard(Generic[T]):
    """Declares ``specs`` on ``node``, builds its configuration, guards later changes.

    ``build(values)`` gets ``{name: value}`` for every spec and returns the node's configuration
    object, raising a :class:`DualStageError` (message naming the parameter and the range) if the
    values are not acceptable. ``read_only`` names parameters fixed after start-up.
    ``on_change(config, changed_names)`` is called after an accepted run-time change;
    ``veto(changed_names)`` (optional) may refuse a valid change for the node's state now (the
    reason returned, e.g. a new plan while a safe stop is latched; None accepts).
    """

    def __init__(
        self,
        node: Node,
        specs: Mapping[str, ParamSpec],
        build: Callable[[Mapping[str, Any]], T],
        *,
        read_only: tuple[str, ...] = (),
        on_change: Callable[[T, tuple[str, ...]], None] | None = None,
        veto: Callable[[tuple[str, ...]], str | None] | None = None,
    ) -> None:
        self.node = node
        self.specs = dict(specs)
        self._build = build
        self._on_change = on_change
        self._veto = veto
        overrides = _overrides(node)
        values: dict[str, Any] = {}
        for name, spec in self.specs.items():
            value = _coerce(spec, overrides.get(name, spec.default))
            reason = spec.check(value)
            if reason is not None:
                raise ConfigurationError(f"{node.get_name()}: {reason}")
            values[name] = value
        self.values = values
        try:
            self.config: T = build(values)
        except DualStageError as exc:
            raise ConfigurationError(f"{node.get_name()}: {exc}") from exc
        for name, spec in self.specs.items():
            value = values[name]
            if spec.type == "float_array" and len(value) == 0:
                node.declare_parameter(
                    name, Parameter.Type.DOUBLE_ARRAY, descriptor_for(spec, name in read_only)
                )
            else:
                node.declare_parameter(
                    name, value, descriptor_for(spec, name in read_only), ignore_override=True
                )
        self._pending: tuple[T, tuple[str, ...]] | None = None
        node.add_pre_set_parameters_callback(self._pre_set)
        node.add_on_set_parameters_callback(self._on_set)
        node.add_post_set_parameters_callback(self._post_set)

    def get(self, name: str) -> Any:
        return self.values[name]

    def _pre_set(self, params: list[Parameter]) -> list[Parameter]:
        out = []
        for p in params:
            spec = self.specs.get(p.name)
            if spec is not None and spec.type == "float" and p.type_ == Parameter.Type.INTEGER:
                out.append(Parameter(p.name, Parameter.Type.DOUBLE, float(p.value)))
            elif (
                spec is not None
                and spec.type == "float_array"
                and p.type_ == Parameter.Type.INTEGER_ARRAY
            ):
                out.append(
                    Parameter(p.name, Parameter.Type.DOUBLE_ARRAY, [float(v) for v in p.value])
                )
            else:
                out.append(p)
        return out

    def check_candidate(self, changes: Mapping[str, Any]) -> tuple[T, dict[str, Any]]:
        """Build the configuration with ``changes`` applied; raises :class:`DualStageError`."""
        candidate = dict(self.values)
        for name, value in changes.items():
            spec = self.specs.get(name)
            if spec is None:
                continue  # not ours (use_sim_time ...)
            value = _coerce(spec, value)
            reason = spec.check(value)
            if reason is not None:
                raise ConfigurationError(reason)
            candidate[name] = value
        return self._build(candidate), candidate

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        changes = {p.name: _plain(p.value) for p in params if p.name in self.specs}
        if not changes:
            return SetParametersResult(successful=True)
        try:
            config, candidate = self.check_candidate(changes)
        except DualStageError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        why = self._veto(tuple(changes)) if self._veto is not None else None
        if why is not None:
            return SetParametersResult(successful=False, reason=why)
        self._pending = (config, tuple(changes))
        self._candidate = candidate
        return SetParametersResult(successful=True)

    def _post_set(self, params: list[Parameter]) -> None:
        if self._pending is None:
            return
        config, names = self._pending
        self._pending = None
        self.values = self._candidate
        self.config = config
        if self._on_change is not None:
            self._on_change(config, names)


def _plain(value: Any) -> Any:
    """rclpy array values (array.array, numpy) -> list."""
    if isinstance(value, (str, bool, int, float)) or value is None:
        return value
    try:
        return list(value)
    except TypeError:
        return value
