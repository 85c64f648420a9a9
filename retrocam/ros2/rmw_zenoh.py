"""A ROS 2 node as rmw_zenoh_cpp (ROS 2's Zenoh middleware) puts one on the wire.

What a ROS 2 node on ``RMW_IMPLEMENTATION=rmw_zenoh_cpp`` needs in order to
see this node and take its messages, as rmw_zenoh's design document and
sources define it:

**Data key** of a topic::

    <domain>/<fully qualified topic without the leading '/'>/<DDS type name>/<RIHS01 hash>
    0/tf/tf2_msgs::msg::dds_::TFMessage_/RIHS01_...

The hash is REP 2016's type hash, computed by rosbags from the standard
message definitions; a subscriber whose definition differs uses another key
and so never mixes incompatible types.

**Liveliness tokens** make the node and its publishers part of the ROS 2
graph (``ros2 node list``, ``ros2 topic list``, ``ros2 topic info -v``)::

    @ros2_lv/<domain>/<zid>/<node id>/<node id>/NN/<enclave>/<namespace>/<node name>
    @ros2_lv/<domain>/<zid>/<node id>/<entity id>/MP/<enclave>/<namespace>/<node name>/<topic>/<type>/<hash>/<qos>

Names are mangled (every ``/`` becomes ``%``; the default enclave and
namespace ``/`` read ``%``), ``<zid>`` is the Zenoh session's id, and the QoS
is written as ``qos.qos_keyexpr`` says. Ids are numbered as rmw_zenoh numbers
the entities of one context: one counter per Zenoh session from 0, shared by
its nodes and publishers in the order they are created.

**The attachment** of every sample, 33 bytes little-endian: an int64 sequence
number (from 1, per publisher), the int64 source timestamp in ns since the
UNIX epoch, one byte 16 and the publisher's 16-byte GID. rmw_zenoh
subscribers drop samples without it.

**The GID** is, as in rmw_zenoh, the XXH3 128-bit hash of the publisher's
liveliness token (the whole key expression string), its low 64 bits then its
high 64 bits, each little-endian. It is stable: the same node, topic, type and
QoS on the same session give the same GID.

**Transient local** publishers (``/tf_static``) are Zenoh advanced publishers
with a cache of ``depth`` samples and publisher detection, which rmw_zenoh's
transient-local subscribers find and query when they join; reliable ones also
send the sporadic heartbeat (500 ms) rmw_zenoh's subscribers use to detect
missed samples. Volatile publishers are plain Zenoh publishers, reliable or
best effort, dropping under congestion as rmw_zenoh's do for KEEP_LAST.
"""

from __future__ import annotations

import itertools
import logging
import struct
import threading
import time
from typing import Any

import xxhash
import zenoh
import zenoh.ext

from ..errors import ConfigError, RetrocamError
from ..recording.messages import typestore
from ..transport.zenoh_matching import matching_of
from . import names
from .qos import DEFAULT_QOS, Qos, qos_keyexpr

log = logging.getLogger(__name__)

LIVELINESS_PREFIX = "@ros2_lv"
GID_SIZE = 16
ATTACHMENT = struct.Struct("<qqB16s")  # 33 bytes
#: rmw_zenoh's SAMPLE_MISS_DETECTION_HEARTBEAT_PERIOD for reliable transient-local publishers.
HEARTBEAT_PERIOD_S = 0.5


#: One entity counter per Zenoh session (by its id), as rmw_zenoh has one per context.
_counters: dict[str, itertools.count[int]] = {}
_counters_lock = threading.Lock()


def _entity_ids(zid: str) -> itertools.count[int]:
    """The entity counter of the session ``zid``: nodes and publishers share it, from 0."""
    with _counters_lock:
        return _counters.setdefault(zid, itertools.count())


def check_zenoh() -> None:
    """Raise ``RetrocamError`` when the installed zenoh cannot publish as rmw_zenoh does.

    rmw_zenoh (0.2.4 on Jazzy, and Rolling since April 2025) uses advanced
    publishers with *sporadic* heartbeats for reliable transient-local topics,
    which Zenoh has had since 1.3; an older eclipse-zenoh would fail on the
    first such topic, in the middle of a run.
    """
    try:
        zenoh.ext.MissDetectionConfig(heartbeat=None, sporadic_heartbeat=HEARTBEAT_PERIOD_S)
        zenoh.ext.declare_advanced_publisher  # noqa: B018
    except (AttributeError, TypeError):
        try:
            from importlib.metadata import version

            found = version("eclipse-zenoh")
        except Exception:
            found = "unknown"
        msg = (
            f"ros2: rmw_zenoh needs eclipse-zenoh 1.3 or newer (advanced publishers with "
            f"sporadic heartbeats), found {found}; upgrade it or use ros2: bridge"
        )
        raise RetrocamError(msg) from None


def type_hash(msgtype: str) -> str:
    """The RIHS01 type hash of a standard ROS 2 type (``RIHS01_<64 hex digits>``).

    Raises:
        ConfigError: rosbags' store does not know the type.
    """
    try:
        return str(typestore().hash_rihs01(msgtype))
    except Exception:
        msg = f"ROS 2 type {msgtype!r}: not a message type rosbags knows"
        raise ConfigError(msg) from None


def data_key(domain_id: int, topic: str, msgtype: str) -> str:
    """The Zenoh key rmw_zenoh publishes ``topic`` (fully qualified) of ``msgtype`` under."""
    return f"{domain_id}/{topic.strip('/')}/{names.dds_type_name(msgtype)}/{type_hash(msgtype)}"


def node_token(
    domain_id: int, zid: str, node_id: int, enclave: str, namespace: str, name: str
) -> str:
    """The liveliness key of a node."""
    return "/".join(
        [
            LIVELINESS_PREFIX,
            str(domain_id),
            zid,
            str(node_id),
            str(node_id),
            "NN",
            names.mangle(enclave),
            names.mangle(namespace),
            names.mangle(name),
        ]
    )


def publisher_token(node: str, entity_id: int, topic: str, msgtype: str, qos: Qos) -> str:
    """The liveliness key of a publisher of ``node`` (the node's own token)."""
    parts = node.split("/")
    parts[4] = str(entity_id)
    parts[5] = "MP"
    return "/".join(
        [
            *parts,
            names.mangle(topic),
            names.dds_type_name(msgtype),
            type_hash(msgtype),
            qos_keyexpr(qos),
        ]
    )


def gid(token: str) -> bytes:
    """The 16-byte GID rmw_zenoh derives from an entity's liveliness key."""
    h = xxhash.xxh3_128_intdigest(token.encode())
    return (h & (2**64 - 1)).to_bytes(8, "little") + (h >> 64).to_bytes(8, "little")


def attachment(seq: int, stamp_ns: int, publisher_gid: bytes) -> bytes:
    """The 33-byte attachment of one sample."""
    return ATTACHMENT.pack(seq, stamp_ns, GID_SIZE, publisher_gid)


class RmwZenohPublisher:
    """One topic, published as rmw_zenoh publishes it (module docstring)."""

    def __init__(
        self, session: Any, node_key: str, entity_id: int, domain_id: int,
        topic: str, msgtype: str, qos: Qos,
    ) -> None:  # fmt: skip
        self.topic = topic
        self.msgtype = msgtype
        self.qos = qos
        self.key = data_key(domain_id, topic, msgtype)
        self.token_key = publisher_token(node_key, entity_id, topic, msgtype, qos)
        self.gid = gid(self.token_key)
        self._lock = threading.Lock()
        self._seq = 0
        self.closed = False
        reliability = zenoh.Reliability.RELIABLE if qos.reliable else zenoh.Reliability.BEST_EFFORT
        self._advanced = qos.transient_local
        self._pub: Any
        if qos.transient_local:
            miss = (
                zenoh.ext.MissDetectionConfig(heartbeat=None, sporadic_heartbeat=HEARTBEAT_PERIOD_S)
                if qos.reliable
                else None
            )
            self._pub = zenoh.ext.declare_advanced_publisher(
                session,
                self.key,
                congestion_control=zenoh.CongestionControl.DROP,
                reliability=reliability,
                cache=zenoh.ext.CacheConfig(max_samples=qos.effective_depth),
                publisher_detection=True,
                sample_miss_detection=miss,
            )
        else:
            self._pub = session.declare_publisher(
                self.key, congestion_control=zenoh.CongestionControl.DROP, reliability=reliability
            )
        # A transient-local publisher's cache always wants the sample (has_subscribers).
        self._matching = None if self._advanced else matching_of(self._pub)
        # As rmw_zenoh: the publisher first, then the token that announces it.
        self._token = session.liveliness().declare_token(self.token_key)

    def publish(self, msg: Any, stamp_ns: int | None = None) -> None:
        """CDR-serialise ``msg`` and put it with its attachment."""
        payload = bytes(typestore().serialize_cdr(msg, self.msgtype))
        with self._lock:
            if self.closed:
                msg = f"ROS 2 publisher {self.topic}: closed"
                raise RuntimeError(msg)
            self._seq += 1
            att = attachment(self._seq, time.time_ns() if stamp_ns is None else stamp_ns, self.gid)
            self._pub.put(payload, attachment=att)

    def has_subscribers(self) -> bool:
        """Zenoh's matching status (``Matching``); always True for a transient-local
        publisher's cache."""
        return True if self._matching is None else self._matching.matching

    def close(self) -> None:
        """Undeclare the token, then the publisher (idempotent)."""
        with self._lock:
            if self.closed:
                return
            self.closed = True
        if self._matching is not None:
            self._matching.close()
        for entity in (self._token, self._pub):
            try:
                entity.undeclare()
            except Exception:
                log.debug("ros2: undeclaring %s failed", self.topic, exc_info=True)


class RmwZenohNode:
    """A ROS 2 node of rmw_zenoh on one Zenoh session (module docstring)."""

    def __init__(
        self, session: Any, domain_id: int, namespace: str, name: str, enclave: str = "/"
    ) -> None:
        names.check_node(namespace, name)
        check_zenoh()
        self.session = session
        self.domain_id = domain_id
        self.namespace = namespace
        self.name = name
        self.zid = str(session.info.zid())
        # Shared by every node of this session: two nodes never have one id
        # (``next`` on an itertools.count is atomic).
        self._ids = _entity_ids(self.zid)
        self.node_id = next(self._ids)
        self.token_key = node_token(domain_id, self.zid, self.node_id, enclave, namespace, name)
        self._lock = threading.Lock()
        self._publishers: list[RmwZenohPublisher] = []
        self._token: Any = session.liveliness().declare_token(self.token_key)
        self._look_for_namesakes(enclave)

    def _look_for_namesakes(self, enclave: str) -> None:
        """Warn, once and in the background, when another node has this name in this domain.

        Two daemons left with the default ``node_name`` would both be
        ``/retrocam``: ROS 2 tools (``ros2 node info``, parameters, launch
        files) cannot tell such nodes apart. Their topics still work, so this
        only warns; the query does not hold up start-up.
        """
        key = "/".join(
            [LIVELINESS_PREFIX, str(self.domain_id), "*", "*", "*", "NN",
             names.mangle(enclave), names.mangle(self.namespace), names.mangle(self.name)]
        )  # fmt: skip
        full = f"{self.namespace.rstrip('/')}/{self.name}"
        warned = threading.Event()

        def on_reply(reply: Any) -> None:
            ok = getattr(reply, "ok", None)
            if ok is None or warned.is_set():
                return
            other = str(ok.key_expr)
            if other != self.token_key:
                warned.set()
                log.warning(
                    "ros2: another node has the same name, %s, in domain %d (%s); ROS 2 tools "
                    "cannot tell the two apart: give each daemon its own node_name",
                    full, self.domain_id, other,
                )  # fmt: skip

        try:
            self.session.liveliness().get(key, on_reply, timeout=2.0)
        except Exception:
            log.debug("ros2: looking for nodes named %s failed", full, exc_info=True)

    def publisher(self, topic: str, msgtype: str, qos: Qos = DEFAULT_QOS) -> RmwZenohPublisher:
        """A publisher of ``msgtype`` on ``topic`` (absolute, relative or ``~/``)."""
        full = names.fully_qualified(topic, self.namespace, self.name)
        names.dds_type_name(msgtype)
        type_hash(msgtype)
        with self._lock:
            if self._token is None:
                msg = f"ROS 2 node {self.name}: closed"
                raise RuntimeError(msg)
            pub = RmwZenohPublisher(
                self.session, self.token_key, next(self._ids), self.domain_id, full, msgtype, qos
            )
            # Publishers closed on their own (idle marker topics) are forgotten here.
            self._publishers = [p for p in self._publishers if not p.closed]
            self._publishers.append(pub)
        return pub

    def close(self) -> None:
        """Undeclare every publisher, then the node's token."""
        with self._lock:
            for pub in self._publishers:
                pub.close()
            self._publishers.clear()
            if self._token is not None:
                try:
                    self._token.undeclare()
                except Exception:
                    log.debug("ros2: undeclaring node %s failed", self.name, exc_info=True)
                self._token = None
