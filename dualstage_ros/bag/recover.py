"""Rebuild a valid bag after the recorder was killed (``dualstage bag recover PATH``).

After SIGKILL (or power loss of the process) the last ``.mcap`` file has no summary and may end
in a partial chunk, and ``metadata.yaml`` is missing or out of date. :func:`recover` reads every
file linearly, keeps every complete record (schemas, channels, metadata and the messages of every
complete, CRC-valid chunk), rewrites each incomplete file with a fresh summary, statistics, chunk
and message indexes and a ``rosbag2`` metadata record, and writes ``metadata.yaml`` from what was
actually read. The damaged original is kept beside as ``<file>.mcap.damaged``. Complete files are
left as they are. What is lost: the messages of the last, unfinished chunk (<= the recorder's
``chunk_interval_s`` of data).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from mcap.writer import CompressionType, Writer

from ..core.errors import InputError
from .format import (
    FileStats,
    TopicStats,
    bag_metadata,
    dump_yaml,
    parse_qos_profiles,
    write_metadata_yaml,
)
from .reader import FileScan, bag_files, scan_file
from .writer import _library

__all__ = ["RecoverReport", "recover", "recover_report"]


@dataclass
class RecoverReport:
    """What :func:`recover_report` did: files rewritten, messages kept per file."""

    path: Path
    rewritten: list[Path]
    kept_messages: int
    errors: list[str]


def _rewrite(scan: FileScan, target: Path, serialized_metadata: str) -> None:
    """Write the complete records of ``scan`` to a new, finished file ``target``."""
    with open(target, "xb") as fh:
        w = Writer(fh, chunk_size=256 * 1024, compression=CompressionType.ZSTD)
        w.start(profile=scan.profile or "ros2", library=scan.library or _library())
        sid_map = {
            sid: w.register_schema(s.name, s.encoding, s.data)
            for sid, s in sorted(scan.schemas.items())
        }
        cid_map = {
            cid: w.register_channel(
                c.topic, c.message_encoding, sid_map.get(c.schema_id, 0), dict(c.metadata)
            )
            for cid, c in sorted(scan.channels.items())
        }
        for md in scan.metadata:
            if md.name != "rosbag2":
                w.add_metadata(md.name, dict(md.metadata))
        for cid, log_t, pub_t, seq, data in scan.messages:
            if cid in cid_map:
                w.add_message(cid_map[cid], log_t, data, pub_t, seq)
        w.flush()  # type: ignore[no-untyped-call]
        w.add_metadata("rosbag2", {"serialized_metadata": serialized_metadata})
        w.finish()  # type: ignore[no-untyped-call]
        fh.flush()
        os.fsync(fh.fileno())


def _stats(scan: FileScan, name: str) -> FileStats:
    times = [m[1] for m in scan.messages if m[0] in scan.channels]
    if not times:
        return FileStats(name)
    return FileStats(name, min(times), max(times) - min(times), len(times))


def _topic(scan: FileScan, cid: int) -> TopicStats:
    ch = scan.channels[cid]
    schema = scan.schemas.get(ch.schema_id)
    return TopicStats(
        name=ch.topic,
        msgtype=schema.name if schema is not None else "",
        offered_qos_profiles=parse_qos_profiles(ch.metadata.get("offered_qos_profiles", "")),
        type_description_hash=ch.metadata.get("topic_type_hash", ""),
        serialization_format=ch.message_encoding,
    )


def recover(path: str | Path) -> Path:
    """Recover the bag at ``path`` (directory or single ``.mcap``) in place; returns its path.

    For a directory, ``metadata.yaml`` is (re)written. For a single file, the file itself is
    rebuilt. Raises :class:`InputError` if nothing readable is found.
    """
    return recover_report(path).path


def recover_report(path: str | Path) -> RecoverReport:
    """:func:`recover` returning what was done."""
    p = Path(path)
    scans: list[FileScan] = []
    errors: list[str] = []
    for f in bag_files(p):
        scan = scan_file(f)
        if not scan.channels and not scan.messages and not scan.complete:
            errors.append(scan.error or f"{f.name}: empty")
            continue  # nothing usable (e.g. killed before the first chunk was written)
        scans.append(scan)
    if not scans:
        raise InputError(f"bag {str(p)!r}: nothing readable to recover ({'; '.join(errors)})")
    file_stats = [_stats(s, s.path.name) for s in scans]
    topics: dict[str, TopicStats] = {}
    for scan in scans:
        for cid in sorted(scan.channels):
            topics.setdefault(scan.channels[cid].topic, _topic(scan, cid))
        for cid, _lt, _pt, _sq, _d in scan.messages:
            ch = scan.channels.get(cid)
            if ch is not None:
                topics[ch.topic].message_count += 1
    meta = bag_metadata(file_stats, list(topics.values()))
    serialized = dump_yaml(meta)
    rewritten: list[Path] = []
    for scan in scans:
        if scan.complete:
            continue
        f = scan.path
        errors.append(scan.error or f"{f.name}: no summary")
        tmp = f.with_name(f.name + ".recovering")
        if tmp.exists():
            tmp.unlink()
        _rewrite(scan, tmp, serialized)
        os.replace(f, f.with_name(f.name + ".damaged"))
        os.replace(tmp, f)
        rewritten.append(f)
    if p.is_dir():
        write_metadata_yaml(p, meta)
    return RecoverReport(p, rewritten, sum(s.message_count for s in file_stats), errors)
