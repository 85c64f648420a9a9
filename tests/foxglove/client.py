"""A Foxglove WebSocket client for the tests, speaking the protocol by hand.

It connects with the subprotocol the SDK's server requires (``foxglove.sdk.v1``;
the SDK 0.30 server refuses ``foxglove.websocket.v1`` with HTTP 400), reads
``serverInfo`` and the ``advertise`` messages, subscribes by topic, and decodes
binary ``messageData`` frames (opcode 1: subscription id u32, log time u64,
little-endian, then the payload) by the schema each channel advertised:
protobuf through ``proto.py``, JSON as JSON.
"""

from __future__ import annotations

import base64
import json
import struct
import time
from dataclasses import dataclass
from typing import Any

from websockets.sync.client import ClientConnection, connect
from websockets.typing import Subprotocol

from . import proto

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01


@dataclass
class Channel:
    id: int
    topic: str
    encoding: str
    schema_name: str
    schema_encoding: str
    schema: str
    types: dict[str, proto.Message] | None = None


@dataclass
class Received:
    topic: str
    log_time_ns: int
    message: dict[str, Any]


class FoxgloveClient:
    """One connection; ``recv_until`` gathers decoded messages by topic."""

    def __init__(self, url: str) -> None:
        self.ws: ClientConnection = connect(
            url,
            subprotocols=[Subprotocol(SUBPROTOCOL)],
            open_timeout=5,
            legacy=True,
            max_size=None,
            max_queue=None,
            close_timeout=2,
        )
        assert self.ws.subprotocol == SUBPROTOCOL
        self.server_info: dict[str, Any] = {}
        self.channels: dict[int, Channel] = {}
        self.statuses: list[dict[str, Any]] = []
        self.by_sub: dict[int, Channel] = {}
        self._next_sub = 1
        self.received: list[Received] = []

    def close(self) -> None:
        self.ws.close()

    def __enter__(self) -> FoxgloveClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def topics(self) -> dict[str, Channel]:
        return {c.topic: c for c in self.channels.values()}

    def _handle_text(self, text: str) -> None:
        msg = json.loads(text)
        op = msg.get("op")
        if op == "serverInfo":
            self.server_info = msg
        elif op == "advertise":
            for c in msg["channels"]:
                ch = Channel(
                    c["id"],
                    c["topic"],
                    c["encoding"],
                    c["schemaName"],
                    c.get("schemaEncoding", ""),
                    c.get("schema", ""),
                )
                if ch.encoding == "protobuf":
                    ch.types = proto.descriptor_set(base64.b64decode(ch.schema))
                self.channels[ch.id] = ch
        elif op == "unadvertise":
            for cid in msg["channelIds"]:
                self.channels.pop(cid, None)
        elif op == "status":
            self.statuses.append(msg)

    def _handle_binary(self, data: bytes) -> None:
        assert data[0] == MESSAGE_DATA, f"unexpected binary opcode {data[0]}"
        sub, log_time = struct.unpack_from("<IQ", data, 1)
        payload = data[13:]
        ch = self.by_sub[sub]
        if ch.encoding == "protobuf":
            assert ch.types is not None
            message = proto.decode(ch.types, ch.schema_name, payload)
        else:
            assert ch.encoding == "json"
            message = json.loads(payload)
        self.received.append(Received(ch.topic, log_time, message))

    def pump(self, timeout: float) -> None:
        """Read and handle everything that arrives within ``timeout`` seconds."""
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            try:
                frame = self.ws.recv(timeout=left)
            except TimeoutError:
                return
            if isinstance(frame, str):
                self._handle_text(frame)
            else:
                self._handle_binary(frame)

    def wait_for_topics(self, topics: set[str], timeout: float = 10.0) -> None:
        deadline = time.monotonic() + timeout
        while not topics <= set(self.topics()):
            if time.monotonic() > deadline:
                missing = topics - set(self.topics())
                raise AssertionError(f"never advertised: {sorted(missing)}")
            self.pump(0.05)

    def subscribe(self, *topics: str) -> list[int]:
        by_topic = self.topics()
        subs = []
        for t in topics:
            ch = by_topic[t]
            sid = self._next_sub
            self._next_sub += 1
            self.by_sub[sid] = ch
            subs.append({"id": sid, "channelId": ch.id})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        return [s["id"] for s in subs]

    def unsubscribe(self, *sub_ids: int) -> None:
        self.ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": list(sub_ids)}))

    def messages(self, topic: str) -> list[Received]:
        return [r for r in self.received if r.topic == topic]

    def recv_until(self, wanted: dict[str, int], timeout: float = 10.0) -> None:
        """Until at least ``wanted[topic]`` messages of each topic have arrived."""
        deadline = time.monotonic() + timeout
        while any(len(self.messages(t)) < n for t, n in wanted.items()):
            if time.monotonic() > deadline:
                got = {t: len(self.messages(t)) for t in wanted}
                raise AssertionError(f"timed out waiting for {wanted}, got {got}")
            self.pump(0.05)
