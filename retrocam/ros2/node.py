"""A ROS 2 node on a Zenoh session: publishers of standard messages, in one of two layouts.

``open_node(session, mode, ...)`` gives a ``Ros2Node`` whose ``publisher``
returns ``TopicPublisher``s. What goes on the wire depends on ``mode``:

``rmw_zenoh``
    What ROS 2's own Zenoh middleware (rmw_zenoh_cpp) writes, so ROS 2 nodes
    running ``RMW_IMPLEMENTATION=rmw_zenoh_cpp`` see the node and its topics
    with no bridge: data keys ``<domain>/<topic>/<DDS type>/<RIHS01 hash>``,
    liveliness tokens for the node and each publisher, and a 33-byte
    attachment on every sample (``rmw_zenoh.py``).
``bridge``
    zenoh-bridge-ros2dds's layout: ``<bridge_prefix>/<topic>`` with plain CDR,
    no attachment, no tokens (``bridge.py``). The bridge turns these into DDS
    topics for ROS 2 nodes on any other middleware.

Messages are rosbags message objects, CDR-serialised here. The node does not
own the session: ``close`` undeclares what the node declared and leaves the
session open.
"""

from __future__ import annotations

from typing import Any, Literal, Protocol

from .qos import DEFAULT_QOS, Qos

Mode = Literal["rmw_zenoh", "bridge"]

__all__ = ["Mode", "Qos", "Ros2Node", "TopicPublisher", "open_node"]


class TopicPublisher(Protocol):
    """One topic's publisher."""

    #: the fully qualified topic name, such as ``/robot1/retrocam/markers``
    topic: str

    def publish(self, msg: Any, stamp_ns: int | None = None) -> None:
        """Publish ``msg`` (a rosbags message of the publisher's type).

        ``stamp_ns`` is the source timestamp of the rmw_zenoh attachment, in
        nanoseconds since the UNIX epoch (default: now); the bridge layout has
        no attachment and ignores it.
        """
        ...

    def has_subscribers(self) -> bool:
        """True when a matching subscriber exists, so callers can skip building unread messages.

        A transient-local publisher always says True: its cache must hold the
        latest sample for subscribers that have not joined yet.
        """
        ...

    def close(self) -> None:
        """Undeclare this publisher alone (idempotent); its node forgets it."""
        ...


class Ros2Node(Protocol):
    """A ROS 2 node: a namespace and a name, and its publishers."""

    def publisher(self, topic: str, msgtype: str, qos: Qos = DEFAULT_QOS) -> TopicPublisher:
        """A publisher of ``msgtype`` (``geometry_msgs/msg/PoseArray``) on ``topic``.

        ``topic`` is absolute (``/tf``), relative to the node's namespace
        (``markers``) or private to the node (``~/markers``).

        Raises:
            ConfigError: the topic name or the type is invalid.
        """
        ...

    def close(self) -> None:
        """Undeclare the node and its publishers (idempotent); the session stays open."""
        ...


def open_node(
    session: Any,
    mode: Mode,
    *,
    domain_id: int | None = 0,
    namespace: str = "/",
    name: str = "retrocam",
    enclave: str = "",
    bridge_prefix: str = "",
) -> Ros2Node:
    """A ROS 2 node on ``session`` (a ``zenoh.Session``) in the layout ``mode``.

    Args:
        session: an open Zenoh session, for rmw_zenoh with timestamping enabled
            (``transport/zenoh_session.py`` opens it so; transient-local
            publishers need it).
        mode: ``rmw_zenoh`` or ``bridge`` (module docstring).
        domain_id: the ROS 2 domain (0-232); None means ``$ROS_DOMAIN_ID``, else 0.
        namespace: the node's namespace, ``/`` or ``/a/b``.
        name: the node's name.
        enclave: the SROS 2 enclave ("" is ROS 2's default, ``/``).
        bridge_prefix: bridge mode: the first chunks of every key (the
            bridge's ``namespace`` setting), "" for none.

    Raises:
        ConfigError: an invalid name, namespace, domain or mode.
    """
    from ..errors import ConfigError
    from . import names
    from .domain import resolve_domain_id

    names.check_node(namespace, name)
    domain = resolve_domain_id(domain_id)
    if bridge_prefix and (problem := names.key_prefix(bridge_prefix)):
        msg = f"ROS 2 bridge prefix {bridge_prefix!r}: {problem}"
        raise ConfigError(msg)
    if mode == "rmw_zenoh":
        from .rmw_zenoh import RmwZenohNode

        return RmwZenohNode(session, domain, namespace, name, enclave or "/")
    if mode == "bridge":
        from .bridge import BridgeNode

        return BridgeNode(session, namespace, name, bridge_prefix)
    msg = f"ROS 2 transport {mode!r}: expected 'rmw_zenoh' or 'bridge'"
    raise ConfigError(msg)
