"""Options of the Zenoh output and session (no zenoh import: they are checked anywhere).

The Zenoh output is configured in ``outputs:`` like any other::

    outputs:
      - zenoh: {listen: ["tcp/0.0.0.0:7447"], ros2: true}

The default is safe on a robot: peer mode, listening on loopback only, with
multicast scouting off, so nothing leaves the machine until the configuration
says so. To let another machine subscribe, listen on a routable address or
connect both to a router (``connect: ["tcp/192.168.1.10:7447"]``).

The top-level ``zenoh:`` section of earlier versions (``zenoh: {enabled: true,
...}``) still works: it is read as one more entry of ``outputs:``, with a
deprecation warning (``ZenohSection``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from ..schema import check, positive


def key_prefix(value: str) -> str | None:
    """Check: chunks of a Zenoh key expression, with none of Zenoh's special characters."""
    chunks = value.strip("/").split("/")
    if not value.strip("/"):
        return "must not be empty"
    bad = set("*$?#") & set(value)
    if bad or any(not c or c.strip() != c or any(ch.isspace() for ch in c) for c in chunks):
        return "must be '/'-separated chunks without spaces or any of * $ ? #"
    return None


@dataclass(frozen=True)
class ZenohOptions:
    """A Zenoh session and the keys the daemon publishes and answers under."""

    mode: Literal["peer", "client", "router"] = field(
        default="peer", metadata={"doc": "Zenoh session mode"}
    )
    listen: tuple[str, ...] = field(
        default=("tcp/127.0.0.1:7447",), metadata={"doc": "endpoints this session listens on"}
    )
    connect: tuple[str, ...] = field(
        default=(), metadata={"doc": "endpoints to connect to (a router, another peer)"}
    )
    multicast_scouting: bool = field(
        default=False, metadata={"doc": "find peers by UDP multicast on the LAN"}
    )
    prefix: str = field(
        default="retrocam",
        metadata={**check(key_prefix), "doc": "first chunks of every key, such as robot1/retrocam"},
    )
    ros2: bool = field(
        default=False, metadata={"doc": "also publish CDR geometry_msgs/PoseArray for ROS 2"}
    )
    query_timeout_s: float = field(
        default=2.0,
        metadata={**check(positive), "doc": "how long the status/emitter commands wait"},
    )


@dataclass(frozen=True)
class ZenohSection(ZenohOptions):
    """The deprecated top-level ``zenoh:`` section: the Zenoh output's options plus ``enabled``."""

    enabled: bool = field(default=False, metadata={"doc": "add a zenoh output with these options"})
