"""Declarative parameter specs on frozen dataclasses (the project's generate_parameter_library).

Every configuration object of the core is a frozen dataclass whose fields are declared with
:func:`param` (scalars) or as nested config dataclasses. The metadata (description, unit, range,
choices) is the single source for

- validation at construction (:func:`validate`, called from ``__post_init__``),
- ROS 2 parameter descriptors (``dualstage_ros.params`` flattens the specs with :func:`flat_specs`),
- YAML loading for the offline simulator (:func:`from_flat`), with the same dotted names the nodes
  use (``observer.q_cutoff_hz``, ``coarse.friction.coulomb`` ...).

Supported field types: ``float``, ``int``, ``bool``, ``str`` and ``tuple[float, ...]``.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, TypeVar

from .errors import ConfigurationError

__all__ = ["ParamSpec", "flat_specs", "from_flat", "param", "replace_flat", "to_flat", "validate"]

T = TypeVar("T")

_META_KEY = "dualstage"


@dataclass(frozen=True)
class ParamSpec:
    """One scalar parameter: dotted name, type, default, description and allowed range.

    ``lo``/``hi`` are inclusive bounds unless ``lo_open``/``hi_open``; ``choices`` restricts
    strings. For ``tuple[float, ...]`` fields the range applies to every element.
    """

    name: str
    type: str  # "float" | "int" | "bool" | "str" | "float_array"
    default: Any
    description: str
    unit: str = ""
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple[str, ...] = ()

    def range_text(self) -> str:
        """Human-readable allowed range, e.g. ``"a finite value in (0, 1]"``."""
        if self.type == "bool":
            return "true or false"
        if self.choices:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        if self.type == "str":
            return "a string"
        lo, hi = self.lo, self.hi
        kind = "an integer" if self.type == "int" else "a finite value"
        prefix = "finite values" if self.type == "float_array" else kind
        if self.type == "float_array":
            prefix = "a list of finite values"
        if lo is None and hi is None:
            text = prefix
        elif hi is None:
            text = f"{prefix} {'>' if self.lo_open else '>='} {_fmt(lo)}"
        elif lo is None:
            text = f"{prefix} {'<' if self.hi_open else '<='} {_fmt(hi)}"
        else:
            left = "(" if self.lo_open else "["
            right = ")" if self.hi_open else "]"
            text = f"{prefix} in {left}{_fmt(lo)}, {_fmt(hi)}{right}"
        return text + (f" [{self.unit}]" if self.unit else "")

    def check(self, value: Any) -> str | None:
        """Return ``None`` if ``value`` is allowed, else a reason naming this parameter."""
        ok = True
        if self.type == "bool":
            ok = isinstance(value, bool)
        elif self.type == "str":
            ok = isinstance(value, str) and (not self.choices or value in self.choices)
        elif self.type == "int":
            ok = isinstance(value, int) and not isinstance(value, bool) and self._in_range(value)
        elif self.type == "float":
            ok = _is_number(value) and self._in_range(float(value))
        elif self.type == "float_array":
            ok = isinstance(value, (list, tuple)) and all(
                _is_number(v) and self._in_range(float(v)) for v in value
            )
        if ok:
            return None
        return f"{self.name} = {value!r}: expected {self.range_text()}"

    def _in_range(self, v: float) -> bool:
        if not math.isfinite(v):
            return False
        if self.lo is not None and (v <= self.lo if self.lo_open else v < self.lo):
            return False
        return not (self.hi is not None and (v >= self.hi if self.hi_open else v > self.hi))


def _fmt(v: float | None) -> str:
    return f"{v:g}"


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def param(
    default: Any,
    description: str,
    *,
    unit: str = "",
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
    choices: Sequence[str] = (),
) -> Any:
    """Declare a scalar config field with its description, unit and allowed range."""
    meta = {
        _META_KEY: {
            "description": description,
            "unit": unit,
            "lo": lo,
            "hi": hi,
            "lo_open": lo_open,
            "hi_open": hi_open,
            "choices": tuple(choices),
        }
    }
    return field(default=default, metadata=meta)


def _type_name(tp: Any) -> str:
    if tp is bool:
        return "bool"
    if tp is int:
        return "int"
    if tp is float:
        return "float"
    if tp is str:
        return "str"
    if typing.get_origin(tp) is tuple:
        return "float_array"
    raise TypeError(f"unsupported config field type {tp!r}")


def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def flat_specs(cls: type, prefix: str = "") -> dict[str, ParamSpec]:
    """All scalar parameters of config dataclass ``cls`` by dotted name (nested configs recursed).

    Defaults are those of ``cls()``, so nested ``default_factory`` values are reported correctly.
    """
    specs = _flat_specs(cls, prefix)
    defaults = to_flat(cls(), prefix)
    return {k: dataclasses.replace(v, default=_as_param(defaults[k])) for k, v in specs.items()}


def _as_param(v: Any) -> Any:
    return list(v) if isinstance(v, tuple) else v


def _flat_specs(cls: type, prefix: str = "") -> dict[str, ParamSpec]:
    out: dict[str, ParamSpec] = {}
    hints = _hints(cls)
    for f in dataclasses.fields(cls):
        name = prefix + f.name
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp):
            out.update(_flat_specs(typing.cast(type, tp), name + "."))
            continue
        meta = f.metadata.get(_META_KEY)
        if meta is None:
            raise TypeError(f"{cls.__name__}.{f.name} is not declared with param()")
        out[name] = ParamSpec(
            name=name,
            type=_type_name(tp),
            default=f.default,
            description=meta["description"],
            unit=meta["unit"],
            lo=meta["lo"],
            hi=meta["hi"],
            lo_open=meta["lo_open"],
            hi_open=meta["hi_open"],
            choices=meta["choices"],
        )
    return out


def validate(obj: Any, prefix: str = "") -> None:
    """Check every scalar field of ``obj`` against its spec; raise :class:`ConfigurationError`.

    Call from ``__post_init__``. Nested config fields validate themselves on construction, so only
    this object's scalars are checked here. ``prefix`` names the object in messages.
    """
    cls = type(obj)
    hints = _hints(cls)
    for f in dataclasses.fields(cls):
        if dataclasses.is_dataclass(hints[f.name]):
            continue
        spec = flat_specs_one(cls, f.name, prefix)
        reason = spec.check(getattr(obj, f.name))
        if reason is not None:
            raise ConfigurationError(reason)


def flat_specs_one(cls: type, field_name: str, prefix: str = "") -> ParamSpec:
    """Spec of one scalar field of ``cls``."""
    f = next(f for f in dataclasses.fields(cls) if f.name == field_name)
    meta = f.metadata[_META_KEY]
    return ParamSpec(
        name=prefix + f.name,
        type=_type_name(_hints(cls)[f.name]),
        default=f.default,
        description=meta["description"],
        unit=meta["unit"],
        lo=meta["lo"],
        hi=meta["hi"],
        lo_open=meta["lo_open"],
        hi_open=meta["hi_open"],
        choices=meta["choices"],
    )


def to_flat(obj: Any, prefix: str = "") -> dict[str, Any]:
    """Flatten a config object to ``{dotted_name: value}`` (tuples become lists)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            out.update(to_flat(v, prefix + f.name + "."))
        else:
            out[prefix + f.name] = list(v) if isinstance(v, tuple) else v
    return out


def from_flat(cls: type[T], values: Mapping[str, Any], prefix: str = "", strict: bool = True) -> T:
    """Build ``cls`` from dotted names; missing names keep their defaults.

    With ``strict``, a name under ``prefix`` that is not a field raises :class:`ConfigurationError`
    (a typo in a YAML file must not be silently ignored). Ints are accepted for float fields.
    """
    specs = flat_specs(cls, prefix)
    if strict:
        unknown = sorted(k for k in values if k.startswith(prefix) and k not in specs)
        if unknown:
            raise ConfigurationError(
                f"unknown parameter(s) {', '.join(unknown)}; expected one of: {', '.join(specs)}"
            )
    # start from the defaults of cls() so that nested configs built by a default_factory (e.g.
    # PlantConfig.fine, the perturbation set) keep their values when the names are missing
    merged: dict[str, Any] = {k: spec.default for k, spec in specs.items()}
    merged.update(values)
    return _build(cls, merged, prefix)


def _build(cls: type[T], values: Mapping[str, Any], prefix: str) -> T:
    hints = _hints(cls)
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(typing.cast(Any, cls)):
        name = prefix + f.name
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp):
            kwargs[f.name] = _build(typing.cast(type, tp), values, name + ".")
        elif name in values:
            v = values[name]
            kind = _type_name(tp)
            if kind == "float" and _is_number(v):
                v = float(v)
            elif kind == "float_array" and isinstance(v, (list, tuple)):
                v = tuple(float(x) if _is_number(x) else x for x in v)
            kwargs[f.name] = v
    try:
        return cls(**kwargs)
    except ConfigurationError as exc:
        if getattr(exc, "qualified", False) or not prefix:
            raise
        err = ConfigurationError(prefix + str(exc))
        err.qualified = True  # type: ignore[attr-defined]
        raise err from None


def replace_flat(obj: T, values: Mapping[str, Any], prefix: str = "") -> T:
    """Return a copy of config ``obj`` with the dotted-name ``values`` changed (validated)."""
    merged = to_flat(obj, prefix)
    merged.update(values)
    return from_flat(type(obj), merged, prefix)
