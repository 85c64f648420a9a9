"""Options of the Zenoh output and session (no zenoh import: they are checked anywhere).

The Zenoh output is configured in ``outputs:`` like any other::

    outputs:
      - zenoh: {}                                  # the defaults below
      - zenoh: {ros2: bridge, listen: ["tcp/0.0.0.0:7448"]}

Where the daemon listens, and why
---------------------------------
Port 7447 belongs to a Zenoh *router*: ROS 2's ``rmw_zenohd`` and
zenoh-bridge-ros2dds both listen on it, and a daemon that listened there
itself made either fail to start (or failed itself). So by default the daemon
is a peer that

- **connects** to ``tcp/localhost:7447``, where rmw_zenoh's router is on a
  robot running ROS 2. When no router is there, the session opens anyway and
  keeps retrying in the background (``exit_on_failure: false``, a retry every
  1 s growing to 4 s), so a router started later is joined without a restart;
- **listens** on ``tcp/127.0.0.1:7448``, a fixed loopback port of its own.
  ``retrocam status``, ``listen`` and ``emitter`` on the same machine connect
  there, so they reach the daemon with or without a router. A fixed port
  (rather than rmw_zenoh's ``tcp/localhost:0``) is what lets a client find
  the daemon when there is no router to tell it; 7448 is the next free number
  after Zenoh's own and is used by neither rmw_zenoh nor the bridge. A second
  daemon on the same machine needs another port (``listen:``);
- uses **gossip scouting**, as rmw_zenoh does: the router tells every session
  the endpoints of the others, and data then flows peer to peer over loopback
  rather than through the router. **Multicast scouting stays off**, so nothing
  is discovered or sent beyond the machine until the configuration says so.

To let another machine subscribe, listen on a routable address
(``listen: ["tcp/0.0.0.0:7448"]``) or let both sides reach one router.

ROS 2 (``ros2``)
----------------
``rmw_zenoh`` (the default) publishes as a native ROS 2 node of ROS 2's Zenoh
middleware: needs nothing but the router a ROS 2 robot on rmw_zenoh runs
anyway. ``bridge`` publishes in zenoh-bridge-ros2dds's layout (ROS 2 on DDS,
through the bridge). ``none`` publishes plain Zenoh JSON only. The JSON under
``prefix`` is published in every mode. The booleans of earlier versions still
parse: ``true`` is ``bridge`` (what it meant then), ``false`` is ``none``.

The top-level ``zenoh:`` section of earlier versions (``zenoh: {enabled: true,
...}``) still works: it is read as one more entry of ``outputs:``, with a
deprecation warning (``ZenohSection``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from ..ros2.domain import domain_problem
from ..ros2.names import key_prefix, namespace_problem, node_name_problem
from ..schema import check, non_negative, positive

Ros2Mode = Literal["rmw_zenoh", "bridge", "none"]

#: Where rmw_zenoh's router (rmw_zenohd) listens on a ROS 2 robot.
ROUTER_ENDPOINT = "tcp/localhost:7447"
#: The daemon's own loopback endpoint, which the command-line clients connect to.
DAEMON_ENDPOINT = "tcp/127.0.0.1:7448"


def ros2_mode(value: Ros2Mode | bool) -> Ros2Mode:
    """The mode a ``ros2`` value means: the earlier ``true`` is ``bridge``, ``false`` is ``none``."""
    if value is True:
        return "bridge"
    if value is False:
        return "none"
    return value


@dataclass(frozen=True)
class ZenohOptions:
    """A Zenoh session, the keys the daemon publishes and answers under, and its ROS 2 node."""

    mode: Literal["peer", "client", "router"] = field(
        default="peer", metadata={"doc": "Zenoh session mode"}
    )
    listen: tuple[str, ...] = field(
        default=(DAEMON_ENDPOINT,),
        metadata={
            "doc": "endpoints this session listens on (clients on this machine connect here; "
            "7447 is left to a router)"
        },
    )
    connect: tuple[str, ...] = field(
        default=(ROUTER_ENDPOINT,),
        metadata={
            "doc": "endpoints to connect to: the local router (rmw_zenohd) when one runs; "
            "retried in the background when none does"
        },
    )
    multicast_scouting: bool = field(
        default=False, metadata={"doc": "find peers by UDP multicast on the LAN"}
    )
    gossip_scouting: bool = field(
        default=True,
        metadata={"doc": "learn other sessions' endpoints from the router, as rmw_zenoh does"},
    )
    prefix: str = field(
        default="retrocam",
        metadata={**check(key_prefix), "doc": "first chunks of every key, such as robot1/retrocam"},
    )
    ros2: Ros2Mode | bool = field(
        default="rmw_zenoh",
        metadata={
            "doc": "ROS 2 messages: rmw_zenoh (native ROS 2 node), bridge "
            "(zenoh-bridge-ros2dds layout) or none; true/false of earlier versions "
            "mean bridge/none"
        },
    )
    domain_id: int | None = field(
        default=None,
        metadata={
            **check(domain_problem),
            "doc": "ROS 2 domain id 0-232 (default: $ROS_DOMAIN_ID, else 0)",
        },
    )
    ros_namespace: str = field(
        default="/",
        metadata={**check(namespace_problem), "doc": "the ROS 2 node's namespace, / or /robot1"},
    )
    node_name: str = field(
        default="retrocam",
        metadata={**check(node_name_problem), "doc": "the ROS 2 node's name"},
    )
    publish_tf: bool = field(
        default=True, metadata={"doc": "ROS 2: publish the markers' poses on /tf"}
    )
    max_marker_topics: int = field(
        default=256,
        metadata={
            **check(non_negative),
            "doc": "ROS 2: most marker_<id>/pose topics at once (ids unseen for 10 s make room; "
            "0: none)",
        },
    )
    diagnostics_period_s: float = field(
        default=1.0,
        metadata={**check(positive), "doc": "ROS 2: seconds between /diagnostics messages"},
    )
    query_timeout_s: float = field(
        default=2.0,
        metadata={**check(positive), "doc": "how long the status/emitter commands wait"},
    )

    def __post_init__(self) -> None:
        # After construction ``ros2`` is always one of the three words.
        object.__setattr__(self, "ros2", ros2_mode(self.ros2))

    @property
    def ros2_mode(self) -> Ros2Mode:
        """``ros2`` as one of ``rmw_zenoh``, ``bridge``, ``none`` (typed for callers)."""
        return ros2_mode(self.ros2)


@dataclass(frozen=True)
class ZenohSection(ZenohOptions):
    """The deprecated top-level ``zenoh:`` section: the Zenoh output's options plus ``enabled``."""

    enabled: bool = field(default=False, metadata={"doc": "add a zenoh output with these options"})
