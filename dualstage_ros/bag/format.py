"""rosbag2 (Jazzy) bag layout: ``metadata.yaml`` version 9 and the QoS profile YAML.

A bag is a directory ``<name>/`` with ``metadata.yaml`` and ``<name>_0.mcap``, ``<name>_1.mcap``
... (one per split). ``metadata.yaml`` holds one mapping ``rosbag2_bagfile_information`` with the
fields rosbag2_storage's YAML serialization writes for version 9: ``version``,
``storage_identifier`` (``mcap``), ``duration.nanoseconds``,
``starting_time.nanoseconds_since_epoch``, ``message_count``, ``topics_with_message_count`` (each
``topic_metadata`` {name, type, serialization_format, offered_qos_profiles (a list), and
``type_description_hash``} + ``message_count``), ``compression_format`` / ``compression_mode``
(empty: MCAP compresses chunks internally), ``relative_file_paths``, ``files`` (path,
starting_time, duration, message_count), ``custom_data`` and ``ros_distro``.

QoS profiles (version 9) use the policy names as strings (``keep_last``, ``reliable``,
``volatile``, ``automatic``) and durations as ``{sec, nsec}``; "infinite" is
``{sec: 9223372036, nsec: 854775807}`` (RMW_DURATION_INFINITE). The same list, dumped as a YAML
string, is the MCAP channel metadata ``offered_qos_profiles``.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml  # type: ignore[import-untyped]

__all__ = [
    "INFINITE_DURATION",
    "METADATA_VERSION",
    "FileStats",
    "TopicStats",
    "bag_metadata",
    "dump_metadata_yaml",
    "dump_yaml",
    "parse_qos_profiles",
    "qos_profile",
    "qos_profiles_yaml",
    "write_metadata_yaml",
]

METADATA_VERSION = 9
INFINITE_DURATION = {"sec": 9223372036, "nsec": 854775807}


class _NoAliasDumper(yaml.SafeDumper):  # type: ignore[misc]
    """Safe dumper that never writes anchors/aliases (yaml-cpp style output)."""

    def ignore_aliases(self, data: Any) -> bool:
        return True


def dump_yaml(data: Any) -> str:
    """Block-style YAML without anchors, keys in insertion order."""
    text: str = yaml.dump(
        data, Dumper=_NoAliasDumper, sort_keys=False, default_flow_style=False, width=1 << 20
    )
    return text


_HISTORY = ("system_default", "keep_last", "keep_all", "unknown")
_RELIABILITY = ("system_default", "reliable", "best_effort", "unknown", "best_available")
_DURABILITY = ("system_default", "transient_local", "volatile", "unknown", "best_available")
_LIVELINESS = (
    "system_default",
    "automatic",
    "deprecated",  # RMW_QOS_POLICY_LIVELINESS_MANUAL_BY_NODE (removed)
    "manual_by_topic",
    "unknown",
    "best_available",
)


def _policy(value: Any, names: Sequence[str]) -> str:
    """An rmw policy as its rosbag2 v9 string (accepts the enum value, its int or a string)."""
    if isinstance(value, str):
        return value.lower()
    v = int(getattr(value, "value", value))
    return names[v] if 0 <= v < len(names) else "unknown"


def _duration(value: Any) -> dict[str, int]:
    """A duration (ns int, ``{sec, nsec}`` dict or an object with ``nanoseconds``) as sec/nsec."""
    if isinstance(value, Mapping):
        return {"sec": int(value["sec"]), "nsec": int(value["nsec"])}
    ns = int(getattr(value, "nanoseconds", value))
    if ns <= 0:
        return {"sec": 0, "nsec": 0}
    if ns >= 9223372036854775807:
        return dict(INFINITE_DURATION)
    sec, nsec = divmod(ns, 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def qos_profile(
    history: Any = "keep_last",
    depth: int = 10,
    reliability: Any = "reliable",
    durability: Any = "volatile",
    deadline: Any = 0,
    lifespan: Any = 0,
    liveliness: Any = "automatic",
    liveliness_lease_duration: Any = 0,
    avoid_ros_namespace_conventions: bool = False,
) -> dict[str, Any]:
    """One QoS profile as the rosbag2 v9 mapping (key order as rosbag2 writes it).

    Policies may be rclpy enums, their integer values or the v9 strings; durations integer
    nanoseconds (0 = unspecified), rclpy ``Duration`` or ``{sec, nsec}``.
    """
    return {
        "history": _policy(history, _HISTORY),
        "depth": int(depth),
        "reliability": _policy(reliability, _RELIABILITY),
        "durability": _policy(durability, _DURABILITY),
        "deadline": _duration(deadline),
        "lifespan": _duration(lifespan),
        "liveliness": _policy(liveliness, _LIVELINESS),
        "liveliness_lease_duration": _duration(liveliness_lease_duration),
        "avoid_ros_namespace_conventions": bool(avoid_ros_namespace_conventions),
    }


def qos_profiles_yaml(profiles: Sequence[Mapping[str, Any]]) -> str:
    """The profiles as the YAML text of the MCAP channel metadata ``offered_qos_profiles``."""
    if not profiles:
        return "[]"
    return dump_yaml([dict(p) for p in profiles]).rstrip("\n")


def parse_qos_profiles(text: str | Sequence[Mapping[str, Any]] | None) -> list[dict[str, Any]]:
    """Inverse of :func:`qos_profiles_yaml`; also reads version <= 8 integer policies."""
    if not text:
        return []
    items = yaml.safe_load(text) if isinstance(text, str) else text
    if not isinstance(items, list):
        return []
    out: list[dict[str, Any]] = []
    for item in items:
        if not isinstance(item, Mapping):
            continue
        out.append(
            qos_profile(
                history=item.get("history", "keep_last"),
                depth=int(item.get("depth", 10) or 0),
                reliability=item.get("reliability", "reliable"),
                durability=item.get("durability", "volatile"),
                deadline=item.get("deadline", 0),
                lifespan=item.get("lifespan", 0),
                liveliness=item.get("liveliness", "automatic"),
                liveliness_lease_duration=item.get("liveliness_lease_duration", 0),
                avoid_ros_namespace_conventions=bool(
                    item.get("avoid_ros_namespace_conventions", False)
                ),
            )
        )
    return out


@dataclass
class TopicStats:
    """One topic of a bag: name, type, QoS offers, hash and message count."""

    name: str
    msgtype: str
    offered_qos_profiles: list[dict[str, Any]] = field(default_factory=list)
    type_description_hash: str = ""
    serialization_format: str = "cdr"
    message_count: int = 0


@dataclass
class FileStats:
    """One storage file of a bag (relative path, first log time, duration, count)."""

    path: str
    starting_time_ns: int = 0
    duration_ns: int = 0
    message_count: int = 0


def bag_metadata(
    files: Sequence[FileStats],
    topics: Sequence[TopicStats],
    custom_data: Mapping[str, str] | None = None,
    ros_distro: str = "jazzy",
) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping (version 9) of a bag."""
    with_msgs = [f for f in files if f.message_count > 0]
    start = min((f.starting_time_ns for f in with_msgs), default=0)
    end = max((f.starting_time_ns + f.duration_ns for f in with_msgs), default=start)
    return {
        "version": METADATA_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": int(end - start)},
        "starting_time": {"nanoseconds_since_epoch": int(start)},
        "message_count": int(sum(f.message_count for f in files)),
        "topics_with_message_count": [
            {
                "topic_metadata": {
                    "name": t.name,
                    "type": t.msgtype,
                    "serialization_format": t.serialization_format,
                    "offered_qos_profiles": [dict(p) for p in t.offered_qos_profiles],
                    "type_description_hash": t.type_description_hash,
                },
                "message_count": int(t.message_count),
            }
            for t in topics
        ],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [f.path for f in files],
        "files": [
            {
                "path": f.path,
                "starting_time": {"nanoseconds_since_epoch": int(f.starting_time_ns)},
                "duration": {"nanoseconds": int(f.duration_ns)},
                "message_count": int(f.message_count),
            }
            for f in files
        ],
        "custom_data": dict(custom_data) if custom_data else None,
        "ros_distro": ros_distro,
    }


def dump_metadata_yaml(info: Mapping[str, Any]) -> str:
    """``metadata.yaml`` text of a ``rosbag2_bagfile_information`` mapping."""
    return dump_yaml({"rosbag2_bagfile_information": dict(info)})


def write_metadata_yaml(bag_dir: Path, info: Mapping[str, Any]) -> Path:
    """Write ``<bag_dir>/metadata.yaml`` atomically (temp file + rename); returns its path."""
    path = bag_dir / "metadata.yaml"
    tmp = bag_dir / ".metadata.yaml.tmp"
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(dump_metadata_yaml(info))
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    return path
