"""Message definitions and type hashes from the installed interface files (the ament index).

rosbag2 stores, for every topic type, the *full concatenated definition*: the text of the type's
``.msg`` file, then for each dependency (depth first, dependencies of one file in sorted order,
each type once) a newline, a line of 80 ``=``, a line ``MSG: pkg/Type`` and that type's ``.msg``
text. Files are found as ``<prefix>/share/<pkg>/msg/<Type>.msg`` for the prefixes of
``AMENT_PREFIX_PATH`` (what ``ament_index_python.get_package_share_directory`` resolves), never from
hard-coded text. The type description hash (``RIHS01_...``) comes from the ``<Type>.json`` that
rosidl installs beside the ``.msg``.

Pure standard library (no rclpy): usable by the recorder, the recover tool and the tests.
"""

from __future__ import annotations

import json
import os
import re
from functools import lru_cache
from pathlib import Path

from ..core.errors import InputError

__all__ = [
    "DELIMITER",
    "MessageDefinitionError",
    "full_definition",
    "interface_file",
    "normalize_type",
    "short_type",
    "type_hash",
]

DELIMITER = "=" * 80

#: field type at the start of a line ("pkg/Type", "Type", "float64[3]" ...), as rosbag2 parses it
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_PRIMITIVES = frozenset(
    {"bool", "byte", "char", "float32", "float64", "string"}
    | {"int8", "uint8", "int16", "uint16", "int32", "uint32", "int64", "uint64"}
)
_NAME = r"[a-zA-Z][a-zA-Z0-9_]*"
_TYPE_2 = re.compile(rf"^({_NAME})/({_NAME})$")
_TYPE_3 = re.compile(rf"^({_NAME})/({_NAME})/({_NAME})$")


class MessageDefinitionError(InputError):
    """A message type name is malformed or its interface file is not installed."""


def _split(msgtype: str) -> tuple[str, str, str]:
    m3 = _TYPE_3.match(msgtype)
    if m3:
        return m3.group(1), m3.group(2), m3.group(3)
    m2 = _TYPE_2.match(msgtype)
    if m2:
        return m2.group(1), "msg", m2.group(2)
    raise MessageDefinitionError(f"message type {msgtype!r}: expected 'pkg/msg/Type' or 'pkg/Type'")


def normalize_type(msgtype: str) -> str:
    """``pkg/Type`` or ``pkg/msg/Type`` -> ``pkg/msg/Type`` (the name rosbag2 stores)."""
    pkg, ns, name = _split(msgtype)
    return f"{pkg}/{ns}/{name}"


def short_type(msgtype: str) -> str:
    """``pkg/msg/Type`` -> ``pkg/Type`` (the name used after ``MSG:`` in a definition)."""
    pkg, ns, name = _split(msgtype)
    return f"{pkg}/{name}" if ns == "msg" else f"{pkg}/{ns}/{name}"


def _prefixes() -> list[Path]:
    raw = os.environ.get("AMENT_PREFIX_PATH", "")
    return [Path(p) for p in raw.split(os.pathsep) if p]


def interface_file(msgtype: str, ext: str = ".msg") -> Path:
    """Path of the installed interface file of ``msgtype`` (first prefix of the ament index)."""
    pkg, ns, name = _split(msgtype)
    prefixes = _prefixes()
    for prefix in prefixes:
        marker = prefix / "share" / "ament_index" / "resource_index" / "packages" / pkg
        candidate = prefix / "share" / pkg / ns / f"{name}{ext}"
        if marker.exists() and candidate.is_file():
            return candidate
    for prefix in prefixes:  # packages installed without an index marker
        candidate = prefix / "share" / pkg / ns / f"{name}{ext}"
        if candidate.is_file():
            return candidate
    raise MessageDefinitionError(
        f"message type {msgtype!r}: no {ns}/{name}{ext} of package {pkg!r} under "
        f"AMENT_PREFIX_PATH={os.environ.get('AMENT_PREFIX_PATH', '')!r}"
    )


def _dependencies(text: str, package: str) -> list[str]:
    """Sorted ``pkg/Type`` names of the non-primitive field types of one ``.msg`` text."""
    deps: set[str] = set()
    for m in _FIELD_TYPE.finditer(text):
        tp = m.group(1)
        if tp in _PRIMITIVES:
            continue
        deps.add(tp if "/" in tp else f"{package}/{tp}")
    return sorted(deps)


@lru_cache(maxsize=256)
def _read(msgtype: str) -> str:
    return interface_file(msgtype).read_text(encoding="utf-8")


@lru_cache(maxsize=256)
def full_definition(msgtype: str) -> str:
    """The concatenated ``ros2msg`` definition of ``msgtype`` exactly as rosbag2 builds it."""
    seen: set[str] = set()

    def expand(tp: str, depth: int) -> str:
        if depth <= 0:
            raise MessageDefinitionError(f"message type {msgtype!r}: dependencies nest too deep")
        pkg, _, _ = _split(tp)
        text = _read(short_type(tp))
        for dep in _dependencies(text, pkg):
            if dep in seen:
                continue
            seen.add(dep)
            text += f"\n{DELIMITER}\nMSG: {dep}\n" + expand(dep, depth - 1)
        return text

    return expand(short_type(msgtype), 50)


@lru_cache(maxsize=256)
def type_hash(msgtype: str) -> str:
    """``RIHS01_...`` type description hash of ``msgtype`` ("" when rosidl left no .json)."""
    try:
        path = interface_file(msgtype, ".json")
    except MessageDefinitionError:
        return ""
    full = normalize_type(msgtype)
    data = json.loads(path.read_text(encoding="utf-8"))
    for item in data.get("type_hashes", []):
        if item.get("type_name") == full:
            return str(item.get("hash_string", ""))
    return ""
