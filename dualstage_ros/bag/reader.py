"""Read rosbag2 MCAP bags: a bag directory or a single ``.mcap`` file (ours or ``ros2 bag``'s).

Files are read linearly (:class:`mcap.stream_reader.StreamReader`, chunk CRCs checked), so a file
without summary (recorder killed) still yields every complete chunk: reading stops at the first
incomplete or corrupt record, which :func:`scan_file` reports. Messages are yielded in log-time
order per file (stable: equal log times keep their arrival order), files in bag order.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import yaml  # type: ignore[import-untyped]
from mcap.records import Channel, DataEnd, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from ..core.errors import InputError
from .format import parse_qos_profiles
from .writer import CONFIG_METADATA_KEY, CONFIG_METADATA_NAME

__all__ = [
    "BagContents",
    "BagInfo",
    "BagMessage",
    "FileScan",
    "TopicInfo",
    "bag_files",
    "bag_info",
    "iter_messages",
    "read_bag",
    "read_config_yaml",
    "scan_file",
]


class BagMessage(NamedTuple):
    """One raw message of a bag (CDR payload, times in integer nanoseconds)."""

    topic: str
    msgtype: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes


@dataclass
class TopicInfo:
    """A topic of a bag: type, message count, offered QoS (v9 mappings), type hash."""

    name: str
    msgtype: str
    message_count: int = 0
    offered_qos_profiles: list[dict[str, Any]] = field(default_factory=list)
    type_description_hash: str = ""
    serialization_format: str = "cdr"


@dataclass
class FileScan:
    """Everything a linear read of one ``.mcap`` file found."""

    path: Path
    profile: str = ""
    library: str = ""
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[tuple[int, int, int, int, bytes]] = field(default_factory=list)
    # (channel_id, log_time, publish_time, sequence, data)
    metadata: list[Metadata] = field(default_factory=list)
    complete: bool = False  # footer reached: the file was closed properly
    error: str = ""  # why reading stopped early (truncated / corrupt), "" if it did not


@dataclass
class BagInfo:
    """Summary of a bag, like ``ros2 bag info``."""

    path: Path
    files: list[Path]
    topics: dict[str, TopicInfo]
    message_count: int
    start_ns: int
    end_ns: int
    complete: bool
    errors: list[str]
    size_bytes: int
    compression: str
    config_yaml: str | None = None

    @property
    def duration_s(self) -> float:
        """``end - start`` [s] (log time)."""
        return (self.end_ns - self.start_ns) * 1e-9

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form."""
        return {
            "path": str(self.path),
            "files": [str(f) for f in self.files],
            "size_bytes": self.size_bytes,
            "compression": self.compression,
            "complete": self.complete,
            "errors": list(self.errors),
            "message_count": self.message_count,
            "start_ns": self.start_ns,
            "end_ns": self.end_ns,
            "duration_s": self.duration_s,
            "topics": {
                name: {
                    "type": t.msgtype,
                    "count": t.message_count,
                    "serialization_format": t.serialization_format,
                }
                for name, t in sorted(self.topics.items())
            },
        }

    def format(self) -> str:
        """Human-readable text in the style of ``ros2 bag info``."""
        lines = [
            f"Files:             {', '.join(f.name for f in self.files)}",
            f"Bag size:          {_human_size(self.size_bytes)}",
            "Storage id:        mcap",
            f"Compression:       {self.compression or 'none'}",
            f"Duration:          {self.duration_s:.9f}s",
            f"Start:             {_stamp(self.start_ns)}",
            f"End:               {_stamp(self.end_ns)}",
            f"Messages:          {self.message_count}",
            f"Complete:          {'yes' if self.complete else 'NO (run dualstage bag recover)'}",
        ]
        first = True
        for name, t in sorted(self.topics.items()):
            head = "Topic information: " if first else "                   "
            first = False
            lines.append(
                f"{head}Topic: {name} | Type: {t.msgtype} | Count: {t.message_count} | "
                f"Serialization Format: {t.serialization_format}"
            )
        if first:
            lines.append("Topic information: ")
        for err in self.errors:
            lines.append(f"Warning:           {err}")
        return "\n".join(lines)


def _human_size(n: int) -> str:
    size = float(n)
    for unit in ("B", "KiB", "MiB", "GiB"):
        if size < 1024.0 or unit == "GiB":
            return f"{size:.1f} {unit}" if unit != "B" else f"{n} B"
        size /= 1024.0
    return f"{n} B"  # pragma: no cover


def _stamp(ns: int) -> str:
    return f"{ns // 1_000_000_000}.{ns % 1_000_000_000:09d} ({ns * 1e-9:.6f} s)"


_INDEX = re.compile(r"_(\d+)\.mcap$")


def bag_files(path: str | Path) -> list[Path]:
    """Storage files of a bag: the file itself, or the directory's files in bag order.

    A directory's order is ``metadata.yaml``'s ``relative_file_paths`` when present (and
    existing), else the ``*.mcap`` files sorted by their ``_<index>`` suffix.
    """
    p = Path(path)
    if p.is_file():
        if p.suffix != ".mcap":
            raise InputError(f"bag {str(p)!r}: expected a bag directory or a .mcap file")
        return [p]
    if not p.is_dir():
        raise InputError(f"bag {str(p)!r}: no such bag directory or .mcap file")
    meta = p / "metadata.yaml"
    if meta.is_file():
        try:
            info = yaml.safe_load(meta.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
            rel = [p / Path(x).name for x in info.get("relative_file_paths", [])]
            if rel and all(f.is_file() for f in rel) and all(f.suffix == ".mcap" for f in rel):
                extra = sorted(set(p.glob("*.mcap")) - set(rel), key=_order)
                return rel + extra
        except (yaml.YAMLError, KeyError, TypeError, OSError):
            pass
    files = sorted(p.glob("*.mcap"), key=_order)
    if not files:
        raise InputError(f"bag {str(p)!r}: expected .mcap files in the bag directory, found none")
    return files


def _order(f: Path) -> tuple[int, str]:
    m = _INDEX.search(f.name)
    return (int(m.group(1)) if m else -1, f.name)


def scan_file(path: str | Path, keep_messages: bool = True) -> FileScan:
    """Read one ``.mcap`` file linearly up to its end or its first incomplete/corrupt record."""
    p = Path(path)
    scan = FileScan(p)
    try:
        with open(p, "rb") as fh:
            reader = StreamReader(fh, validate_crcs=True, record_size_limit=None)
            for rec in reader.records:
                if isinstance(rec, Message):
                    if keep_messages:
                        scan.messages.append(
                            (rec.channel_id, rec.log_time, rec.publish_time, rec.sequence, rec.data)
                        )
                    else:
                        scan.messages.append((rec.channel_id, rec.log_time, 0, 0, b""))
                elif isinstance(rec, Channel):
                    scan.channels.setdefault(rec.id, rec)
                elif isinstance(rec, Schema):
                    scan.schemas.setdefault(rec.id, rec)
                elif isinstance(rec, Metadata):
                    scan.metadata.append(rec)
                elif isinstance(rec, Header):
                    scan.profile, scan.library = rec.profile, rec.library
                elif isinstance(rec, DataEnd):
                    scan.complete = True  # the summary follows: nothing new in it
                    break
                elif isinstance(rec, Footer):
                    scan.complete = True
                    break
    except Exception as exc:  # truncated or corrupt tail: keep what was complete
        scan.complete = False
        scan.error = f"{p.name}: stopped reading at an incomplete or corrupt record ({exc!r})"
    return scan


def _topic_type(scan: FileScan, cid: int) -> tuple[str, str]:
    ch = scan.channels[cid]
    schema = scan.schemas.get(ch.schema_id)
    return ch.topic, (schema.name if schema is not None else "")


def iter_messages(
    path: str | Path, topics: Iterable[str] | None = None, log_time_order: bool = True
) -> Iterator[BagMessage]:
    """Raw messages of a bag (directory or ``.mcap``), optionally only ``topics``.

    Topic names are compared as stored (absolute, e.g. ``/joint_states``); a name given without
    the leading ``/`` matches too.
    """
    wanted: set[str] | None = None
    if topics is not None:
        wanted = set()
        for t in topics:
            wanted.add(t)
            wanted.add(t if t.startswith("/") else "/" + t)
    for f in bag_files(path):
        scan = scan_file(f)
        keep: dict[int, tuple[str, str]] = {}
        for cid in scan.channels:
            tt = _topic_type(scan, cid)
            if wanted is None or tt[0] in wanted:
                keep[cid] = tt
        rows = scan.messages
        if log_time_order:
            rows = sorted(rows, key=lambda r: r[1])
        for cid, log_t, pub_t, _seq, data in rows:
            found = keep.get(cid)
            if found is not None:
                yield BagMessage(found[0], found[1], log_t, pub_t, data)


@dataclass
class BagContents:
    """One linear read of a whole bag: messages (log-time order per file), types, config."""

    messages: list[BagMessage]
    topic_types: dict[str, str]
    config_yaml: str | None


def read_bag(
    path: str | Path, select: Callable[[dict[str, str]], Iterable[str]] | None = None
) -> BagContents:
    """Read the bag at ``path`` once; ``select(topic_types)`` picks the topics to keep."""
    scans = [scan_file(f) for f in bag_files(path)]
    types: dict[str, str] = {}
    config: str | None = None
    for scan in scans:
        for cid in sorted(scan.channels):
            name, tp = _topic_type(scan, cid)
            types.setdefault(name, tp)
        for md in scan.metadata:
            if config is None and md.name == CONFIG_METADATA_NAME:
                config = md.metadata.get(CONFIG_METADATA_KEY)
    keep_names = set(types) if select is None else set(select(types))
    messages: list[BagMessage] = []
    for scan in scans:
        keep = {
            cid: _topic_type(scan, cid)
            for cid in scan.channels
            if scan.channels[cid].topic in keep_names
        }
        for cid, log_t, pub_t, _seq, data in sorted(scan.messages, key=lambda r: r[1]):
            tt = keep.get(cid)
            if tt is not None:
                messages.append(BagMessage(tt[0], tt[1], log_t, pub_t, data))
    return BagContents(messages, types, config)


def read_config_yaml(path: str | Path) -> str | None:
    """The run configuration stored by the launcher (metadata ``dualstage_config``/``yaml``)."""
    for f in bag_files(path):
        for md in scan_file(f, keep_messages=False).metadata:
            if md.name == CONFIG_METADATA_NAME and CONFIG_METADATA_KEY in md.metadata:
                return md.metadata[CONFIG_METADATA_KEY]
    return None


def bag_info(path: str | Path) -> BagInfo:
    """Topics, types, counts, start/end/duration of a bag, from reading its files.

    Counts are those of the messages actually readable (after a crash: the complete chunks), so
    they may be lower than an out-of-date ``metadata.yaml``.
    """
    files = bag_files(path)
    topics: dict[str, TopicInfo] = {}
    start: int | None = None
    end = 0
    total = 0
    complete = True
    errors: list[str] = []
    compression: set[str] = set()
    config: str | None = None
    for f in files:
        scan = scan_file(f, keep_messages=False)
        complete = complete and scan.complete
        if scan.error:
            errors.append(scan.error)
        for md in scan.metadata:
            if md.name == CONFIG_METADATA_NAME and config is None:
                config = md.metadata.get(CONFIG_METADATA_KEY)
        for ch in scan.channels.values():
            schema = scan.schemas.get(ch.schema_id)
            ti = topics.get(ch.topic)
            if ti is None:
                topics[ch.topic] = TopicInfo(
                    name=ch.topic,
                    msgtype=schema.name if schema is not None else "",
                    offered_qos_profiles=parse_qos_profiles(
                        ch.metadata.get("offered_qos_profiles", "")
                    ),
                    type_description_hash=ch.metadata.get("topic_type_hash", ""),
                    serialization_format=ch.message_encoding,
                )
        for cid, log_t, _p, _s, _d in scan.messages:
            chan = scan.channels.get(cid)
            if chan is None:
                continue
            topics[chan.topic].message_count += 1
            total += 1
            start = log_t if start is None else min(start, log_t)
            end = max(end, log_t)
        compression |= _chunk_compressions(f)
    return BagInfo(
        path=Path(path),
        files=files,
        topics=topics,
        message_count=total,
        start_ns=start or 0,
        end_ns=end if start is not None else 0,
        complete=complete,
        errors=errors,
        size_bytes=sum(f.stat().st_size for f in files),
        compression=",".join(sorted(c for c in compression if c)) or "none",
        config_yaml=config,
    )


def _chunk_compressions(path: Path) -> set[str]:
    out: set[str] = set()
    try:
        with open(path, "rb") as fh:
            reader = StreamReader(fh, emit_chunks=True)
            from mcap.records import Chunk

            for rec in reader.records:
                if isinstance(rec, Chunk):
                    out.add(rec.compression)
                elif isinstance(rec, DataEnd):
                    break
    except Exception:
        pass
    return out
