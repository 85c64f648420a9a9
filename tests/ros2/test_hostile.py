"""The ROS 2 topics against bad values and many markers.

- A pose or covariance with NaN or infinity (a degenerate PnP, a singular
  information matrix) must never reach the wire: robot_localization and tf2
  take a NaN as a value and poison their state with it. Such a marker is left
  out of every ROS 2 message of its set and counted in ``/diagnostics``.
- Every marker id gets its own ``marker_<id>/pose`` publisher, with a
  liveliness token in the ROS 2 graph. Ids come from the scene (or from false
  detections), so their number is bounded (``max_marker_topics``) and the
  publishers of ids not seen for a while make room for new ones.
"""

from __future__ import annotations

import math
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from retrocam.geometry import Transform
from retrocam.robot.result import RobotMarker, RobotResult
from retrocam.ros2 import messages
from retrocam.ros2 import topics as ros2_topics
from retrocam.ros2.node import open_node
from retrocam.transport.zenoh_config import ZenohOptions
from retrocam.transport.zenoh_session import open_session
from tests.conftest import wait_until
from tests.ros2.rmw_zenoh_peer import RmwZenohPeer
from tests.ros2.test_messages import HOST_NS, facing, marker_pose, pair_result
from tests.ros2.test_topics import free_port, topics


def all_floats(msg: Any) -> list[float]:
    """Every float of a rosbags message, recursively (arrays included)."""
    out: list[float] = []
    if isinstance(msg, float):
        out.append(msg)
    elif isinstance(msg, np.ndarray):
        if msg.dtype.kind == "f":
            out.extend(float(v) for v in msg.ravel())
    elif isinstance(msg, (list, tuple)):
        for v in msg:
            out.extend(all_floats(v))
    elif hasattr(msg, "__dataclass_fields__"):
        for name in msg.__dataclass_fields__:
            out.extend(all_floats(getattr(msg, name)))
    return out


def nan_pose() -> Transform:
    # Composition skips validation, so a NaN from upstream arithmetic keeps travelling.
    return Transform._trusted(np.eye(3), np.array([math.nan, 0.0, 1.0]))


def bad_result() -> Any:
    good = marker_pose(23, facing((0.1, -0.05, 0.9), (0.2, 0.1, 0.3)), np.eye(6) * 1e-6, 0.1)
    nan_t = marker_pose(5, nan_pose(), np.eye(6) * 1e-6, 0.1)
    cov = np.eye(6) * 1e-6
    cov[3, 3] = math.inf
    inf_cov = marker_pose(9, facing((0.3, 0.0, 1.1), (0.0, 0.1, 0.0)), cov, 0.1)
    return pair_result("front", [good, nan_t, inf_cov])


def test_a_non_finite_pose_or_covariance_never_reaches_a_message() -> None:
    t, node = topics()
    t.write(bad_result())
    sent = {name: p.sent for name, p in node.pubs.items() if p.sent}
    for name, msgs in sent.items():
        for msg in msgs:
            assert all(math.isfinite(v) for v in all_floats(msg)), name
    assert [p.position.x for p in sent["front/marker_poses"][0].poses] == [pytest.approx(0.1)]
    assert list(sent["front/marker_ids"][0].data) == [23]
    points = np.frombuffer(bytes(sent["front/marker_points"][0].data), messages.POINT_DTYPE)
    assert points["id"].tolist() == [23] and np.isfinite(points["x"]).all()
    assert [ts.child_frame_id for ts in sent["/tf"][0].transforms] == ["front_marker_23"]
    drawn = {m.id for m in sent["front/marker_visuals"][0].markers[1:]}
    assert drawn == {23}
    assert "front/marker_5/pose" not in node.pubs and "front/marker_9/pose" not in node.pubs
    assert t.nonfinite_markers == 2


def test_a_non_finite_fused_marker_is_dropped_and_counted_in_diagnostics() -> None:
    t, node = topics()
    ok = RobotMarker(23, facing((0.5, 0.1, 0.2), (0.1, 0.0, 0.0)), np.eye(6) * 1e-6, 0.1, ())
    bad = RobotMarker(4, nan_pose(), np.eye(6) * 1e-6, 0.1, ())
    t.write_robot(RobotResult("base_link", HOST_NS, (bad, ok)))
    assert list(node.pubs["marker_ids"].sent[0].data) == [23]
    assert "marker_4/pose" not in node.pubs
    t.write_status({"cameras": {}, "outputs": {}})
    status = node.pubs["/diagnostics"].sent[0].status
    ros2 = [s for s in status if s.name == "retrocam: ros2"]
    assert len(ros2) == 1
    values = {kv.key: kv.value for kv in ros2[0].values}
    assert values["markers_not_finite"] == "1"
    # The first report has no baseline: a count since start is a warning on its own.
    assert ros2[0].level == 1  # WARN


def test_a_non_finite_marker_size_draws_the_fallback_square() -> None:
    t, node = topics()
    m = marker_pose(23, facing((0.1, -0.05, 0.9), (0.2, 0.1, 0.3)), None, math.nan)
    t.write(pair_result("front", [m]))
    square = node.pubs["front/marker_visuals"].sent[0].markers[1]
    assert square.scale.x == pytest.approx(0.1) and math.isfinite(square.scale.z)


def many_ids(first: int, n: int) -> Any:
    cov = np.eye(6) * 1e-6
    return pair_result(
        "front",
        [
            marker_pose(i, facing((0.01 * i, 0.0, 1.0), (0.0, 0.0, 0.1)), cov, 0.1)
            for i in range(first, first + n)
        ],
    )


def per_id(node: Any) -> list[str]:
    return sorted(n for n, p in node.pubs.items() if n.endswith("/pose") and not p.closed)


def test_per_marker_topics_are_bounded_and_idle_ones_make_room(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    now = [1000.0]
    monkeypatch.setattr(ros2_topics, "_clock", lambda: now[0])
    t, node = topics(max_marker_topics=8)
    t.write(many_ids(0, 12))  # 12 ids at once: the first 8 get topics, 4 are refused
    assert len(per_id(node)) == 8
    assert t.marker_topics_refused == 4
    # The same 12 a second later: nothing idle, still 8.
    now[0] += 1.0
    t.write(many_ids(0, 12))
    assert len(per_id(node)) == 8
    # Long after, other ids: the idle publishers are undeclared for them.
    now[0] += ros2_topics.MARKER_TOPIC_IDLE_S + 1.0
    t.write(many_ids(100, 3))
    live = per_id(node)
    assert len(live) == 8
    assert {f"front/marker_{i}/pose" for i in (100, 101, 102)} <= set(live)
    closed = [n for n, p in node.pubs.items() if p.closed]
    assert len(closed) == 3
    # An evicted id that comes back gets a publisher again (no crash on the name).
    now[0] += ros2_topics.MARKER_TOPIC_IDLE_S + 1.0
    t.write(many_ids(0, 1))
    assert "front/marker_0/pose" in per_id(node)


# -- over real Zenoh sessions ------------------------------------------------------------------


def _router(port: int) -> Any:
    return open_session(ZenohOptions(mode="router", listen=(f"tcp/127.0.0.1:{port}",), connect=()))


def test_a_restarted_router_finds_the_node_again_for_new_subscribers() -> None:
    router_port, own = free_port(), free_port()
    router = _router(router_port)
    session = open_session(
        ZenohOptions(listen=(f"tcp/127.0.0.1:{own}",), connect=(f"tcp/127.0.0.1:{router_port}",))
    )
    node = open_node(session, "rmw_zenoh", name="retrocam")
    pub = node.publisher("/markers", messages.POSE_ARRAY)
    stop = threading.Event()

    def publish() -> None:
        while not stop.is_set():
            pub.publish(messages.pose_array(messages.MarkerSet("cam", time.time_ns(), ())))
            time.sleep(0.05)

    feeder = threading.Thread(target=publish, daemon=True)
    peers: list[RmwZenohPeer] = []
    try:
        feeder.start()
        first = RmwZenohPeer([f"tcp/127.0.0.1:{router_port}"])
        peers.append(first)
        first.subscribe("/markers")
        first.wait_samples("/markers", 3)
        router.close()
        router = _router(router_port)  # the robot's router restarted (same port)
        # A node started after the restart knows only the router: it must find the
        # publisher's token and get samples once the session has reconnected (retries
        # every 1 s growing to 4 s; 20 s leaves room for a loaded machine).
        second = RmwZenohPeer([f"tcp/127.0.0.1:{router_port}"])
        peers.append(second)
        second.subscribe("/markers", timeout_s=20.0)
        second.wait_samples("/markers", 3, timeout_s=20.0)
        # The subscriber from before the restart still gets samples (a direct link, or
        # through the new router).
        before = len(first.samples("/markers"))
        assert wait_until(lambda: len(first.samples("/markers")) > before + 2, 20.0)
        assert first.problems == [] and second.problems == []
    finally:
        stop.set()
        feeder.join(5)
        for p in peers:
            p.close()
        node.close()
        session.close()
        router.close()


def test_a_subscriber_that_never_reads_does_not_block_the_publisher() -> None:
    own = free_port()
    session = open_session(ZenohOptions(listen=(f"tcp/127.0.0.1:{own}",), connect=()))
    node = open_node(session, "rmw_zenoh", name="retrocam")
    pub = node.publisher("/big", messages.MARKER_POINTS)
    stuck = threading.Event()
    peer = RmwZenohPeer([f"tcp/127.0.0.1:{own}"])
    try:
        entity = peer.publisher("/big")
        # A subscriber whose callback never returns: its session stops reading the link.
        sub = peer.session.declare_subscriber(entity.data_key, lambda _s: stuck.wait(60))
        assert wait_until(pub.has_subscribers, 10.0)
        cloud = many_ids(0, 1)
        ms = messages.pair_markers(cloud)
        big = messages.marker_points(ms)
        big.data = np.zeros(256 * 1024, dtype=np.uint8)  # 256 kB a message
        big.width, big.row_step = len(big.data) // 16, len(big.data)
        t0 = time.monotonic()
        for _ in range(400):  # 100 MB: far beyond any socket and queue buffers
            pub.publish(big)
        took = time.monotonic() - t0
        # With CongestionControl.DROP (as rmw_zenoh for KEEP_LAST) a full link drops
        # samples instead of blocking the daemon's output thread: measured 0.2 s here.
        # BLOCK waits for the stuck reader until Zenoh gives the link up (its
        # wait_before_close, 5 s: measured 5.8 s), so 3 s tells the two apart with
        # room for a loaded machine.
        assert took < 3.0, f"publishing blocked for {took:.1f} s"
        stuck.set()
        sub.undeclare()
    finally:
        stuck.set()
        peer.close()
        node.close()
        session.close()


def test_a_namespace_longer_than_ros_allows_is_a_config_error() -> None:
    from retrocam.ros2 import names

    assert names.namespace_problem("/" + "n" * (names.TOPIC_NAME_MAX - 3)) is None
    problem = names.namespace_problem("/" + "n" * (names.TOPIC_NAME_MAX - 2))
    assert problem is not None and "245" in problem


def test_topics_too_long_for_a_long_namespace_are_skipped_not_raised(
    caplog: pytest.LogCaptureFixture,
) -> None:
    # A valid namespace so long that only the node's shorter topics fit in ROS 2's 247
    # characters: the others are left out, each logged once; nothing raises per result.
    ns = "/" + "n" * 230
    session = open_session(ZenohOptions(listen=(), connect=()))
    try:
        cfg = ZenohOptions(ros_namespace=ns, listen=(), connect=())
        node = open_node(session, "rmw_zenoh", namespace=ns, name="retrocam")
        t = ros2_topics.Ros2Topics(node, cfg)
        T = facing((0.5, 0.1, 0.2), (0.1, 0.0, 0.0))
        fused = RobotResult(
            "base_link", HOST_NS, (RobotMarker(12345, T, np.eye(6) * 1e-6, 0.1, ()),)
        )
        for _ in range(3):
            t.write_robot(fused)  # marker_poses fits (244), marker_12345/pose (248) does not
            t.write(many_ids(0, 1))  # <ns>/front/marker_poses (250) does not
        too_long = [r.message for r in caplog.records if "at most 247" in r.message]
        assert len(too_long) == len(set(too_long)) >= 2, too_long
        t.close()
    finally:
        session.close()


def test_sighup_brings_the_node_back_and_sigterm_ends_the_daemon(tmp_path: Path) -> None:
    """The zenoh output across a reload (its port freed and taken again) and a stop."""
    port = free_port()
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(
        "cameras:\n  front: {backend: synthetic, preset: d435, fps: 15}\n"
        "markers: {dictionary: DICT_4X4_50, size_m: 0.15}\n"
        f"outputs:\n  - zenoh: {{listen: ['tcp/127.0.0.1:{port}'], connect: []}}\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-m", "retrocam", "run", "-c", str(cfg)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    peer: RmwZenohPeer | None = None
    try:
        assert wait_until(lambda: not _port_free(port), 60.0), "the daemon never listened"
        peer = RmwZenohPeer([f"tcp/127.0.0.1:{port}"])
        first = peer.subscribe("/front/marker_poses", timeout_s=30.0)
        peer.wait_samples("/front/marker_poses", 3, timeout_s=30.0)
        proc.send_signal(signal.SIGHUP)
        # The reloaded daemon is a new session (new id, new GIDs) on the same port; the
        # subscriber, which follows the key, gets its samples without subscribing again.
        assert wait_until(
            lambda: any(s.gid != first.gid for s in peer.samples("/front/marker_poses")), 60.0
        ), "no sample from the reloaded daemon"
        zids = {e.zid for e in peer.discover() if e.topic == "/front/marker_poses"}
        assert len(zids) == 1 and first.zid not in zids  # the old node left the graph
        peer.check_sequence("/front/marker_poses")
        assert peer.problems == []
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=30)
        assert proc.returncode == 0, out
        # Measured 0.5 s; 15 s is a loaded machine stopping its camera and closing Zenoh.
        assert time.monotonic() - t0 < 15.0
        assert "Traceback" not in out and "reloaded" in out
        assert wait_until(lambda: not peer.discover(), 10.0), "tokens left behind after the stop"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=10)
        if peer is not None:
            peer.close()


def _port_free(port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def test_non_finite_extrinsics_never_reach_tf_static(caplog: pytest.LogCaptureFixture) -> None:
    t, node = topics()
    result = many_ids(0, 1)
    object.__setattr__(result.pair, "T_color_ir", nan_pose())
    for _ in range(3):
        t.write(result)
    for msg in node.pubs["/tf_static"].sent if "/tf_static" in node.pubs else []:
        assert all(math.isfinite(v) for v in all_floats(msg))
    # The camera's own topics go on: they are in the colour frame, which needs no IR edge.
    assert len(node.pubs["front/marker_poses"].sent) == 3
    assert sum("extrinsics" in r.message for r in caplog.records) == 1
    # Finite extrinsics later are published as usual.
    good = many_ids(0, 1)
    t.write(good)
    (tree,) = node.pubs["/tf_static"].sent
    assert {ts.child_frame_id for ts in tree.transforms} >= {"front_ir_optical_frame"}


def test_a_zenoh_without_sporadic_heartbeats_is_one_line(monkeypatch: pytest.MonkeyPatch) -> None:
    import zenoh.ext

    from retrocam.errors import RetrocamError

    class OldMissDetection:  # zenoh before 1.3: periodic heartbeats only
        def __init__(self, *, heartbeat: float | None = None) -> None:
            self.heartbeat = heartbeat

    monkeypatch.setattr(zenoh.ext, "MissDetectionConfig", OldMissDetection)
    session = open_session(ZenohOptions(listen=(), connect=()))
    try:
        with pytest.raises(RetrocamError) as info:
            open_node(session, "rmw_zenoh")
        text = str(info.value)
        assert "eclipse-zenoh" in text and "\n" not in text
        assert not list(session.liveliness().get("@ros2_lv/**", timeout=0.5))  # nothing declared
    finally:
        session.close()


def test_a_second_node_of_the_same_name_is_warned_about(caplog: pytest.LogCaptureFixture) -> None:
    port = free_port()
    a = open_session(ZenohOptions(listen=(f"tcp/127.0.0.1:{port}",), connect=()))
    b = open_session(ZenohOptions(listen=(), connect=(f"tcp/127.0.0.1:{port}",)))
    try:
        first = open_node(a, "rmw_zenoh", namespace="/robot1", name="retrocam")
        other = open_node(b, "rmw_zenoh", namespace="/robot1", name="other_name")
        time.sleep(1.0)  # the first node's token reaches the other session meanwhile
        assert not [r for r in caplog.records if "same name" in r.message]
        second = open_node(b, "rmw_zenoh", namespace="/robot1", name="retrocam")
        assert wait_until(lambda: any("same name" in r.message for r in caplog.records), 5.0)
        (warning,) = [r for r in caplog.records if "same name" in r.message]
        assert "/robot1/retrocam" in warning.message and "node_name" in warning.message
        for n in (first, other, second):
            n.close()
    finally:
        b.close()
        a.close()


def test_diagnostics_go_on_after_the_clock_steps_back() -> None:
    # The host clock stepped back an hour (NTP correcting an RTC that ran ahead): the
    # next report is due at once, not an hour later.
    from retrocam.ros2.diagnostics import Diagnostics

    d = Diagnostics("retrocam", 1.0)
    d.message({"cameras": {}, "outputs": {}}, HOST_NS)
    assert not d.due(HOST_NS + 500_000_000)
    assert d.due(HOST_NS - 3600 * 10**9)
    d.message({"cameras": {}, "outputs": {}}, HOST_NS - 3600 * 10**9)
    assert not d.due(HOST_NS - 3600 * 10**9 + 500_000_000)
    assert d.due(HOST_NS - 3599 * 10**9)


def test_max_marker_topics_zero_publishes_none_and_warns_of_nothing(
    caplog: pytest.LogCaptureFixture,
) -> None:
    t, node = topics(max_marker_topics=0)
    t.write(many_ids(0, 3))
    assert per_id(node) == [] and t.marker_topics_refused == 0
    assert not [r for r in caplog.records if "max_marker_topics" in r.message]
    assert len(node.pubs["front/marker_poses"].sent) == 1


def test_a_redeclared_marker_topic_is_a_new_publisher_to_rmw_zenoh(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # Evicted and declared again: a new entity id and GID, its sequence from 1, so a
    # subscriber tracking sequence numbers per GID (rmw_zenoh's MESSAGE_LOST) sees no gap.
    now = [1000.0]
    monkeypatch.setattr(ros2_topics, "_clock", lambda: now[0])
    own = free_port()
    session = open_session(ZenohOptions(listen=(f"tcp/127.0.0.1:{own}",), connect=()))
    peer = RmwZenohPeer([f"tcp/127.0.0.1:{own}"])
    try:
        cfg = ZenohOptions(max_marker_topics=1, listen=(), connect=())
        t = ros2_topics.Ros2Topics(open_node(session, "rmw_zenoh"), cfg)
        t.write(many_ids(0, 1))
        peer.subscribe("/front/marker_0/pose")
        time.sleep(0.5)  # the subscription reaches the node's session
        for _ in range(3):
            t.write(many_ids(0, 1))
        peer.wait_samples("/front/marker_0/pose", 3)
        now[0] += ros2_topics.MARKER_TOPIC_IDLE_S + 1
        t.write(many_ids(1, 1))  # id 1 takes the place of id 0
        now[0] += ros2_topics.MARKER_TOPIC_IDLE_S + 1
        t.write(many_ids(0, 1))  # id 0 returns: declared again
        assert wait_until(lambda: len(peer.samples("/front/marker_0/pose")) >= 4, 10.0)
        got = peer.samples("/front/marker_0/pose")
        assert len({s.gid for s in got}) == 2 and got[-1].seq == 1
        peer.check_sequence("/front/marker_0/pose")
        assert peer.problems == []
        t.close()
    finally:
        peer.close()
        session.close()


def test_two_nodes_on_one_session_number_their_entities_with_one_counter() -> None:
    # rmw_zenoh numbers the entities of a context (one Zenoh session) with one counter,
    # nodes included: the graph cache tells nodes of one session apart by that id.
    own = free_port()
    session = open_session(ZenohOptions(listen=(f"tcp/127.0.0.1:{own}",), connect=()))
    peer = RmwZenohPeer([f"tcp/127.0.0.1:{own}"])
    try:
        a = open_node(session, "rmw_zenoh", name="retrocam")
        a.publisher("/a", messages.POSE_ARRAY)
        b = open_node(session, "rmw_zenoh", name="retrocam")  # a namesake on the same session
        b.publisher("/b", messages.POSE_ARRAY)
        assert wait_until(lambda: len(peer.discover()) == 4, 10.0)
        ids = sorted((e.node_id, e.entity_id) for e in peer.entities)
        assert len({e.entity_id for e in peer.entities}) == 4, ids
        assert len({e.node_id for e in peer.entities if e.kind == "NN"}) == 2, ids
        a.close()
        b.close()
    finally:
        peer.close()
        session.close()
