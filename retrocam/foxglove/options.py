"""Options of the ``foxglove`` output (no foxglove import: a configuration is checked anywhere).

::

    outputs:
      - foxglove                                   # ws://127.0.0.1:8765, the defaults below
      - foxglove: {port: 8766, image_rate_hz: 5, max_width: 640, streams: [ir]}
      - foxglove: {host: 0.0.0.0}                  # every interface: say so explicitly

The server binds to loopback unless ``host`` names another address; a robot's
view is then opened through an SSH tunnel (``docs/live-view.md``), so nothing
is reachable from the network by default. Binding another address is logged
as a warning when the output starts.
"""

from __future__ import annotations

import ipaddress
import re
from dataclasses import dataclass, field
from typing import Any, Literal

from ..schema import check, in_range

Stream = Literal["color", "ir"]

#: A host name as a resolver takes it: dot-separated labels of letters, digits and '-'.
_HOSTNAME = re.compile(r"(?!-)[A-Za-z0-9-]{1,63}(?<!-)(\.(?!-)[A-Za-z0-9-]{1,63}(?<!-))*")

#: Loopback names: binding to these is the default and is not announced as a warning.
LOOPBACK = ("127.0.0.1", "::1", "localhost")

#: The most messages the SDK may queue per client. The backlog is what a stalled client
#: holds in memory, so it needs a ceiling: 1024 messages of 1080p JPEGs (about 200 KB
#: each) are some 200 MB per stalled client; a million would be hundreds of gigabytes.
MAX_CLIENT_BACKLOG = 1024


def host_problem(value: Any) -> str | None:
    """Why ``value`` is not an address or host name to bind to, or None."""
    if not isinstance(value, str) or not value:
        return "expected an IP address or a host name, such as 127.0.0.1"
    try:
        ipaddress.ip_address(value)
        return None
    except ValueError:
        pass
    if _HOSTNAME.fullmatch(value):
        return None
    return f"{value!r} is neither an IP address nor a host name (no scheme, no port: use port)"


#: The narrowest ``max_width``: a limit below it leaves an image too small to show a marker
#: (a typo such as ``max_width: 6`` would send 6-pixel images that pass every check).
MIN_WIDTH = 64


def width_limit(value: Any) -> str | None:
    """Check: 0, or 64 to 100000."""
    if value is None or value == 0 or MIN_WIDTH <= value <= 100_000:
        return None
    return f"must be 0 (no limit) or between {MIN_WIDTH} and 100000 pixels"


def is_loopback(host: str) -> bool:
    """True for an address or name that only this machine reaches."""
    if host in LOOPBACK:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class FoxgloveOptions:
    """A Foxglove WebSocket server: where it listens and what it sends (``docs/live-view.md``)."""

    host: str = field(
        default="127.0.0.1",
        metadata={
            **check(host_problem),
            "doc": "address to listen on; loopback by default (0.0.0.0: every interface, "
            "reachable from the network)",
        },
    )
    port: int = field(
        default=8765,
        metadata={**check(in_range(0, 65535)), "doc": "TCP port (0: any free port, logged)"},
    )
    name: str = field(default="retrocam", metadata={"doc": "server name shown in Foxglove"})
    streams: tuple[Stream, ...] = field(
        default=("color", "ir"),
        metadata={"doc": "images sent per camera: color, ir (the tone-mapped IR the detector saw)"},
    )
    image_rate_hz: float = field(
        default=10.0,
        metadata={
            **check(in_range(0.1, 1000.0)),
            "doc": "images (and their annotations) per second, per camera and stream",
        },
    )
    image_scale: float = field(
        default=1.0,
        metadata={
            **check(in_range(0.05, 1.0)),
            "doc": "images are scaled by this before encoding (annotations follow)",
        },
    )
    max_width: int = field(
        default=0,
        metadata={
            **check(width_limit),
            "doc": "images wider than this (after image_scale) are scaled down to it; 0: no limit",
        },
    )
    jpeg_quality: int = field(
        default=80, metadata={**check(in_range(1, 100)), "doc": "JPEG quality of the images"}
    )
    annotations: bool = field(
        default=True,
        metadata={"doc": "corners, ids, pose axes and the IR state on the images"},
    )
    scene: bool = field(
        default=True, metadata={"doc": "3D: a square of each marker's size with its id"}
    )
    publish_tf: bool = field(
        default=True,
        metadata={"doc": "the markers' poses on /tf (the frame tree on /tf_static always)"},
    )
    status: bool = field(default=True, metadata={"doc": "the daemon's status as JSON"})
    client_backlog: int = field(
        default=64,
        metadata={
            **check(in_range(1, MAX_CLIENT_BACKLOG)),
            "doc": "messages queued per client; a client that reads slower loses the oldest "
            "(bounds the memory a stalled client holds: 1024 1080p JPEGs are about 200 MB)",
        },
    )

    def __post_init__(self) -> None:
        if len(set(self.streams)) != len(self.streams):
            msg = f"streams: {list(self.streams)} names a stream twice"
            raise ValueError(msg)

    @property
    def endpoint(self) -> str:
        """``ws://host:port`` as configured (a port 0 is chosen when the server starts)."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"
