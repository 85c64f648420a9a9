"""The zenoh output's ROS 2 topics: names, types, QoS, building only what is read, end to end.

The first tests drive ``Ros2Topics`` with a recording node, to see which
publisher gets which message and when nothing is built. The last ones run a
daemon and read its topics with ``tests/ros2/rmw_zenoh_peer.py``, a subscriber
written from rmw_zenoh's design without retrocam's ROS 2 code, over real
Zenoh sessions on loopback.
"""

from __future__ import annotations

import json
import socket
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

from retrocam.config import parse_config
from retrocam.daemon import Daemon
from retrocam.frame_ids import CameraFrames
from retrocam.geometry import Transform
from retrocam.recording.messages import time_to_ns, transform_of
from retrocam.recording.tf import TfGraph
from retrocam.robot.config import MountConfig
from retrocam.robot.frames import CameraPlacement, FrameTree
from retrocam.robot.result import RobotMarker, RobotResult
from retrocam.ros2 import messages, names
from retrocam.ros2 import topics as zenoh_output
from retrocam.ros2.qos import Qos
from retrocam.ros2.topics import Ros2Topics
from retrocam.transport.zenoh_config import ZenohOptions
from tests.conftest import REPO
from tests.ros2.test_messages import HOST_NS, facing, marker_pose, pair_result

# -- a recording node -----------------------------------------------------------------------


@dataclass
class RecordingPublisher:
    topic: str
    msgtype: str
    qos: Qos
    subscribed: bool = False
    sent: list[Any] = field(default_factory=list)
    closed: bool = False

    def publish(self, msg: Any, stamp_ns: int | None = None) -> None:
        assert not self.closed, f"{self.topic}: published after close"
        # What a node does with it: CDR, which fails on a message of the wrong type.
        messages.encode(msg, self.msgtype)
        self.sent.append(msg)

    def has_subscribers(self) -> bool:
        return self.subscribed or self.qos.transient_local

    def close(self) -> None:
        self.closed = True


class RecordingNode:
    def __init__(self, subscribed: bool) -> None:
        self.subscribed = subscribed
        self.pubs: dict[str, RecordingPublisher] = {}

    def publisher(self, topic: str, msgtype: str, qos: Qos) -> RecordingPublisher:
        assert topic not in self.pubs or self.pubs[topic].closed, f"{topic} declared twice"
        names.fully_qualified(topic)  # a real node refuses a bad name the same way
        p = self.pubs[topic] = RecordingPublisher(topic, msgtype, qos, self.subscribed)
        return p

    def close(self) -> None:
        pass


def topics(subscribed: bool = True, **options: Any) -> tuple[Ros2Topics, RecordingNode]:
    node = RecordingNode(subscribed)
    return Ros2Topics(node, ZenohOptions(**options)), node  # type: ignore[arg-type]


def a_result() -> Any:
    return pair_result(
        "front",
        [
            marker_pose(23, facing((0.1, -0.05, 0.9), (0.2, 0.1, 0.3)), np.eye(6) * 1e-6, 0.1),
            marker_pose(7, facing((-0.2, 0.1, 1.4), (-0.3, 0.0, 0.1)), None, 0.15),
        ],
    )


def test_a_pair_publishes_the_camera_topics_with_their_types_and_qos() -> None:
    t, node = topics()
    t.write(a_result())
    got = {name: (p.msgtype, p.qos) for name, p in node.pubs.items()}
    data = zenoh_output.DATA_QOS
    assert got == {
        "front/marker_poses": (messages.POSE_ARRAY, data),
        "front/marker_points": (messages.MARKER_POINTS, data),
        "front/marker_ids": (messages.MARKER_IDS, data),
        "front/marker_visuals": (messages.MARKER_ARRAY, data),
        "front/marker_23/pose": (messages.POSE_WITH_COVARIANCE, data),  # 7 has no covariance
        "/tf": (messages.TF_MESSAGE, Qos(depth=100)),
        "/tf_static": (messages.TF_MESSAGE, Qos(transient_local=True, depth=1)),
    }
    assert all(len(p.sent) == 1 for p in node.pubs.values())
    tf_msg = node.pubs["/tf"].sent[0]
    assert [ts.child_frame_id for ts in tf_msg.transforms] == ["front_marker_23", "front_marker_7"]


def test_nothing_is_built_for_topics_without_subscribers(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*_: Any) -> Any:
        raise AssertionError("built a message nobody reads")

    for name in ("pose_array", "marker_points", "marker_ids", "pose_with_covariance"):
        monkeypatch.setattr(messages, name, refuse)
    monkeypatch.setattr(zenoh_output.markers, "marker_array", refuse)
    monkeypatch.setattr(zenoh_output.tf, "marker_transforms", refuse)
    monkeypatch.setattr(zenoh_output.diagnostics.Diagnostics, "message", refuse)
    t, node = topics(subscribed=False)
    t.write(a_result())
    t.write_status({"cameras": {}, "outputs": {}})
    # /tf_static is transient local: always published, for subscribers still to come.
    assert [p.topic for p in node.pubs.values() if p.sent] == ["/tf_static"]


def test_the_type_store_is_built_at_the_start_not_on_the_first_results_way_out() -> None:
    # Building it takes about 90 ms, which the first pair's messages would wait for.
    from retrocam.recording import messages as recording_messages

    recording_messages.typestore.cache_clear()
    topics()
    assert recording_messages.typestore.cache_info().currsize == 1


def test_tf_static_is_sent_again_only_when_the_extrinsics_change() -> None:
    t, node = topics()
    first = a_result()
    t.write(first)
    t.write(a_result())
    assert len(node.pubs["/tf_static"].sent) == 1
    moved = a_result()
    pair = moved.pair
    object.__setattr__(pair, "T_color_ir", Transform.from_quat((0, 0, 0, 1), (-0.02, 0, 0)))
    t.write(moved)
    assert len(node.pubs["/tf_static"].sent) == 2


def test_publish_tf_false_leaves_the_markers_off_tf() -> None:
    t, node = topics(publish_tf=False)
    t.write(a_result())
    assert "/tf" not in node.pubs and "/tf_static" in node.pubs


def tree() -> FrameTree:
    mount = MountConfig(xyz=(0.3, -0.1, 0.8), rpy=(0.05, 0.4, -0.2))
    return FrameTree.build({"front": CameraPlacement(CameraFrames.of("front"), mount)})


def test_robot_results_in_the_output_frame_publish_the_fused_topics() -> None:
    t, node = topics()
    t.attach(tree())
    T = facing((0.5, 0.1, 0.2), (0.1, 0.0, 0.0))
    fused = RobotResult("base_link", HOST_NS, (RobotMarker(23, T, np.eye(6) * 1e-6, 0.1, ()),))
    t.write_robot(fused)
    assert set(node.pubs) == {
        "marker_poses",
        "marker_points",
        "marker_ids",
        "marker_visuals",
        "marker_23/pose",
        "/tf",
    }
    poses = node.pubs["marker_poses"].sent[0]
    assert poses.header.frame_id == "base_link" and time_to_ns(poses.header.stamp) == HOST_NS
    assert [ts.child_frame_id for ts in node.pubs["/tf"].sent[0].transforms] == ["marker_23"]
    drawn = node.pubs["marker_visuals"].sent[0]
    assert {m.ns for m in drawn.markers[1:]} == {"fused", "fused/ids"}
    # A robot result of an unmounted camera is in its optical frame: not on the fused topics.
    t.write_robot(RobotResult("side_color_optical_frame", HOST_NS, fused.markers))
    assert len(node.pubs["marker_poses"].sent) == 1


def test_a_camera_name_that_is_no_ros_name_gets_no_topics(caplog: pytest.LogCaptureFixture) -> None:
    t, node = topics()
    result = pair_result("front-left", [])
    t.write(result)
    t.write(result)
    assert node.pubs == {}
    assert sum("gets no ROS 2 topics" in r.message for r in caplog.records) == 1


# -- end to end -----------------------------------------------------------------------------


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def daemon_port() -> Iterator[int]:
    """A daemon with one mounted synthetic D435 on rmw_zenoh, hermetic on a free loopback port."""
    port = free_port()
    cfg = parse_config(
        {
            "cameras": {
                "front": {
                    "backend": "synthetic",
                    "preset": "d435",
                    "fps": 10,
                    "mount": {"xyz": [0.2, 0.0, 0.5], "rpy": [0.0, 0.3, 0.0]},
                },
            },
            "markers": {"sizes_m": {23: 0.10}},
            "outputs": [
                {
                    "zenoh": {
                        "listen": [f"tcp/127.0.0.1:{port}"],
                        "connect": [],
                        "ros2": "rmw_zenoh",
                        "diagnostics_period_s": 0.3,
                    }
                }
            ],
            "daemon": {"status_period_s": 0.3},
        },
        "test",
        REPO,
    )
    d = Daemon(cfg)
    thread = threading.Thread(target=d.run, daemon=True)
    thread.start()
    assert d.ready.wait(20)
    try:
        yield port
    finally:
        d.request_stop()
        thread.join(10)
    assert not thread.is_alive()


def test_an_rmw_zenoh_subscriber_reads_every_topic_and_the_tf_chain_closes(
    daemon_port: int,
) -> None:
    """What a ROS 2 node on rmw_zenoh receives: decodable messages with the right headers, and
    base_link -> front_link -> ... -> front_marker_23 from /tf_static and /tf equal to the fused
    pose in base_link at the same stamp (1 um, 1 urad: one camera's fused pose is its own pose
    moved by the mount; the tolerance covers the information-form round trip)."""
    from tests.ros2.rmw_zenoh_peer import RmwZenohPeer

    peer = RmwZenohPeer([f"tcp/127.0.0.1:{daemon_port}"])
    robot_json: list[dict[str, Any]] = []
    json_sub = peer.session.declare_subscriber(
        "retrocam/markers", lambda s: robot_json.append(json.loads(s.payload.to_bytes()))
    )
    try:
        wanted = [
            "/front/marker_poses",
            "/front/marker_points",
            "/front/marker_visuals",
            "/marker_poses",
            "/marker_points",
            "/tf",
            "/tf_static",
            "/diagnostics",
        ]
        for topic in wanted:
            peer.subscribe(topic, timeout_s=20)
        for topic in wanted:
            peer.wait_samples(topic, 2 if topic != "/tf_static" else 1, timeout_s=20)
        assert peer.problems == []
        cam = peer.samples("/front/marker_poses")[-1].msg
        points = [s.msg for s in peer.samples("/front/marker_points")]
        assert cam.header.frame_id == "front_color_optical_frame"
        # The stamped ids share the PoseArray's header exactly (a message_filters pairing).
        assert any(p.header == cam.header for p in points)
        fused = [s.msg for s in peer.samples("/marker_poses")]
        assert {f.header.frame_id for f in fused} == {"base_link"}
        diag = peer.samples("/diagnostics")[-1].msg
        front = next(s for s in diag.status if s.name == "retrocam: front")
        # Streaming: OK, or WARN when this busy machine made the synthetic camera lose frames.
        assert front.level in (0, 1), front.message
        assert {kv.key: kv.value for kv in front.values}["state"] == "streaming"

        static = [transform_of(t) for t in peer.samples("/tf_static")[-1].msg.transforms]
        by_stamp: dict[int, Any] = {}
        for s in peer.samples("/tf"):
            for ts in s.msg.transforms:
                if ts.child_frame_id == "front_marker_23":
                    by_stamp[time_to_ns(ts.header.stamp)] = ts
        # Which fused pose is marker 23: the stamped ids with the same header say.
        fused_ids = {
            time_to_ns(s.msg.header.stamp): list(
                np.frombuffer(s.msg.data.tobytes(), dtype=messages.POINT_DTYPE)["id"]
            )
            for s in peer.samples("/marker_points")
        }
        checked = 0
        for f in fused:
            stamp = time_to_ns(f.header.stamp)
            ts = by_stamp.get(stamp)
            ids = fused_ids.get(stamp, [])
            if ts is None or 23 not in ids:
                continue
            g = TfGraph()
            for edge in static:
                g.add(*edge)
            g.add(*transform_of(ts))
            chained = g.lookup("base_link", "front_marker_23")
            p = f.poses[ids.index(23)]
            pub = Transform.from_quat(
                (p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w),
                (p.position.x, p.position.y, p.position.z),
            )
            assert chained is not None and chained.almost_equal(pub, atol_m=1e-6, atol_rad=1e-6)
            checked += 1
        assert checked >= 1, "no fused result with the same stamp as a /tf marker edge"
        # The same robot-frame results as JSON, under the prefix, in the output frame.
        assert robot_json and {j["frame"] for j in robot_json} == {"base_link"}
    finally:
        json_sub.undeclare()
        peer.close()


def test_a_camera_with_its_own_frame_prefix_is_published_in_the_trees_frames() -> None:
    # The pair's frames carry the default name; the tree (what /tf_static says) wins.
    mount = MountConfig(xyz=(0.3, -0.1, 0.8))
    frames = CameraFrames.of("front", "robot_front_")
    t, node = topics()
    t.attach(FrameTree.build({"front": CameraPlacement(frames, mount)}))
    t.write(a_result())
    assert node.pubs["front/marker_poses"].sent[0].header.frame_id == (
        "robot_front_color_optical_frame"
    )
    tf_msg = node.pubs["/tf"].sent[0]
    assert {ts.header.frame_id for ts in tf_msg.transforms} == {"robot_front_color_optical_frame"}
    assert tf_msg.transforms[0].child_frame_id == "robot_front_marker_23"
    static = {ts.child_frame_id for ts in node.pubs["/tf_static"].sent[0].transforms}
    assert "robot_front_color_optical_frame" in static and "robot_front_link" in static


def test_the_bridge_layout_keeps_the_old_keys_and_adds_the_new_topics() -> None:
    """ros2: bridge publishes plain CDR under <prefix>/<topic>, as zenoh-bridge-ros2dds maps them."""
    import zenoh
    import zenoh.ext

    port = free_port()
    cfg = parse_config(
        {
            "cameras": {
                "front": {
                    "backend": "synthetic",
                    "preset": "d435",
                    "fps": 10,
                    "mount": {"xyz": [0.2, 0.0, 0.5]},
                }
            },
            "markers": {"sizes_m": {23: 0.10}},
            "outputs": [
                {"zenoh": {"listen": [f"tcp/127.0.0.1:{port}"], "connect": [], "ros2": "bridge"}}
            ],
        },
        "test",
        REPO,
    )
    got: dict[str, list[bytes]] = {}

    def on_sample(s: Any) -> None:
        got.setdefault(str(s.key_expr), []).append(s.payload.to_bytes())

    d = Daemon(cfg)
    thread = threading.Thread(target=d.run, daemon=True)
    thread.start()
    assert d.ready.wait(20)
    conf = zenoh.Config()
    conf.insert_json5("connect/endpoints", f'["tcp/127.0.0.1:{port}"]')
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    user = zenoh.open(conf)
    subs: list[Any] = [
        user.declare_subscriber("retrocam/**", on_sample),
        # /tf_static is transient local: a late subscriber asks the publisher's cache.
        zenoh.ext.declare_advanced_subscriber(
            user, "retrocam/tf_static", on_sample, history=zenoh.ext.HistoryConfig()
        ),
    ]
    want = {
        "retrocam/front/marker_poses": messages.POSE_ARRAY,
        "retrocam/front/marker_ids": messages.MARKER_IDS,
        "retrocam/front/marker_points": messages.MARKER_POINTS,
        "retrocam/marker_poses": messages.POSE_ARRAY,
        "retrocam/tf": messages.TF_MESSAGE,
        "retrocam/tf_static": messages.TF_MESSAGE,
    }
    try:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and not all(got.get(k) for k in want):
            time.sleep(0.05)
        assert all(got.get(k) for k in want), sorted(got)
        for key, msgtype in want.items():
            messages.decode(got[key][-1], msgtype)  # plain CDR, no attachment needed
        fused = messages.decode(got["retrocam/marker_poses"][-1], messages.POSE_ARRAY)
        assert fused.header.frame_id == "base_link"
        static = messages.decode(got["retrocam/tf_static"][-1], messages.TF_MESSAGE)
        assert ("base_link", "front_link") in {
            (ts.header.frame_id, ts.child_frame_id) for ts in static.transforms
        }
    finally:
        for s in subs:
            s.undeclare()
        user.close()
        d.request_stop()
        thread.join(10)
