"""Minimal XCDR1 (plain CDR, little endian) codec for the contract's message types.

Only what ``load_run`` and the tests need, without rclpy: ``sensor_msgs/msg/JointState``,
``std_msgs/msg/Float64MultiArray``, ``std_msgs/msg/Float64`` and ``rosgraph_msgs/msg/Clock``.
A serialized ROS 2 message is a 4-byte encapsulation header (``00 01 00 00``: CDR little endian)
followed by the body; primitives are aligned to their size relative to the body start; strings
are ``uint32 length (incl. NUL) + bytes + NUL``; sequences ``uint32 count + items``.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..core.errors import InputError

__all__ = [
    "CdrError",
    "JointStateMsg",
    "MultiArrayMsg",
    "decode_clock",
    "decode_float64",
    "decode_float64_multi_array",
    "decode_joint_state",
    "encode_clock",
    "encode_float64",
    "encode_float64_multi_array",
    "encode_joint_state",
]

_HEADER_LE = b"\x00\x01\x00\x00"


class CdrError(InputError):
    """A payload is not valid CDR of the expected type."""


@dataclass(frozen=True)
class JointStateMsg:
    """Decoded ``sensor_msgs/msg/JointState`` (stamp in integer nanoseconds)."""

    stamp_ns: int
    frame_id: str
    name: tuple[str, ...]
    position: NDArray[np.float64]
    velocity: NDArray[np.float64]
    effort: NDArray[np.float64]


@dataclass(frozen=True)
class MultiArrayMsg:
    """Decoded ``std_msgs/msg/Float64MultiArray``: dims as (label, size, stride)."""

    dims: tuple[tuple[str, int, int], ...]
    data_offset: int
    data: NDArray[np.float64]


class _Reader:
    def __init__(self, data: bytes, what: str) -> None:
        if len(data) < 4 or data[:4] != _HEADER_LE:
            raise CdrError(f"{what}: expected a little-endian CDR payload (header 00 01 00 00)")
        self.buf = memoryview(data)
        self.pos = 4
        self.what = what

    def _align(self, n: int) -> None:
        rem = (self.pos - 4) % n
        if rem:
            self.pos += n - rem

    def _take(self, n: int) -> memoryview:
        if self.pos + n > len(self.buf):
            raise CdrError(f"{self.what}: payload truncated at byte {self.pos}")
        out = self.buf[self.pos : self.pos + n]
        self.pos += n
        return out

    def u32(self) -> int:
        self._align(4)
        return int(struct.unpack_from("<I", self._take(4))[0])

    def i32(self) -> int:
        self._align(4)
        return int(struct.unpack_from("<i", self._take(4))[0])

    def f64(self) -> float:
        self._align(8)
        return float(struct.unpack_from("<d", self._take(8))[0])

    def string(self) -> str:
        n = self.u32()
        raw = bytes(self._take(n))
        return raw[:-1].decode("utf-8") if n else ""

    def f64_seq(self) -> NDArray[np.float64]:
        n = self.u32()
        if n == 0:
            return np.zeros(0)
        self._align(8)
        return np.frombuffer(self._take(8 * n), dtype="<f8").astype(np.float64)


class _Writer:
    def __init__(self) -> None:
        self.buf = bytearray(_HEADER_LE)

    def _align(self, n: int) -> None:
        rem = (len(self.buf) - 4) % n
        if rem:
            self.buf.extend(b"\x00" * (n - rem))

    def u32(self, v: int) -> None:
        self._align(4)
        self.buf.extend(struct.pack("<I", v))

    def i32(self, v: int) -> None:
        self._align(4)
        self.buf.extend(struct.pack("<i", v))

    def f64(self, v: float) -> None:
        self._align(8)
        self.buf.extend(struct.pack("<d", v))

    def string(self, s: str) -> None:
        raw = s.encode("utf-8") + b"\x00"
        self.u32(len(raw))
        self.buf.extend(raw)

    def f64_seq(self, values: object) -> None:
        arr = np.asarray(values, dtype="<f8").reshape(-1)
        self.u32(int(arr.shape[0]))
        if arr.shape[0]:
            self._align(8)
            self.buf.extend(arr.tobytes())

    def done(self) -> bytes:
        return bytes(self.buf)


def _stamp(r: _Reader) -> int:
    sec = r.i32()
    nsec = r.u32()
    return sec * 1_000_000_000 + nsec


def decode_joint_state(data: bytes) -> JointStateMsg:
    """Decode ``sensor_msgs/msg/JointState`` CDR."""
    r = _Reader(data, "sensor_msgs/msg/JointState")
    stamp = _stamp(r)
    frame = r.string()
    names = tuple(r.string() for _ in range(r.u32()))
    pos = r.f64_seq()
    vel = r.f64_seq()
    eff = r.f64_seq()
    return JointStateMsg(stamp, frame, names, pos, vel, eff)


def encode_joint_state(
    stamp_ns: int,
    name: tuple[str, ...] | list[str],
    position: object,
    velocity: object = (),
    effort: object = (),
    frame_id: str = "",
) -> bytes:
    """Encode ``sensor_msgs/msg/JointState`` CDR (stamp from integer nanoseconds)."""
    w = _Writer()
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    w.i32(sec)
    w.u32(nsec)
    w.string(frame_id)
    w.u32(len(name))
    for n in name:
        w.string(n)
    w.f64_seq(position)
    w.f64_seq(velocity)
    w.f64_seq(effort)
    return w.done()


def decode_float64_multi_array(data: bytes) -> MultiArrayMsg:
    """Decode ``std_msgs/msg/Float64MultiArray`` CDR."""
    r = _Reader(data, "std_msgs/msg/Float64MultiArray")
    dims = []
    for _ in range(r.u32()):
        label = r.string()
        size = r.u32()
        stride = r.u32()
        dims.append((label, size, stride))
    offset = r.u32()
    return MultiArrayMsg(tuple(dims), offset, r.f64_seq())


def encode_float64_multi_array(data: object, label: str = "") -> bytes:
    """Encode ``std_msgs/msg/Float64MultiArray`` CDR with one labelled dimension."""
    arr = np.asarray(data, dtype=np.float64).reshape(-1)
    w = _Writer()
    w.u32(1)
    w.string(label)
    w.u32(int(arr.shape[0]))
    w.u32(int(arr.shape[0]))
    w.u32(0)
    w.f64_seq(arr)
    return w.done()


def decode_float64(data: bytes) -> float:
    """Decode ``std_msgs/msg/Float64`` CDR."""
    return _Reader(data, "std_msgs/msg/Float64").f64()


def encode_float64(value: float) -> bytes:
    """Encode ``std_msgs/msg/Float64`` CDR."""
    w = _Writer()
    w.f64(value)
    return w.done()


def decode_clock(data: bytes) -> int:
    """Decode ``rosgraph_msgs/msg/Clock`` CDR -> integer nanoseconds."""
    return _stamp(_Reader(data, "rosgraph_msgs/msg/Clock"))


def encode_clock(stamp_ns: int) -> bytes:
    """Encode ``rosgraph_msgs/msg/Clock`` CDR from integer nanoseconds."""
    w = _Writer()
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    w.i32(sec)
    w.u32(nsec)
    return w.done()
