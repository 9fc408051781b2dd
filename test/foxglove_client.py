"""A minimal, independent Foxglove WebSocket protocol client (``websockets``), for the tests and the
live-view bench: server info, advertise, subscribe, binary message-data frames, parameters,
status. Written from the protocol description (JSON text frames with an ``op``; binary frames:
opcode byte, then little-endian fields), not from the server's code.
"""

from __future__ import annotations

import json
import struct
import time
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

SUBPROTOCOL = "foxglove.sdk.v1"
OP_MESSAGE_DATA = 0x01
OP_TIME = 0x02


@dataclass
class Received:
    """One message-data frame: subscription id, log time [ns], payload."""

    sub_id: int
    log_time_ns: int
    payload: bytes


@dataclass
class FoxgloveClient:
    url: str
    max_per_channel: int = 50_000  # payloads kept per channel (the rest only counted)
    ws: ClientConnection | None = None
    server_info: dict[str, Any] = field(default_factory=dict)
    channels: dict[int, dict[str, Any]] = field(default_factory=dict)  # advertised, by id
    subscriptions: dict[int, int] = field(default_factory=dict)  # sub id -> channel id
    messages: dict[str, list[Received]] = field(default_factory=lambda: defaultdict(list))
    counts: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    replies: list[dict[str, Any]] = field(default_factory=list)  # other JSON frames (in order)
    closed_by_server: float | None = None  # time.monotonic() when the server closed
    close_reason: str = ""

    def connect(self, timeout_s: float = 10.0) -> FoxgloveClient:
        self.ws = connect(
            self.url, subprotocols=[SUBPROTOCOL], open_timeout=timeout_s, max_size=None
        )
        assert self.ws.subprotocol == SUBPROTOCOL, self.ws.subprotocol
        return self

    def close(self) -> None:
        if self.ws is not None:
            self.ws.close()
            self.ws = None

    def send(self, op: str, **body: Any) -> None:
        assert self.ws is not None
        self.ws.send(json.dumps({"op": op, **body}))

    def _handle(self, frame: str | bytes) -> None:
        if isinstance(frame, bytes):
            if frame[0] == OP_MESSAGE_DATA:
                sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
                ch = self.channels[self.subscriptions[sub_id]]
                topic = ch["topic"]
                self.counts[topic] += 1
                if len(self.messages[topic]) < self.max_per_channel:
                    self.messages[topic].append(Received(sub_id, log_time, frame[13:]))
            return
        msg = json.loads(frame)
        op = msg.get("op")
        if op == "serverInfo":
            self.server_info = msg
        elif op == "advertise":
            for ch in msg["channels"]:
                self.channels[int(ch["id"])] = ch
        elif op == "unadvertise":
            for cid in msg["channelIds"]:
                self.channels.pop(int(cid), None)
        else:
            self.replies.append(msg)

    def pump(self, duration_s: float) -> None:
        """Receive and handle frames for ``duration_s`` seconds (until the server closes)."""
        assert self.ws is not None
        end = time.monotonic() + duration_s
        while self.closed_by_server is None and (left := end - time.monotonic()) > 0:
            try:
                frame = self.ws.recv(timeout=left)
            except TimeoutError:
                return
            except ConnectionClosed as exc:
                self.closed_by_server = time.monotonic()
                self.close_reason = str(exc)
                return
            self._handle(frame)

    def wait_for(self, pred: Any, timeout_s: float) -> Any:
        """Pump until ``pred(reply)`` holds for a JSON reply (returned), or raise TimeoutError."""
        assert self.ws is not None
        end = time.monotonic() + timeout_s
        seen = 0
        while True:
            for r in self.replies[seen:]:
                if pred(r):
                    return r
            seen = len(self.replies)
            left = end - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"no matching reply in {timeout_s} s: {self.replies[-5:]}")
            try:
                self._handle(self.ws.recv(timeout=left))
            except TimeoutError:
                continue

    def topic_channel(self, topic: str) -> dict[str, Any]:
        return next(c for c in self.channels.values() if c["topic"] == topic)

    def subscribe_all(self) -> None:
        subs = []
        for cid in self.channels:
            sub_id = cid + 1000
            self.subscriptions[sub_id] = cid
            subs.append({"id": sub_id, "channelId": cid})
        self.send("subscribe", subscriptions=subs)
