"""A stand-in for a ROS 2 node on rmw_zenoh_cpp that subscribes: what a robot's nodes would see.

Written from rmw_zenoh's design document (docs/design.md) and the grammar of
its sources, and deliberately independent of ``retrocam.ros2``: it imports
nothing of it. It

- finds publishers the way rmw_zenoh builds its graph cache: a liveliness
  query on ``@ros2_lv/<domain>/**``, each token parsed into its parts (domain,
  session id, node and entity ids, kind, enclave, namespace, node name, topic,
  type, type hash, QoS), and a liveliness subscriber that follows tokens as
  they come (so a publisher declared later, such as a restarted daemon's, is
  known too);
- derives the data key of a topic itself from the token
  (``<domain>/<topic without '/'>/<type>/<hash>``) and subscribes to it,
  with history (a query of the publisher's cache), subscriber detection and,
  for a reliable topic, recovery by heartbeat when the token's QoS says
  transient local, as rmw_zenoh's transient-local subscriptions do;
- checks every sample as rmw_zenoh's subscriber would need it: a 33-byte
  attachment (int64 sequence number, int64 source timestamp, GID length 16,
  16-byte GID), the GID equal to XXH3-128 of a publisher token of the topic, the CDR
  payload decodable by rosbags, and the token's type hash equal to rosbags'
  RIHS01 hash of the standard definition.

What does not fit is collected in ``problems`` (callbacks cannot fail a
test), so a test asserts ``peer.problems == []``. Reusable by any test::

    peer = RmwZenohPeer(["tcp/127.0.0.1:7448"])
    peer.discover()                  # nodes and publishers
    peer.subscribe("/tf_static")
    peer.wait_samples("/tf_static", 1)
    peer.samples("/tf_static")[0].msg
"""

from __future__ import annotations

import itertools
import json
import re
import struct
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import xxhash
import zenoh
import zenoh.ext
from rosbags.typesys import Stores, get_typestore

ADMIN = "@ros2_lv"
KINDS = {"NN", "MP", "MS", "SS", "SC"}
# rmw_qos_*_policy_e numbers, and rmw_zenoh's defaults for an empty field.
RELIABILITY = {"": "reliable", "1": "reliable", "2": "best_effort", "0": "system_default"}
DURABILITY = {"": "volatile", "1": "transient_local", "2": "volatile", "0": "system_default"}
HISTORY = {"": "keep_last", "1": "keep_last", "2": "keep_all", "0": "system_default"}
DEFAULT_DEPTH = 42
TYPES = get_typestore(Stores.ROS2_JAZZY)


def demangle(chunk: str) -> str:
    return chunk.replace("%", "/")


@dataclass(frozen=True)
class TokenQos:
    reliability: str
    durability: str
    history: str
    depth: int


def parse_qos(text: str) -> TokenQos:
    """rmw_zenoh's compact QoS: ``rel:dur:hist,depth:dl_s,dl_ns:ls_s,ls_ns:lv,lease_s,lease_ns``."""
    fields = text.split(":")
    if len(fields) != 6:
        raise ValueError(f"QoS {text!r}: {len(fields)} ':'-fields, expected 6")
    history = fields[2].split(",")
    if len(history) != 2 or [len(fields[i].split(",")) for i in (3, 4, 5)] != [2, 2, 3]:
        raise ValueError(f"QoS {text!r}: wrong number of ','-parts")
    for part in [
        history[1],
        *fields[3].split(","),
        *fields[4].split(","),
        *fields[5].split(",")[1:],
    ]:
        if part and not part.isdigit():
            raise ValueError(f"QoS {text!r}: {part!r} is not a number")
    return TokenQos(
        reliability=RELIABILITY[fields[0]],
        durability=DURABILITY[fields[1]],
        history=HISTORY[history[0]],
        depth=int(history[1]) if history[1] else DEFAULT_DEPTH,
    )


def ros_type(dds_name: str) -> str:
    """``geometry_msgs::msg::dds_::PoseArray_`` -> ``geometry_msgs/msg/PoseArray``."""
    parts = dds_name.split("::")
    if len(parts) != 4 or parts[2] != "dds_" or not parts[3].endswith("_"):
        raise ValueError(f"{dds_name!r} is not a DDS type name")
    return f"{parts[0]}/{parts[1]}/{parts[3][:-1]}"


@dataclass(frozen=True)
class Entity:
    """One liveliness token, parsed."""

    token: str
    domain: int
    zid: str
    node_id: str
    entity_id: str
    kind: str
    enclave: str
    namespace: str
    node: str
    topic: str | None = None
    dds_type: str | None = None
    type_hash: str | None = None
    qos: TokenQos | None = None

    @property
    def msgtype(self) -> str:
        assert self.dds_type is not None
        return ros_type(self.dds_type)

    @property
    def data_key(self) -> str:
        assert self.topic is not None
        return f"{self.domain}/{self.topic.strip('/')}/{self.dds_type}/{self.type_hash}"

    @property
    def gid(self) -> bytes:
        h = xxhash.xxh3_128(self.token.encode()).intdigest()
        return struct.pack("<QQ", h & 0xFFFFFFFFFFFFFFFF, h >> 64)


def parse_token(token: str) -> Entity:
    parts = token.split("/")
    if len(parts) < 9 or parts[0] != ADMIN or any(not p for p in parts):
        raise ValueError(f"token {token!r}: not @ros2_lv/<9 or 13 non-empty chunks>")
    # The session id as Zenoh writes one (rmw_zenoh takes zenoh's own text of it):
    # a 128-bit number in lowercase hexadecimal without leading zeros.
    if not re.fullmatch(r"[1-9a-f][0-9a-f]{0,31}", parts[2]):
        raise ValueError(f"token {token!r}: session id {parts[2]!r} is not Zenoh's hex form")
    kind = parts[5]
    if kind not in KINDS:
        raise ValueError(f"token {token!r}: unknown entity kind {kind!r}")
    base = {
        "token": token,
        "domain": int(parts[1]),
        "zid": parts[2],
        "node_id": parts[3],
        "entity_id": parts[4],
        "kind": kind,
        "enclave": demangle(parts[6]),
        "namespace": demangle(parts[7]),
        "node": demangle(parts[8]),
    }
    if kind == "NN":
        if len(parts) != 9 or parts[3] != parts[4]:
            raise ValueError(f"node token {token!r}: 9 chunks with node id twice expected")
        return Entity(**base)
    if len(parts) != 13:
        raise ValueError(f"token {token!r}: {len(parts)} chunks, an entity has 13")
    return Entity(
        **base,
        topic=demangle(parts[9]),
        dds_type=parts[10],
        type_hash=parts[11],
        qos=parse_qos(parts[12]),
    )


@dataclass
class Sample:
    key: str
    seq: int
    stamp_ns: int
    gid: bytes
    msg: Any
    received_ns: int


@dataclass
class _Sub:
    entity: Entity
    handle: Any
    samples: list[Sample] = field(default_factory=list)


class RmwZenohPeer:
    """A subscribing ROS 2 node of rmw_zenoh, on its own Zenoh session (module docstring)."""

    def __init__(self, connect: list[str], domain_id: int = 0) -> None:
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("connect/endpoints", json.dumps(connect))
        conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("scouting/gossip/enabled", "true")
        conf.insert_json5("timestamping/enabled", "true")
        self.session = zenoh.open(conf)
        self.domain_id = domain_id
        self._problems: list[str] = []
        # Samples whose GID no token had announced when they arrived: Zenoh orders neither
        # a new publisher's liveliness token before its first sample (different keys) nor
        # across a loaded machine's threads, so ``problems`` gives the token time to come.
        self._unannounced: list[tuple[str, bytes, bytes]] = []
        self._lock = threading.Lock()
        self._subs: dict[str, _Sub] = {}
        self.entities: list[Entity] = []
        # As rmw_zenoh's graph cache: every token of the domain, kept up to date by a
        # liveliness subscriber (with history: the tokens already there). A sample's GID
        # must be that of a publisher of its topic seen in the graph; kept after the token
        # goes, for samples still in flight.
        self._gids: dict[str, set[bytes]] = {}
        self._graph = self.session.liveliness().declare_subscriber(
            f"{ADMIN}/{domain_id}/**", self._on_token, history=True
        )

    @property
    def problems(self) -> list[str]:
        """What did not fit so far; a sample's GID that no publisher token of its topic has
        announced counts only once the token has had 3 s to arrive."""
        deadline = time.monotonic() + 3.0
        while True:
            with self._lock:
                missing = [
                    (topic, gid, sub)
                    for topic, gid, sub in self._unannounced
                    if gid not in self._gids.get(topic, ())
                ]
                if not missing or time.monotonic() > deadline:
                    return self._problems + [
                        f"{topic}: GID {gid.hex()} is XXH3 of no publisher token of the topic "
                        f"(subscribed to {sub.hex()})"
                        for topic, gid, sub in missing
                    ]
            time.sleep(0.05)

    def _on_token(self, sample: Any) -> None:
        if sample.kind != zenoh.SampleKind.PUT:
            return
        try:
            e = parse_token(str(sample.key_expr))
        except ValueError as exc:
            with self._lock:
                self._problems.append(str(exc))
            return
        if e.kind == "MP" and e.topic is not None:
            with self._lock:
                self._gids.setdefault(e.topic, set()).add(e.gid)

    # -- the graph ---------------------------------------------------------------
    def discover(self, timeout_s: float = 2.0) -> list[Entity]:
        """Every entity of the domain, by one liveliness query (as rmw_zenoh's graph cache starts)."""
        found = []
        for reply in self.session.liveliness().get(
            f"{ADMIN}/{self.domain_id}/**", timeout=timeout_s
        ):
            if reply.ok is None:
                continue
            token = str(reply.ok.key_expr)
            try:
                found.append(parse_token(token))
            except ValueError as exc:
                self._problems.append(str(exc))
        self.entities = found
        return found

    def publisher(self, topic: str, timeout_s: float = 10.0) -> Entity:
        """The publisher (MP) of ``topic``, waiting for its token to appear."""
        deadline = time.monotonic() + timeout_s
        while True:
            pubs = [e for e in self.discover() if e.kind == "MP" and e.topic == topic]
            if pubs:
                assert len(pubs) == 1, f"{len(pubs)} publishers of {topic}"
                return pubs[0]
            if time.monotonic() > deadline:
                raise AssertionError(
                    f"no publisher of {topic} among {[e.token for e in self.entities]}"
                )
            time.sleep(0.1)

    # -- data ----------------------------------------------------------------------
    def subscribe(self, topic: str, timeout_s: float = 10.0) -> Entity:
        """Subscribe to ``topic`` under the key derived from its publisher's token."""
        entity = self.publisher(topic, timeout_s)
        assert entity.qos is not None
        try:
            expected = TYPES.hash_rihs01(entity.msgtype)
        except Exception as exc:
            self._problems.append(f"{topic}: type {entity.dds_type} unknown to rosbags ({exc})")
        else:
            if entity.type_hash != expected:
                self._problems.append(
                    f"{topic}: type hash {entity.type_hash} != rosbags' {expected}"
                )

        def on_sample(sample: Any) -> None:
            self._take(topic, entity, sample)

        # Registered before declaring: history samples may arrive while it is declared.
        sub = _Sub(entity, None)
        with self._lock:
            self._subs[topic] = sub
        handle: Any
        if entity.qos.durability == "transient_local":
            # As rmw_zenoh's transient-local subscriptions: detectable, querying the caches of
            # publishers present and late, and, when reliable, recovering a missed last sample
            # from the publishers' heartbeats.
            recovery = (
                zenoh.ext.RecoveryConfig(periodic_queries=None, heartbeat=True)
                if entity.qos.reliability == "reliable"
                else None
            )
            handle = zenoh.ext.declare_advanced_subscriber(
                self.session,
                entity.data_key,
                on_sample,
                history=zenoh.ext.HistoryConfig(
                    detect_late_publishers=True, max_samples=entity.qos.depth
                ),
                recovery=recovery,
                subscriber_detection=True,
            )
        else:
            handle = self.session.declare_subscriber(entity.data_key, on_sample)
        sub.handle = handle
        return entity

    def _take(self, topic: str, entity: Entity, sample: Any) -> None:
        key = str(sample.key_expr)
        payload = sample.payload.to_bytes()
        att = sample.attachment.to_bytes() if sample.attachment is not None else b""
        now = time.time_ns()
        with self._lock:
            if key != entity.data_key:
                self._problems.append(f"{topic}: sample on {key}, expected {entity.data_key}")
            if len(att) != 33:
                self._problems.append(f"{topic}: attachment of {len(att)} bytes, expected 33")
                return
            seq, stamp, gid_len = struct.unpack_from("<qqB", att)
            gid = att[17:]
            if gid_len != 16:
                self._problems.append(f"{topic}: GID length {gid_len}, expected 16")
            if gid != entity.gid and gid not in self._gids.get(topic, ()):
                self._unannounced.append((topic, gid, entity.gid))
            try:
                msg = TYPES.deserialize_cdr(payload, entity.msgtype)
            except Exception as exc:
                self._problems.append(f"{topic}: CDR does not decode as {entity.msgtype}: {exc}")
                return
            self._subs[topic].samples.append(Sample(key, seq, stamp, gid, msg, now))

    def samples(self, topic: str) -> list[Sample]:
        """What arrived on ``topic`` so far, in arrival order."""
        with self._lock:
            return list(self._subs[topic].samples)

    def wait_samples(self, topic: str, n: int, timeout_s: float = 10.0) -> list[Sample]:
        deadline = time.monotonic() + timeout_s
        while len(got := self.samples(topic)) < n:
            if time.monotonic() > deadline:
                raise AssertionError(f"{topic}: {len(got)} of {n} samples within {timeout_s} s")
            time.sleep(0.02)
        return got

    def check_sequence(self, topic: str) -> None:
        """Each publisher's (GID's) sequence numbers rise by one from sample to sample, as
        rmw_zenoh's subscriptions expect (a gap is a MESSAGE_LOST event); stamps after 2020."""
        got = self.samples(topic)
        for gid in {s.gid for s in got}:
            mine = [s for s in got if s.gid == gid]
            for a, b in itertools.pairwise(mine):
                if b.seq != a.seq + 1:
                    self._problems.append(f"{topic}: sequence {a.seq} then {b.seq}")
        for s in got:
            if not 1_577_836_800 * 10**9 < s.stamp_ns < s.received_ns + 60 * 10**9:
                self._problems.append(f"{topic}: implausible source timestamp {s.stamp_ns}")

    def close(self) -> None:
        with self._lock:
            subs = list(self._subs.values())
            self._subs.clear()
        for s in subs:
            if s.handle is not None:
                s.handle.undeclare()
        self._graph.undeclare()
        self.session.close()
