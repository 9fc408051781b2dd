"""rosbag2-compatible MCAP bag writer (no rclpy, no deserialization).

:class:`BagWriter` writes a bag directory as Jazzy's ``ros2 bag record -s mcap`` does: profile
``ros2``; per type a schema (encoding ``ros2msg``, the full concatenated definition from the
installed ``.msg`` files, see :mod:`.msgdefs`); per topic a channel (message encoding ``cdr``,
metadata ``offered_qos_profiles`` and ``topic_type_hash``); messages with log time (receive
time) and publish time [ns]; chunked, chunk compression ``none`` / ``zstd`` / ``lz4``; on close of
every file a metadata record ``rosbag2`` (key ``serialized_metadata``: the bag's metadata YAML) and
the summary (schemas, channels, statistics, chunk/metadata indexes); ``metadata.yaml`` beside.

Crash safety: a chunk is finished and handed to the kernel (``flush``) when it holds
``chunk_size`` bytes, or ``chunk_interval_s`` after its first message (wall clock, checked on
every write and by :meth:`BagWriter.poll`), or when its log-time span reaches
``chunk_interval_s``. After a SIGKILL the file therefore holds every complete chunk, and at most
the last ``chunk_interval_s`` of data is lost; :func:`dualstage_ros.bag.recover` rebuilds the
summary and ``metadata.yaml``.

Splitting: a new file ``<name>_<i>.mcap`` starts when the current one exceeds ``max_bag_size``
bytes or spans ``max_bag_duration_s`` of log time (0 = never), as rosbag2's ``-b`` / ``-d``.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib.metadata import version as _pkg_version
from pathlib import Path
from typing import IO, Any

from mcap.writer import CompressionType, Writer

from ..core.errors import ConfigurationError
from .format import (
    FileStats,
    TopicStats,
    bag_metadata,
    dump_yaml,
    qos_profiles_yaml,
    write_metadata_yaml,
)
from .msgdefs import full_definition, normalize_type, type_hash

__all__ = ["COMPRESSIONS", "CONFIG_METADATA_KEY", "CONFIG_METADATA_NAME", "BagWriter"]

COMPRESSIONS = {
    "none": CompressionType.NONE,
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
}
#: MCAP metadata record holding the run's YAML configuration (key ``yaml``)
CONFIG_METADATA_NAME = "dualstage_config"
CONFIG_METADATA_KEY = "yaml"


def _library() -> str:
    try:
        mcap_v = _pkg_version("mcap")
    except Exception:  # pragma: no cover - metadata missing
        mcap_v = "?"
    return f"dualstage_ros-bag mcap-python/{mcap_v}"


@dataclass
class _Topic:
    stats: TopicStats
    definition: str


class _File:
    """One open ``.mcap`` file of the bag."""

    def __init__(self, path: Path, compression: CompressionType, chunk_size: int) -> None:
        self.path = path
        self.fh: IO[bytes] = open(path, "xb")  # noqa: SIM115 - closed in finish()
        self.writer = Writer(
            self.fh,
            chunk_size=chunk_size,
            compression=compression,
            enable_crcs=True,
        )
        self.writer.start(profile="ros2", library=_library())
        self.schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        self.stats = FileStats(path.name)
        self.end_ns = 0

    def size(self) -> int:
        return int(self.fh.tell())


class BagWriter:
    """Write raw CDR messages to a rosbag2 MCAP bag directory (see module doc).

    Args:
        path: bag directory to create (must not exist, or be empty).
        compression: ``"none"``, ``"zstd"`` or ``"lz4"`` (per chunk).
        chunk_size: chunk size [bytes] before compression.
        chunk_interval_s: longest time a message waits in an unfinished chunk [s] (> 0).
        max_bag_size: split when a file exceeds this many bytes (0 = never).
        max_bag_duration_s: split when a file spans this much log time [s] (0 = never).
        custom_data: ``custom_data`` of ``metadata.yaml``.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        compression: str = "none",
        chunk_size: int = 256 * 1024,
        chunk_interval_s: float = 0.5,
        max_bag_size: int = 0,
        max_bag_duration_s: float = 0.0,
        custom_data: Mapping[str, str] | None = None,
        ros_distro: str = "jazzy",
    ) -> None:
        if compression not in COMPRESSIONS:
            raise ConfigurationError(
                f"compression = {compression!r}: expected one of {', '.join(COMPRESSIONS)}"
            )
        if not (isinstance(chunk_size, int) and chunk_size >= 1024):
            raise ConfigurationError(f"chunk_size = {chunk_size!r}: expected an integer >= 1024")
        if not chunk_interval_s > 0.0:
            raise ConfigurationError(
                f"chunk_interval_s = {chunk_interval_s!r}: expected a value > 0 [s]"
            )
        if max_bag_size < 0 or max_bag_duration_s < 0:
            raise ConfigurationError(
                f"max_bag_size = {max_bag_size!r}, max_bag_duration_s = {max_bag_duration_s!r}: "
                "expected values >= 0 (0 = no split)"
            )
        self.path = Path(path)
        if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            raise ConfigurationError(
                f"bag path {str(self.path)!r}: expected a new directory (it exists and is not "
                "empty)"
            )
        self.path.mkdir(parents=True, exist_ok=True)
        self.name = self.path.name
        self._compression = COMPRESSIONS[compression]
        self._chunk_size = chunk_size
        self._chunk_interval_ns = int(chunk_interval_s * 1e9)
        self._max_size = int(max_bag_size)
        self._max_duration_ns = int(max_bag_duration_s * 1e9)
        self._custom = dict(custom_data or {})
        self._distro = ros_distro
        self._topics: dict[str, _Topic] = {}
        self._extra_metadata: list[tuple[str, dict[str, str]]] = []
        self._closed_files: list[FileStats] = []
        self._chunk_t0_wall: float | None = None
        self._chunk_t0_log: int | None = None
        self._file: _File | None = None
        self._index = 0
        self.closed = False
        self._open_next()

    # ------------------------------------------------------------------ topics and metadata
    def add_topic(
        self,
        topic: str,
        msgtype: str,
        offered_qos_profiles: Sequence[Mapping[str, Any]] = (),
        definition: str | None = None,
        type_description_hash: str | None = None,
    ) -> None:
        """Declare ``topic`` of ``msgtype``; the definition is read from the ament index.

        Declaring a topic twice is a no-op (the first declaration wins).
        """
        if topic in self._topics:
            return
        full = normalize_type(msgtype)
        text = full_definition(full) if definition is None else definition
        thash = type_hash(full) if type_description_hash is None else type_description_hash
        stats = TopicStats(
            name=topic,
            msgtype=full,
            offered_qos_profiles=[dict(p) for p in offered_qos_profiles],
            type_description_hash=thash,
        )
        self._topics[topic] = _Topic(stats, text)
        self._register(topic)

    def has_topic(self, topic: str) -> bool:
        """True when ``topic`` was declared."""
        return topic in self._topics

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Add an MCAP metadata record (repeated in every split file)."""
        item = (name, {str(k): str(v) for k, v in data.items()})
        self._extra_metadata.append(item)
        assert self._file is not None
        self._file.writer.add_metadata(item[0], item[1])

    def add_config_yaml(self, text: str) -> None:
        """Store the run's YAML configuration (metadata ``dualstage_config``, key ``yaml``)."""
        self.add_metadata(CONFIG_METADATA_NAME, {CONFIG_METADATA_KEY: text})

    def _register(self, topic: str) -> int:
        f = self._file
        assert f is not None
        if topic in f.channels:
            return f.channels[topic]
        t = self._topics[topic]
        sid = f.schemas.get(t.stats.msgtype)
        if sid is None:
            sid = f.writer.register_schema(
                name=t.stats.msgtype, encoding="ros2msg", data=t.definition.encode("utf-8")
            )
            f.schemas[t.stats.msgtype] = sid
        cid = f.writer.register_channel(
            topic=topic,
            message_encoding="cdr",
            schema_id=sid,
            metadata={
                "offered_qos_profiles": qos_profiles_yaml(t.stats.offered_qos_profiles),
                "topic_type_hash": t.stats.type_description_hash,
            },
        )
        f.channels[topic] = cid
        return cid

    # ------------------------------------------------------------------ messages
    def write(
        self,
        topic: str,
        data: bytes,
        log_time_ns: int,
        publish_time_ns: int | None = None,
        sequence: int = 0,
    ) -> None:
        """Append one serialized message (``topic`` must have been declared)."""
        f = self._file
        if f is None:
            raise ConfigurationError(f"bag {str(self.path)!r}: write after close")
        t = self._topics.get(topic)
        if t is None:
            raise ConfigurationError(f"topic {topic!r}: expected a topic declared by add_topic()")
        log_time_ns = max(0, int(log_time_ns))
        if (
            self._max_duration_ns
            and f.stats.message_count
            and (log_time_ns - f.stats.starting_time_ns >= self._max_duration_ns)
        ):
            self._split()
            f = self._file
            assert f is not None
        cid = f.channels.get(topic)
        if cid is None:
            cid = self._register(topic)
        pub = log_time_ns if publish_time_ns is None else max(0, int(publish_time_ns))
        f.writer.add_message(
            channel_id=cid,
            log_time=log_time_ns,
            data=data,
            publish_time=pub,
            sequence=int(sequence) & 0xFFFFFFFF,
        )
        st = f.stats
        if st.message_count == 0:
            st.starting_time_ns = log_time_ns
            f.end_ns = log_time_ns
        else:
            st.starting_time_ns = min(st.starting_time_ns, log_time_ns)
            f.end_ns = max(f.end_ns, log_time_ns)
        st.message_count += 1
        st.duration_ns = f.end_ns - st.starting_time_ns
        t.stats.message_count += 1
        if self._chunk_t0_wall is None:
            self._chunk_t0_wall = time.monotonic()
            self._chunk_t0_log = log_time_ns
        elif self._chunk_t0_log is not None and (
            abs(log_time_ns - self._chunk_t0_log) >= self._chunk_interval_ns
        ):
            self.flush()
            return
        self.poll()

    def poll(self, now: float | None = None) -> None:
        """Finish the current chunk when its first message is ``chunk_interval_s`` old (wall)."""
        if self._chunk_t0_wall is None:
            return
        now = time.monotonic() if now is None else now
        if (now - self._chunk_t0_wall) * 1e9 >= self._chunk_interval_ns:
            self.flush()

    def flush(self) -> None:
        """Finish the current chunk and hand everything written so far to the kernel."""
        f = self._file
        if f is None:
            return
        f.writer.flush()  # type: ignore[no-untyped-call]
        self._chunk_t0_wall = None
        self._chunk_t0_log = None
        if self._max_size and f.size() >= self._max_size:
            self._split()

    # ------------------------------------------------------------------ files
    @property
    def message_count(self) -> int:
        """Messages written so far (all files)."""
        return sum(t.stats.message_count for t in self._topics.values())

    def topic_counts(self) -> dict[str, int]:
        """Messages written so far per topic."""
        return {name: t.stats.message_count for name, t in self._topics.items()}

    @property
    def files(self) -> list[Path]:
        """Paths of the bag's storage files so far."""
        out = [self.path / s.path for s in self._closed_files]
        if self._file is not None:
            out.append(self._file.path)
        return out

    def _metadata(self, files: Sequence[FileStats]) -> dict[str, Any]:
        return bag_metadata(
            files,
            [t.stats for t in self._topics.values()],
            custom_data=self._custom,
            ros_distro=self._distro,
        )

    def _open_next(self) -> None:
        path = self.path / f"{self.name}_{self._index}.mcap"
        self._index += 1
        self._file = _File(path, self._compression, self._chunk_size)
        for name, data in self._extra_metadata:
            self._file.writer.add_metadata(name, data)
        for topic in self._topics:
            self._register(topic)

    def _finish_file(self) -> None:
        f = self._file
        if f is None:
            return
        all_files = [*self._closed_files, f.stats]
        serialized = dump_yaml(self._metadata(all_files))
        f.writer.add_metadata("rosbag2", {"serialized_metadata": serialized})
        f.writer.finish()  # type: ignore[no-untyped-call]
        f.fh.flush()
        f.fh.close()
        self._closed_files.append(f.stats)
        self._file = None
        self._chunk_t0_wall = None
        self._chunk_t0_log = None

    def _split(self) -> None:
        self._finish_file()
        write_metadata_yaml(self.path, self._metadata(self._closed_files))
        self._open_next()

    def close(self) -> Path:
        """Finish the last file (summary, ``rosbag2`` record) and write ``metadata.yaml``."""
        if self.closed:
            return self.path
        self._finish_file()
        write_metadata_yaml(self.path, self._metadata(self._closed_files))
        self.closed = True
        return self.path

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
