"""ROS 2 topics in zenoh-bridge-ros2dds's layout: plain CDR under ``<prefix>/<topic>``.

zenoh-bridge-ros2dds maps the ROS 2 topic ``/a/b`` to the Zenoh key ``a/b``,
behind its ``namespace`` setting when it has one (``bridge_prefix`` here).
Samples are the CDR bytes alone: no attachment and no liveliness tokens, since
the bridge announces the topic to DDS itself.

A transient-local publisher (``/tf_static``) keeps its last ``depth`` samples
in a Zenoh advanced publisher's cache, so late Zenoh subscribers that ask for
history get them; the samples themselves stay plain CDR.
"""

from __future__ import annotations

import logging
from typing import Any

import zenoh
import zenoh.ext

from ..recording.messages import typestore
from ..transport.zenoh_matching import matching_of
from . import names
from .qos import DEFAULT_QOS, Qos
from .rmw_zenoh import type_hash

log = logging.getLogger(__name__)


def bridge_key(prefix: str, topic: str) -> str:
    """The key of the fully qualified ``topic`` behind ``prefix`` ("" for none)."""
    p = prefix.strip("/")
    return f"{p}/{topic.strip('/')}" if p else topic.strip("/")


class BridgePublisher:
    """One topic in the bridge's layout."""

    def __init__(self, session: Any, key: str, topic: str, msgtype: str, qos: Qos) -> None:
        self.topic = topic
        self.msgtype = msgtype
        self.key = key
        self.closed = False
        reliability = zenoh.Reliability.RELIABLE if qos.reliable else zenoh.Reliability.BEST_EFFORT
        self._advanced = qos.transient_local
        self._pub: Any
        if qos.transient_local:
            self._pub = zenoh.ext.declare_advanced_publisher(
                session,
                key,
                reliability=reliability,
                cache=zenoh.ext.CacheConfig(max_samples=qos.effective_depth),
            )
        else:
            self._pub = session.declare_publisher(key, reliability=reliability)
        self._matching = None if self._advanced else matching_of(self._pub)

    def publish(self, msg: Any, stamp_ns: int | None = None) -> None:
        """CDR-serialise ``msg`` and put it (``stamp_ns`` has no place in this layout)."""
        self._pub.put(bytes(typestore().serialize_cdr(msg, self.msgtype)))

    def has_subscribers(self) -> bool:
        """Zenoh's matching status (``Matching``); always True for a transient-local
        publisher's cache."""
        return True if self._matching is None else self._matching.matching

    def close(self) -> None:
        """Undeclare the publisher (idempotent)."""
        if self.closed:
            return
        self.closed = True
        if self._matching is not None:
            self._matching.close()
        try:
            self._pub.undeclare()
        except Exception:
            log.debug("ros2: undeclaring %s failed", self.topic, exc_info=True)


class BridgeNode:
    """Publishers in the bridge's layout; the node's name only qualifies ``~/`` topics."""

    def __init__(self, session: Any, namespace: str, name: str, prefix: str = "") -> None:
        names.check_node(namespace, name)
        self.session = session
        self.namespace = namespace
        self.name = name
        self.prefix = prefix
        self._publishers: list[BridgePublisher] = []

    def publisher(self, topic: str, msgtype: str, qos: Qos = DEFAULT_QOS) -> BridgePublisher:
        """A publisher of ``msgtype`` on ``topic`` (absolute, relative or ``~/``)."""
        full = names.fully_qualified(topic, self.namespace, self.name)
        type_hash(msgtype)  # an unknown type is a ConfigError here too
        pub = BridgePublisher(self.session, bridge_key(self.prefix, full), full, msgtype, qos)
        self._publishers = [p for p in self._publishers if not p.closed]
        self._publishers.append(pub)
        return pub

    def close(self) -> None:
        for pub in self._publishers:
            pub.close()
        self._publishers.clear()
