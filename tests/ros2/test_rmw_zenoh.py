"""retrocam's ROS 2 node seen from an rmw_zenoh subscriber, and the daemon beside a Zenoh router.

The subscriber is ``tests/ros2/rmw_zenoh_peer.py``, written from rmw_zenoh's
design document without retrocam's ROS 2 code: what it accepts is what a ROS 2
node on rmw_zenoh_cpp would take. Real Zenoh sessions on loopback throughout.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from retrocam.config import parse_config
from retrocam.daemon import Daemon
from retrocam.errors import ConfigError
from retrocam.recording.messages import msg_class, typestore
from retrocam.ros2.domain import resolve_domain_id
from retrocam.ros2.node import Qos, open_node
from retrocam.ros2.qos import qos_keyexpr
from retrocam.ros2.rmw_zenoh import node_token, publisher_token
from retrocam.transport.zenoh_config import ZenohOptions
from retrocam.transport.zenoh_session import open_session
from tests.conftest import REPO, wait_until
from tests.ros2.rmw_zenoh_peer import RmwZenohPeer

POSES = "geometry_msgs/msg/PoseArray"
TF = "tf2_msgs/msg/TFMessage"
CAMERA = {"c": {"backend": "synthetic", "preset": "d435", "frames": 1}}
STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def port_is_free(port: int) -> bool:
    """Nothing listens on 127.0.0.1:``port`` (connections of an earlier test in TIME_WAIT
    do not count: Zenoh binds with SO_REUSEADDR too)."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def pose_array(stamp_ns: int, xs: list[float]) -> Any:
    Pose, Point, Quaternion = (
        msg_class(f"geometry_msgs/msg/{n}") for n in ("Pose", "Point", "Quaternion")
    )
    Header, Time = msg_class("std_msgs/msg/Header"), msg_class("builtin_interfaces/msg/Time")
    poses = [
        Pose(position=Point(x=x, y=0.0, z=1.0), orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))
        for x in xs
    ]
    stamp = Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
    return msg_class(POSES)(
        header=Header(stamp=stamp, frame_id="cam_color_optical_frame"), poses=poses
    )


def tf_message(child: str) -> Any:
    T, V, Q = (
        msg_class(f"geometry_msgs/msg/{n}") for n in ("TransformStamped", "Vector3", "Quaternion")
    )
    Header, Time, Transform = (
        msg_class("std_msgs/msg/Header"),
        msg_class("builtin_interfaces/msg/Time"),
        msg_class("geometry_msgs/msg/Transform"),
    )
    tr = T(
        header=Header(stamp=Time(sec=1, nanosec=0), frame_id="base_link"),
        child_frame_id=child,
        transform=Transform(
            translation=V(x=0.1, y=0.0, z=0.3), rotation=Q(x=0.0, y=0.0, z=0.0, w=1.0)
        ),
    )
    return msg_class(TF)(transforms=[tr])


@pytest.fixture
def session_and_port() -> Iterator[tuple[zenoh.Session, int]]:
    """retrocam's session on a free loopback port, connected to nothing (hermetic)."""
    port = free_port()
    session = open_session(ZenohOptions(listen=(f"tcp/127.0.0.1:{port}",), connect=()))
    yield session, port
    session.close()


@pytest.fixture
def peer_factory() -> Iterator[Any]:
    peers: list[RmwZenohPeer] = []

    def make(connect: list[str], domain_id: int = 0) -> RmwZenohPeer:
        peers.append(RmwZenohPeer(connect, domain_id))
        return peers[-1]

    yield make
    for p in peers:
        p.close()


# -- the grammar, against the examples of rmw_zenoh's design document ----------------------


def test_tokens_and_qos_match_the_design_documents_examples() -> None:
    # docs/design.md: the talker's publisher on chatter (domain 2, keep-last 7).
    zid = "8b20917502ee955ac4476e0266340d5c"
    node = node_token(2, zid, 0, "/", "/", "talker")
    assert node == f"@ros2_lv/2/{zid}/0/0/NN/%/%/talker"
    pub = publisher_token(node, 10, "/chatter", "std_msgs/msg/String", Qos(depth=7))
    assert pub == (
        f"@ros2_lv/2/{zid}/0/10/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/"
        f"{STRING_HASH}/::,7:,:,:,,"
    )
    # Defaults read as in ROS2.md; transient local is durability 1; best effort reliability 2;
    # depth 0 is rmw_zenoh's 42, its default, and so left out.
    assert qos_keyexpr(Qos()) == "::,10:,:,:,,"
    assert qos_keyexpr(Qos(transient_local=True, depth=1)) == ":1:,1:,:,:,,"
    assert qos_keyexpr(Qos(reliable=False, depth=5)) == "2::,5:,:,:,,"
    assert qos_keyexpr(Qos(depth=0)) == qos_keyexpr(Qos(depth=42)) == "::,:,:,:,,"


# -- the node as an rmw_zenoh subscriber sees it ----------------------------------------------


def test_node_and_publishers_are_in_the_ros2_graph(
    session_and_port: tuple[zenoh.Session, int], peer_factory: Any
) -> None:
    session, port = session_and_port
    node = open_node(session, "rmw_zenoh", domain_id=7, namespace="/robot1", name="cam_node")
    node.publisher("markers", POSES)
    node.publisher("/tf", TF)
    node.publisher("/tf_static", TF, Qos(transient_local=True, depth=1))
    status = node.publisher(
        "~/status", "diagnostic_msgs/msg/DiagnosticArray", Qos(reliable=False, depth=5)
    )
    assert status.topic == "/robot1/cam_node/status"
    peer = peer_factory([f"tcp/127.0.0.1:{port}"], domain_id=7)
    assert wait_until(lambda: len(peer.discover()) == 5), [e.token for e in peer.entities]
    zid = str(session.info.zid())
    (nn,) = [e for e in peer.entities if e.kind == "NN"]
    assert (nn.zid, nn.node_id, nn.enclave, nn.namespace, nn.node) == (
        zid,
        "0",
        "/",
        "/robot1",
        "cam_node",
    )
    pubs = {e.topic: e for e in peer.entities if e.kind == "MP"}
    assert set(pubs) == {"/robot1/markers", "/tf", "/tf_static", "/robot1/cam_node/status"}
    # rmw_zenoh numbers a context's entities with one counter: the node 0, then each publisher.
    assert [pubs[t].entity_id for t in ("/robot1/markers", "/tf", "/tf_static")] == ["1", "2", "3"]
    assert all(
        e.node_id == "0" and e.zid == zid and e.namespace == "/robot1" for e in pubs.values()
    )
    q = {t: (e.qos.reliability, e.qos.durability, e.qos.depth) for t, e in pubs.items() if e.qos}
    assert q == {
        "/robot1/markers": ("reliable", "volatile", 10),
        "/tf": ("reliable", "volatile", 10),
        "/tf_static": ("reliable", "transient_local", 1),
        "/robot1/cam_node/status": ("best_effort", "volatile", 5),
    }
    markers = pubs["/robot1/markers"]
    assert markers.msgtype == POSES
    assert markers.type_hash == typestore().hash_rihs01(POSES)
    assert markers.token == (
        f"@ros2_lv/7/{zid}/0/1/MP/%/%robot1/cam_node/%robot1%markers/"
        f"geometry_msgs::msg::dds_::PoseArray_/{markers.type_hash}/::,10:,:,:,,"
    )
    assert (
        markers.data_key
        == f"7/robot1/markers/geometry_msgs::msg::dds_::PoseArray_/{markers.type_hash}"
    )
    # Another domain sees none of it.
    other = peer_factory([f"tcp/127.0.0.1:{port}"], domain_id=8)
    assert other.discover() == []
    # Closing the node withdraws every token.
    node.close()
    assert wait_until(lambda: peer.discover() == [])
    assert peer.problems == []


def test_samples_carry_rmw_zenohs_attachment_and_decode(
    session_and_port: tuple[zenoh.Session, int], peer_factory: Any
) -> None:
    session, port = session_and_port
    node = open_node(session, "rmw_zenoh", namespace="/", name="retrocam")
    pub = node.publisher("/markers", POSES)
    other = node.publisher("/other", POSES)
    assert pub.has_subscribers() is False
    peer = peer_factory([f"tcp/127.0.0.1:{port}"])
    peer.subscribe("/markers")
    # Zenoh's matching status follows the subscriber, so unread messages can be skipped.
    assert wait_until(pub.has_subscribers, 5.0)
    assert other.has_subscribers() is False
    t0 = 1_765_000_000_123_456_789
    for i in range(5):
        pub.publish(pose_array(t0 + i, [0.1 * i, 0.5]), stamp_ns=t0 + i * 1000)
    before = time.time_ns()
    pub.publish(pose_array(t0, []))  # the source timestamp defaults to now
    got = peer.wait_samples("/markers", 6)
    assert [s.seq for s in got] == [1, 2, 3, 4, 5, 6]
    assert [s.stamp_ns for s in got[:5]] == [t0 + i * 1000 for i in range(5)]
    # now, within the 5 s a loaded test machine may take between the two clocks' reads
    assert before <= got[5].stamp_ns <= before + 5 * 10**9
    assert got[2].msg.poses[0].position.x == pytest.approx(0.2, abs=1e-12)
    assert got[2].msg.header.frame_id == "cam_color_optical_frame"
    assert got[5].msg.poses == []
    # One GID per publisher, stable across its samples (and equal to XXH3 of its token:
    # the peer checks that on every sample).
    assert len({s.gid for s in got}) == 1
    peer.check_sequence("/markers")
    assert peer.problems == []


def test_a_late_joiner_gets_tf_static_from_the_cache_but_no_old_volatile_samples(
    session_and_port: tuple[zenoh.Session, int], peer_factory: Any
) -> None:
    session, port = session_and_port
    node = open_node(session, "rmw_zenoh")
    static = node.publisher("/tf_static", TF, Qos(transient_local=True, depth=1))
    tf = node.publisher("/tf", TF)
    assert static.has_subscribers() is True  # its cache must always be fed
    static.publish(tf_message("old_mount"))
    static.publish(tf_message("camera_link"))  # depth 1: only the last is kept
    tf.publish(tf_message("marker_23"))
    time.sleep(0.3)
    peer = peer_factory([f"tcp/127.0.0.1:{port}"])  # joins after everything was published
    peer.subscribe("/tf_static")
    peer.subscribe("/tf")
    got = peer.wait_samples("/tf_static", 1)
    assert [s.msg.transforms[0].child_frame_id for s in got] == ["camera_link"]
    assert got[0].seq == 2
    time.sleep(1.5)  # a volatile topic replays nothing, however long one waits
    assert peer.samples("/tf") == []
    assert len(peer.samples("/tf_static")) == 1
    assert wait_until(tf.has_subscribers, 5.0)
    tf.publish(tf_message("marker_7"))
    (live,) = peer.wait_samples("/tf", 1)
    assert live.seq == 2 and live.msg.transforms[0].child_frame_id == "marker_7"
    assert peer.problems == []


# -- beside a Zenoh router on 7447 -------------------------------------------------------------


@pytest.fixture
def router_on_7447() -> Iterator[str]:
    """A Zenoh router where rmw_zenohd listens: tcp/127.0.0.1:7447 (what the daemon must not take)."""
    if not port_is_free(7447):
        pytest.skip("port 7447 is taken by a process outside this test (a router already running?)")
    conf = zenoh.Config()
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:7447"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "true")
    conf.insert_json5("timestamping/enabled", "true")
    router = zenoh.open(conf)
    yield "tcp/127.0.0.1:7447"
    router.close()


def test_with_a_router_on_7447_the_daemon_starts_and_publishes_through_it(
    router_on_7447: str, peer_factory: Any
) -> None:
    # The daemon's defaults, except its own port when 7448 is busy on this machine.
    zenoh_options: dict[str, Any] = (
        {} if port_is_free(7448) else {"listen": [f"tcp/127.0.0.1:{free_port()}"]}
    )
    cfg = parse_config(
        {
            "cameras": {"front": {"backend": "synthetic", "preset": "d435", "fps": 10}},
            "markers": {"sizes_m": {23: 0.10}},
            "outputs": [{"zenoh": zenoh_options}],
        },
        "test",
        REPO,
    )
    got: list[str] = []
    user = open_session(ZenohOptions(listen=(), connect=(router_on_7447,)))  # the router only
    sub = user.declare_subscriber("retrocam/**", lambda s: got.append(str(s.key_expr)))
    d = Daemon(cfg)
    t = threading.Thread(target=d.run, daemon=True)
    t.start()
    try:
        assert d.ready.wait(15), "the daemon did not start beside the router"
        assert wait_until(lambda: "retrocam/front/markers" in got, 20.0), sorted(set(got))
        # The daemon's own ROS 2 node (ros2: rmw_zenoh by default) is found and read by an
        # rmw_zenoh subscriber that knows nothing but the router's address.
        daemon_peer = peer_factory([router_on_7447])
        daemon_peer.subscribe("/front/marker_poses", timeout_s=20.0)
        poses = daemon_peer.wait_samples("/front/marker_poses", 2, timeout_s=20.0)
        assert poses[-1].msg.header.frame_id == "front_color_optical_frame"
        assert daemon_peer.problems == []
        # So is a node on a session of its own with the default connect.
        session = open_session(ZenohOptions(listen=(f"tcp/127.0.0.1:{free_port()}",)))
        try:
            node = open_node(session, "rmw_zenoh", name="beside_router")
            pub = node.publisher("/markers", POSES)
            peer = peer_factory([router_on_7447])
            peer.subscribe("/markers")
            assert wait_until(pub.has_subscribers, 10.0)
            pub.publish(pose_array(1, [0.3]))
            (s,) = peer.wait_samples("/markers", 1)
            assert s.msg.poses[0].position.x == pytest.approx(0.3)
            assert peer.problems == []
            node.close()
        finally:
            session.close()
    finally:
        d.request_stop()
        t.join(10)
        sub.undeclare()
        user.close()
    assert not t.is_alive()


def test_without_a_router_the_session_opens_and_joins_one_that_starts_later() -> None:
    router_port, own = free_port(), free_port()
    t0 = time.monotonic()
    session = open_session(
        ZenohOptions(listen=(f"tcp/127.0.0.1:{own}",), connect=(f"tcp/127.0.0.1:{router_port}",))
    )
    try:
        # Opening does not wait for the missing router (Zenoh's own start-up takes ~0.5 s).
        assert time.monotonic() - t0 < 5.0
        router = open_session(
            ZenohOptions(mode="router", listen=(f"tcp/127.0.0.1:{router_port}",), connect=())
        )
        try:
            # Retries every 1 s growing to 4 s: joined within a few periods.
            assert wait_until(lambda: list(session.info.routers_zid()) != [], 15.0)
        finally:
            router.close()
    finally:
        session.close()


# -- the bridge layout --------------------------------------------------------------------------


def test_bridge_layout_is_plain_cdr_under_prefix_and_topic(
    session_and_port: tuple[zenoh.Session, int],
) -> None:
    session, port = session_and_port
    user = open_session(ZenohOptions(listen=(), connect=(f"tcp/127.0.0.1:{port}",)))
    got: list[tuple[str, bytes, Any]] = []
    sub = user.declare_subscriber(
        "**", lambda s: got.append((str(s.key_expr), s.payload.to_bytes(), s.attachment))
    )
    try:
        node = open_node(session, "bridge", namespace="/robot1", bridge_prefix="fleet")
        pub = node.publisher("markers", POSES)
        plain = open_node(session, "bridge").publisher("/tf", TF)
        assert pub.topic == "/robot1/markers"
        assert wait_until(pub.has_subscribers, 5.0)
        pub.publish(pose_array(5, [0.25]), stamp_ns=123)
        plain.publish(tf_message("x"))
        assert wait_until(lambda: len(got) >= 2)
        by_key = {k: (p, a) for k, p, a in got}
        assert set(by_key) == {"fleet/robot1/markers", "tf"}
        payload, att = by_key["fleet/robot1/markers"]
        assert att is None
        assert typestore().deserialize_cdr(payload, POSES).poses[0].position.x == 0.25
        # No ROS 2 graph in this layout: the bridge announces the topics to DDS itself.
        assert list(user.liveliness().get("@ros2_lv/**", timeout=1.0)) == []
        node.close()
    finally:
        sub.undeclare()
        user.close()


# -- bad options: one line each ------------------------------------------------------------------


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"ros2": "dds"}, "outputs[0].zenoh.ros2: does not fit"),
        ({"domain_id": 233}, "outputs[0].zenoh.domain_id: must be between 0 and 232"),
        (
            {"ros_namespace": "robot1"},
            "outputs[0].zenoh.ros_namespace: a namespace must start with '/'",
        ),
        ({"ros_namespace": "/robot1/"}, "must not end with '/'"),
        ({"ros_namespace": "/2robot"}, "none starting with a digit"),
        ({"node_name": "my-node"}, "outputs[0].zenoh.node_name: must be letters, digits and '_'"),
        (
            {"diagnostics_period_s": 0},
            "outputs[0].zenoh.diagnostics_period_s: must be greater than 0",
        ),
        ({"max_marker_topics": -1}, "outputs[0].zenoh.max_marker_topics: must not be negative"),
    ],
)
def test_bad_ros2_options_are_one_line(options: dict[str, Any], message: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_config({"cameras": CAMERA, "outputs": [{"zenoh": options}]}, "test", REPO)
    text = str(info.value)
    assert message in text and "\n" not in text


def test_the_earlier_booleans_still_parse() -> None:
    def mode(value: Any) -> str:
        cfg = parse_config(
            {"cameras": CAMERA, "outputs": [{"zenoh": {"ros2": value}}]}, "test", REPO
        )
        return str(cfg.zenoh().ros2)  # type: ignore[union-attr]

    assert (mode(True), mode(False), mode("rmw_zenoh")) == ("bridge", "none", "rmw_zenoh")
    assert ZenohOptions().ros2 == "rmw_zenoh"


@pytest.mark.parametrize(
    ("topic", "message"),
    [
        ("", "a topic needs a name"),
        ("/a//b", "must not contain '//'"),
        ("/a/", "must not end with '/'"),
        ("/a/9b", "none starting with a digit"),
        ("/a b", "bad token 'a b'"),
        ("~x", "'~' must be followed by '/'"),
        ("/" + "a" * 250, "at most 247 characters"),
    ],
)
def test_bad_topic_names_are_one_line(
    session_and_port: tuple[zenoh.Session, int], topic: str, message: str
) -> None:
    node = open_node(session_and_port[0], "rmw_zenoh")
    try:
        with pytest.raises(ConfigError) as info:
            node.publisher(topic, POSES)
        assert message in str(info.value) and "\n" not in str(info.value)
    finally:
        node.close()


def test_bad_types_modes_and_domains_are_one_line(
    session_and_port: tuple[zenoh.Session, int], monkeypatch: pytest.MonkeyPatch
) -> None:
    session = session_and_port[0]
    node = open_node(session, "rmw_zenoh")
    with pytest.raises(ConfigError, match="not a message type rosbags knows"):
        node.publisher("/x", "geometry_msgs/msg/Nope")
    with pytest.raises(ConfigError, match="expected package/msg/Name"):
        node.publisher("/x", "PoseArray")
    node.close()
    with pytest.raises(ConfigError, match="expected 'rmw_zenoh' or 'bridge'"):
        open_node(session, "dds")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="bridge prefix 'a/\\*\\*': must be"):
        open_node(session, "bridge", bridge_prefix="a/**")
    with pytest.raises(ConfigError, match="node name 'a.b'"):
        open_node(session, "rmw_zenoh", name="a.b")
    # The domain: configured wins, else ROS_DOMAIN_ID, else 0.
    assert resolve_domain_id(None, {}) == 0
    assert resolve_domain_id(None, {"ROS_DOMAIN_ID": "5"}) == 5
    assert resolve_domain_id(3, {"ROS_DOMAIN_ID": "5"}) == 3
    with pytest.raises(ConfigError, match="ROS_DOMAIN_ID='abc': expected an integer"):
        resolve_domain_id(None, {"ROS_DOMAIN_ID": "abc"})
    with pytest.raises(ConfigError, match="ROS_DOMAIN_ID='300': must be between 0 and 232"):
        resolve_domain_id(None, {"ROS_DOMAIN_ID": "300"})
    monkeypatch.setenv("ROS_DOMAIN_ID", "9")
    n9 = open_node(session, "rmw_zenoh", domain_id=None)
    assert n9.publisher("/x", POSES).key.startswith("9/x/")  # type: ignore[attr-defined]
    n9.close()


def test_a_bad_namespace_in_the_config_file_is_one_line_from_the_cli(tmp_path: Path) -> None:
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(
        "cameras:\n  c: {backend: synthetic, preset: d435, frames: 2, speed: 0}\n"
        "outputs: [{zenoh: {ros_namespace: robot1}}]\n"
    )
    out = subprocess.run(
        [sys.executable, "-m", "retrocam", "run", "-c", str(cfg)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert out.returncode == 2, out.stderr
    assert "Traceback" not in out.stderr
    lines = [line for line in out.stderr.splitlines() if line.startswith("retrocam: error:")]
    assert lines == [
        "retrocam: error: outputs[0].zenoh.ros_namespace: a namespace must start with '/', "
        "got 'robot1'"
    ], out.stderr
