"""A WebSocket client at the socket level: for clients that misbehave on purpose.

``StalledClient`` completes the handshake, subscribes, and then never reads:
with a 4 KiB receive buffer the server's TCP window fills after a few frames,
as with a viewer whose process hangs or whose link died without a reset.
"""

from __future__ import annotations

import base64
import json
import os
import socket
import struct

from .client import SUBPROTOCOL


def frame(payload: bytes, opcode: int = 0x1) -> bytes:
    """One masked client frame (clients must mask, RFC 6455 5.3)."""
    mask = os.urandom(4)
    n = len(payload)
    if n < 126:
        head = struct.pack("!BB", 0x80 | opcode, 0x80 | n)
    elif n < 1 << 16:
        head = struct.pack("!BBH", 0x80 | opcode, 0x80 | 126, n)
    else:
        head = struct.pack("!BBQ", 0x80 | opcode, 0x80 | 127, n)
    masked = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
    return head + mask + masked


class StalledClient:
    """Connects, subscribes to ``channel_ids``, and reads nothing more."""

    def __init__(self, port: int, channel_ids: list[int], rcvbuf: int = 4096) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        self.sock.settimeout(5)
        self.sock.connect(("127.0.0.1", port))
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall(
            (
                f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                f"Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: {SUBPROTOCOL}\r\n\r\n"
            ).encode()
        )
        head = b""
        while b"\r\n\r\n" not in head:
            chunk = self.sock.recv(1)
            if not chunk:
                raise ConnectionError("the server closed during the handshake")
            head += chunk
        assert head.startswith(b"HTTP/1.1 101"), head
        subs = [{"id": i + 1, "channelId": c} for i, c in enumerate(channel_ids)]
        self.send_text(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def send_text(self, text: str) -> None:
        self.sock.sendall(frame(text.encode()))

    def close(self) -> None:
        self.sock.close()
