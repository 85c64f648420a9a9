"""The ``zenoh:`` configuration section (no zenoh import: it is checked anywhere).

The default is safe on a robot: peer mode, listening on loopback only, with
multicast scouting off, so nothing leaves the machine until the configuration
says so. To let another machine subscribe, listen on a routable address or
connect both to a router::

    zenoh:
      enabled: true
      listen: ["tcp/0.0.0.0:7447"]          # or the robot's LAN address
      # connect: ["tcp/192.168.1.10:7447"]  # a zenohd router
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from ..schema import check, positive


@dataclass(frozen=True)
class ZenohConfig:
    """Zenoh session and key expressions."""

    enabled: bool = False
    mode: Literal["peer", "client", "router"] = "peer"
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    prefix: str = field(default="retrocam", metadata={"doc": "first chunk of every key"})
    ros2: bool = field(
        default=False, metadata={"doc": "also publish CDR geometry_msgs/PoseArray for ROS 2"}
    )
    query_timeout_s: float = field(default=2.0, metadata=check(positive))
