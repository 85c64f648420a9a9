"""The ROS 2 messages retrocam publishes, checked as a ROS 2 subscriber would see them.

Every message is encoded to CDR and decoded again with rosbags before it is
looked at, so what is checked is what crosses the wire. Geometry is checked
with code written here from the definitions (quaternion products, the
marker's corner layout), not with the helpers the builders use.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from retrocam.camera_model import CameraModel
from retrocam.detect import Detection
from retrocam.frame_ids import CameraFrames
from retrocam.frames import Frame, FramePair
from retrocam.fuse import MarkerPose, StreamPose
from retrocam.geometry import Transform, pose_retract, rotation_exp
from retrocam.recording.messages import time_to_ns, transform_of
from retrocam.recording.tf import TfGraph
from retrocam.result import PairResult
from retrocam.robot.config import MountConfig
from retrocam.robot.frames import CameraPlacement, FrameTree
from retrocam.robot.result import RobotMarker, RobotResult
from retrocam.ros2 import diagnostics, markers, messages, tf

DEVICE_NS = 5_000_000_000  # the device's clock: seconds since power-on
HOST_NS = 1_765_000_000_123_456_789  # the host clock: what every header must carry
MODEL = CameraModel.pinhole(8, 6, 5.0)


def roundtrip(msg: Any, msgtype: str) -> Any:
    return messages.decode(messages.encode(msg, msgtype), msgtype)


def facing(t: tuple[float, float, float], tilt: tuple[float, float, float]) -> Transform:
    """A marker facing the camera (its z towards the lens), tilted by a rotation vector."""
    R_face = np.diag([1.0, -1.0, -1.0])  # 180 degrees about x
    return Transform(rotation_exp(tilt) @ R_face, np.asarray(t, dtype=float))


def cov_with_cross_terms(seed: int) -> np.ndarray:
    """A full 6x6 covariance: 1-5 mm, 0.5-3 degrees, every pair correlated."""
    rng = np.random.default_rng(seed)
    sig = np.array([0.001, 0.002, 0.005, math.radians(0.5), math.radians(1.5), math.radians(3)])
    A = rng.normal(size=(6, 6))
    corr = A @ A.T
    d = np.sqrt(np.diag(corr))
    corr = corr / np.outer(d, d)
    return corr * np.outer(sig, sig)


def marker_pose(marker_id: int, T: Transform, cov: np.ndarray | None, size: float) -> MarkerPose:
    det = Detection(marker_id, "color", np.zeros((4, 2)), size)
    stream = StreamPose(T, 0.1, 50.0, 1.0, False, det, cov)
    return MarkerPose(marker_id, ("color", "ir"), T, color=stream, cov=cov)


def pair_result(camera: str, marker_list: list[MarkerPose]) -> PairResult:
    frames = CameraFrames.of(camera)
    color = Frame(
        np.zeros((6, 8, 3), np.uint8), DEVICE_NS, HOST_NS - 7, 3, MODEL, frames.color_optical
    )
    ir = Frame(np.zeros((6, 8), np.uint8), DEVICE_NS, HOST_NS - 7, 3, MODEL, frames.ir_optical)
    T_color_ir = Transform.from_quat((0.0, 0.0, 0.0087, 0.99996), (-0.015, 0.0002, 0.0001))
    pair = FramePair(color, ir, T_color_ir, camera, 3, host_stamp=HOST_NS)
    return PairResult(pair, (), (), tuple(marker_list))


@pytest.fixture
def result() -> PairResult:
    return pair_result(
        "front",
        [
            marker_pose(
                23, facing((0.1, -0.05, 0.9), (0.2, 0.1, 0.3)), cov_with_cross_terms(1), 0.10
            ),
            marker_pose(7, facing((-0.2, 0.1, 1.4), (-0.3, 0.0, 0.1)), None, 0.15),
        ],
    )


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of (x, y, z, w) quaternions; either may be a stack (N, 4)."""
    ax, ay, az, aw = np.moveaxis(np.asarray(a, dtype=float), -1, 0)
    bx, by, bz, bw = np.moveaxis(np.asarray(b, dtype=float), -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def quat_exp(w: np.ndarray) -> np.ndarray:
    """Unit quaternions (N, 4) of rotation vectors (N, 3)."""
    angle = np.linalg.norm(w, axis=1, keepdims=True)
    axis = w / np.maximum(angle, 1e-300)
    return np.hstack([np.sin(angle / 2) * axis, np.cos(angle / 2)])


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Vectors (N, 3) rotated by the unit quaternion q (4,): q v q^-1."""
    q_inv = np.array([*(-q[:3]), q[3]])
    pure = np.hstack([v, np.zeros((len(v), 1))])
    return quat_mul(quat_mul(q, pure), q_inv)[:, :3]


def spread_the_ros_way(
    T_hat: Transform, draws: np.ndarray, mean: Transform, T_left: Transform | None = None
) -> np.ndarray:
    """Each draw d = (dt, dtheta) applied to ``T_hat`` as the covariance convention says
    (t + dt, Exp(dtheta) R), optionally seen through ``T_left`` (T_left @ sample), then
    measured against ``mean`` the ROS way: position minus the mean's, and the rotation
    vector of q_sample * q_mean^-1. All in quaternions written out here, for all draws
    at once (``ros_error`` is the same for one pose)."""
    q = quat_mul(quat_exp(draws[:, 3:]), T_hat.quat)
    t = T_hat.t + draws[:, :3]
    if T_left is not None:
        q = quat_mul(T_left.quat, q)
        t = quat_rotate(T_left.quat, t) + T_left.t
    q_mean_inv = np.array([*(-mean.quat[:3]), mean.quat[3]])
    dq = quat_mul(q, q_mean_inv)
    dq = np.where(dq[:, 3:] >= 0, dq, -dq)
    vec = np.linalg.norm(dq[:, :3], axis=1, keepdims=True)
    angle = 2.0 * np.arctan2(vec, dq[:, 3:])
    return np.hstack([t - mean.t, angle * dq[:, :3] / np.maximum(vec, 1e-300)])


def quat_to_matrix(q: Any) -> np.ndarray:
    x, y, z, w = (q.x, q.y, q.z, q.w) if hasattr(q, "w") else q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def msg_transform(p: Any) -> Transform:
    return Transform(
        quat_to_matrix(p.orientation), np.array([p.position.x, p.position.y, p.position.z])
    )


def ros_error(sample: Transform, mean: Transform) -> list[float]:
    """A pose's error the ROS way: position minus mean in the header frame, and the rotation
    vector of q_sample * q_mean^-1 (a rotation about the header frame's fixed axes)."""
    q_mean_inv = np.array([*(-mean.quat[:3]), mean.quat[3]])
    dq = quat_mul(sample.quat, q_mean_inv)
    dq = dq if dq[3] >= 0 else -dq
    angle = 2.0 * math.atan2(np.linalg.norm(dq[:3]), dq[3])
    axis = dq[:3] / max(np.linalg.norm(dq[:3]), 1e-300)
    return [*(sample.t - mean.t), *(angle * axis)]


# -- headers and decoding ---------------------------------------------------------------------


def test_every_message_decodes_with_the_host_stamp_and_the_colour_optical_frame(
    result: PairResult,
) -> None:
    ms = messages.pair_markers(result)
    built = {
        messages.POSE_ARRAY: messages.pose_array(ms),
        messages.MARKER_POINTS: messages.marker_points(ms),
        messages.POSE_WITH_COVARIANCE: messages.pose_with_covariance(ms, ms.markers[0]),
        messages.TF_MESSAGE: tf.marker_transforms(ms, CameraFrames.of("front").marker),
    }
    for msgtype, msg in built.items():
        got = roundtrip(msg, msgtype)
        hdr = got.transforms[0].header if msgtype == messages.TF_MESSAGE else got.header
        # The host stamp, never the device's (5 s since power-on) nor the frame's arrival.
        assert time_to_ns(hdr.stamp) == HOST_NS, msgtype
        assert hdr.frame_id == "front_color_optical_frame", msgtype
    drawn = roundtrip(markers.marker_array(ms, "front"), messages.MARKER_ARRAY)
    for m in drawn.markers:
        assert time_to_ns(m.header.stamp) == HOST_NS
        assert m.header.frame_id == "front_color_optical_frame"
    ids = roundtrip(messages.marker_ids(ms), messages.MARKER_IDS)
    assert list(ids.data) == [23, 7]


def test_poses_and_stamped_ids_are_in_the_same_order(result: PairResult) -> None:
    ms = messages.pair_markers(result)
    poses = roundtrip(messages.pose_array(ms), messages.POSE_ARRAY)
    cloud = roundtrip(messages.marker_points(ms), messages.MARKER_POINTS)
    assert cloud.header == poses.header  # exact-time pairing needs identical headers
    assert (cloud.width, cloud.height, cloud.point_step, cloud.row_step) == (2, 1, 16, 32)
    layout = {f.name: (f.offset, f.datatype, f.count) for f in cloud.fields}
    assert layout == {"x": (0, 7, 1), "y": (4, 7, 1), "z": (8, 7, 1), "id": (12, 5, 1)}
    pts = np.frombuffer(cloud.data.tobytes(), dtype=messages.POINT_DTYPE)
    assert list(pts["id"]) == [23, 7]
    for p, pose, m in zip(pts, poses.poses, result.markers, strict=True):
        # float32 centres: within 0.1 um of the float64 pose at these distances (< 2 m).
        assert [p["x"], p["y"], p["z"]] == pytest.approx(m.T_color_marker.t, abs=1e-7)
        assert msg_transform(pose).almost_equal(m.T_color_marker, atol_m=1e-12, atol_rad=1e-9)


def test_an_empty_pair_still_publishes_empty_arrays_with_a_header() -> None:
    ms = messages.pair_markers(pair_result("side", []))
    cloud = roundtrip(messages.marker_points(ms), messages.MARKER_POINTS)
    poses = roundtrip(messages.pose_array(ms), messages.POSE_ARRAY)
    assert cloud.width == 0 and poses.poses == [] and cloud.header == poses.header
    drawn = roundtrip(markers.marker_array(ms, "side"), messages.MARKER_ARRAY)
    assert [m.action for m in drawn.markers] == [3]  # DELETEALL only: the old drawings go


# -- covariance ---------------------------------------------------------------------------------


def test_pose_covariance_matches_ros_convention_by_monte_carlo(result: PairResult) -> None:
    """Poses spread by retrocam's covariance, measured the ROS way, give the published matrix.

    ROS (PoseWithCovariance, and tf2's blockdiag(R, R) covariance transform):
    position error additive in the header frame; rotation error a small rotation
    about the header frame's fixed X, Y, Z axes, here read from the quaternion
    q_sample * q_mean^-1 written out by hand. 40 000 samples: each entry's
    sampling error is about sigma_i sigma_j / sqrt(N) = 0.5 % of the largest
    entry; the tolerance is 3 % of it. On the diagonal a variance's relative
    sampling error is sqrt(2 / N) = 0.7 %; the tolerance is 3 % relative.
    """
    ms = messages.pair_markers(result)
    m = ms.markers[0]
    got = roundtrip(messages.pose_with_covariance(ms, m), messages.POSE_WITH_COVARIANCE)
    C = np.asarray(got.pose.covariance).reshape(6, 6)  # row-major
    mean = msg_transform(got.pose.pose)
    rng = np.random.default_rng(4)
    assert m.cov is not None
    draws = rng.multivariate_normal(np.zeros(6), m.cov, size=40_000)
    # Poses as retrocam's covariance spreads them, measured the ROS way.
    errs = spread_the_ros_way(m.T_frame_marker, draws, mean)
    # The batch agrees with the one-pose reading through retrocam's own retraction.
    for d, e in zip(draws[:3], errs[:3], strict=True):
        assert ros_error(pose_retract(m.T_frame_marker, d), mean) == pytest.approx(e, abs=1e-12)
    empirical = np.cov(errs.T)
    scale = np.max(np.abs(C))
    np.testing.assert_allclose(empirical, C, atol=0.03 * scale)
    np.testing.assert_allclose(np.diag(empirical), np.diag(C), rtol=0.03)
    # The same samples read with the rotation about the marker's own axes (the other
    # convention) miss by several times the tolerance: the test tells the two apart at
    # this marker's attitude.
    R = mean.R
    local = errs.copy()
    local[:, 3:] = errs[:, 3:] @ R  # R^T w, per row
    assert np.max(np.abs(np.cov(local.T) - C)) > 0.1 * scale


def test_a_marker_without_covariance_gets_no_pose_with_covariance(result: PairResult) -> None:
    ms = messages.pair_markers(result)
    assert ms.markers[1].cov is None
    assert messages.pose_with_covariance(ms, ms.markers[1]) is None


def test_covariance_of_the_wrong_shape_is_refused() -> None:
    with pytest.raises(ValueError, match="6x6"):
        messages.ros_covariance(np.eye(3))


# -- drawings -----------------------------------------------------------------------------------


def test_squares_have_the_markers_corners_and_labels_carry_the_ids(result: PairResult) -> None:
    ms = messages.pair_markers(result)
    drawn = roundtrip(markers.marker_array(ms, "front"), messages.MARKER_ARRAY)
    first, *rest = drawn.markers
    assert first.action == 3  # DELETEALL first
    squares = [d for d in rest if d.type == 1]
    labels = [d for d in rest if d.type == 9]
    assert [s.id for s in squares] == [23, 7] and {s.ns for s in squares} == {"front"}
    assert [(lb.id, lb.text, lb.ns) for lb in labels] == [
        (23, "23", "front/ids"),
        (7, "7", "front/ids"),
    ]
    for sq, m in zip(squares, result.markers, strict=True):
        assert sq.lifetime.sec + sq.lifetime.nanosec * 1e-9 == pytest.approx(markers.LIFETIME_S)
        assert m.color is not None and m.color.detection.size_m is not None
        size = m.color.detection.size_m
        # The corners a viewer draws: the cube's top face at its pose ...
        T = msg_transform(sq.pose)
        hx, hy = sq.scale.x / 2, sq.scale.y / 2
        drawn_corners = T @ np.array([[sx * hx, sy * hy, 0.0] for sx in (-1, 1) for sy in (-1, 1)])
        # ... and the black square's corners in the marker frame (OpenCV: x right, y up, z out).
        h = size / 2
        truth = m.T_color_marker @ np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]])
        dist = np.linalg.norm(drawn_corners[:, None, :] - truth[None, :, :], axis=2)
        assert np.all(dist.min(axis=1) < 1e-9) and np.all(dist.min(axis=0) < 1e-9)
        assert sq.scale.z == pytest.approx(markers.THICKNESS_M)


# -- TF -----------------------------------------------------------------------------------------


def mounted_tree() -> FrameTree:
    mount = MountConfig(xyz=(0.3, -0.1, 0.8), rpy=(0.05, 0.4, -0.2), parent="base_link")
    return FrameTree.build({"front": CameraPlacement(CameraFrames.of("front"), mount)})


def test_the_tf_chain_from_the_robot_to_a_marker_equals_the_published_robot_pose(
    result: PairResult,
) -> None:
    """base_link -> front_link -> front_color_frame -> optical -> front_marker_23, composed from
    the decoded /tf_static and /tf, equals the fused pose published in base_link (1 nm, 1 nrad:
    float64 composition of four edges)."""
    tree = mounted_tree()
    static = tf.StaticTf(tree)
    assert static.update("front", result.pair.T_color_ir)
    graph = TfGraph()
    static_msg = roundtrip(static.message(HOST_NS), messages.TF_MESSAGE)
    for ts in static_msg.transforms:
        graph.add(*transform_of(ts))
    ms = messages.pair_markers(result)
    for ts in roundtrip(
        tf.marker_transforms(ms, tree.frames("front").marker), messages.TF_MESSAGE
    ).transforms:
        graph.add(*transform_of(ts))
    # The robot-frame result for this pair, as the robot stage makes it.
    T_out_opt = tree.T_output_color_optical("front")
    assert T_out_opt is not None
    robot = RobotResult(
        "base_link",
        HOST_NS,
        tuple(
            RobotMarker(m.id, T_out_opt @ m.T_color_marker, None, 0.1, ()) for m in result.markers
        ),
    )
    rs = messages.robot_markers(robot)
    fused_poses = roundtrip(messages.pose_array(rs), messages.POSE_ARRAY)
    assert fused_poses.header.frame_id == "base_link"
    for pose, m in zip(fused_poses.poses, result.markers, strict=True):
        chained = graph.lookup("base_link", f"front_marker_{m.id}")
        assert chained is not None
        assert chained.almost_equal(msg_transform(pose), atol_m=1e-9, atol_rad=1e-9)
    # The fused markers' own frames hang off the output frame and agree too.
    for ts in roundtrip(
        tf.marker_transforms(rs, tf.fused_marker_frame), messages.TF_MESSAGE
    ).transforms:
        parent, child, T = transform_of(ts)
        assert parent == "base_link" and child.startswith("marker_")
        graph.add(parent, child, T)
    for m in result.markers:
        a = graph.lookup(f"front_marker_{m.id}", f"marker_{m.id}")
        assert a is not None and a.almost_equal(Transform.identity(), atol_m=1e-9, atol_rad=1e-9)


def test_tf_static_holds_every_camera_and_changes_only_with_the_extrinsics() -> None:
    static = tf.StaticTf()
    T = Transform.from_quat((0, 0, 0, 1), (-0.015, 0, 0))
    assert static.update("front", T)
    assert static.update("side", T)
    assert not static.update("front", Transform.from_quat((0, 0, 0, 1), (-0.015 + 1e-8, 0, 0)))
    msg = roundtrip(static.message(HOST_NS), messages.TF_MESSAGE)
    # One message with both cameras: transient local keeps only the last one.
    children = {ts.child_frame_id for ts in msg.transforms}
    assert children >= {
        "front_color_optical_frame",
        "front_ir_optical_frame",
        "side_ir_optical_frame",
    }
    assert static.update("front", Transform.from_quat((0, 0, 0, 1), (-0.016, 0, 0)))
    graph = TfGraph()
    for ts in roundtrip(static.message(HOST_NS), messages.TF_MESSAGE).transforms:
        graph.add(*transform_of(ts))
    T_c_i = graph.lookup("front_color_optical_frame", "front_ir_optical_frame")
    assert T_c_i is not None and T_c_i.t == pytest.approx([-0.016, 0, 0], abs=1e-12)


def test_a_camera_without_frame_prefix_collides_with_the_fused_frames() -> None:
    tree = FrameTree.build({"front": CameraPlacement(CameraFrames.of("front", ""), None)})
    assert tf.StaticTf(tree).collides("front")
    assert not tf.StaticTf().collides("front")


# -- diagnostics --------------------------------------------------------------------------------


def cam_status(**kw: Any) -> dict[str, Any]:
    base: dict[str, Any] = {
        "camera": "front",
        "backend": "realsense",
        "state": "streaming",
        "error": "",
        "device": {"model": "Intel RealSense D435", "serial": "123456", "connection": "USB 3.2"},
        "fps_in": 30.0,
        "fps_out": 30.0,
        "pairs_in": 100,
        "processed": 100,
        "failed": 0,
        "dropped": 0,
        "dropped_frames": 0,
        "lost": 3,
        "processing_error": "",
        "latency_ms": {"p50": 12.0, "p90": 15.0, "p99": 20.0},
        "emitter": {"mode": "on", "laser_power_mw": 150.0},
    }
    base.update(kw)
    return base


def snapshot(cam: dict[str, Any]) -> dict[str, Any]:
    return {
        "cameras": {"front": cam},
        "outputs": {"zenoh": {"written": 5, "dropped": 0, "failed": 0}},
    }


def levels(*cams: dict[str, Any]) -> list[tuple[int, str]]:
    """The camera's (level, message) in each of a sequence of reports."""
    d = diagnostics.Diagnostics("retrocam", 1.0)
    out = []
    for i, cam in enumerate(cams):
        msg = roundtrip(d.message(snapshot(cam), HOST_NS + i), messages.DIAGNOSTIC_ARRAY)
        st = msg.status[0]
        assert st.name == "retrocam: front" and st.hardware_id == "123456"
        out.append((st.level, st.message))
    return out


def test_a_healthy_camera_is_ok_with_its_numbers() -> None:
    d = diagnostics.Diagnostics("retrocam", 1.0)
    msg = roundtrip(d.message(snapshot(cam_status()), HOST_NS), messages.DIAGNOSTIC_ARRAY)
    assert time_to_ns(msg.header.stamp) == HOST_NS
    st = msg.status[0]
    values = {kv.key: kv.value for kv in st.values}
    assert st.level == 0 and "30.0" in st.message
    assert values["latency_ms.p99"] == "20.0" and values["emitter.mode"] == "on"
    assert values["device.serial"] == "123456"
    assert values["lost"] == "3"  # pairs lost with a camera's process that died
    assert msg.status[1].name == "retrocam: outputs" and msg.status[1].level == 0


def test_a_stalled_camera_is_an_error() -> None:
    # Still "streaming", but no pair arrived between two reports.
    got = levels(cam_status(), cam_status())
    assert got[1][0] == 2 and "no frame pair" in got[1][1]


def test_a_lost_device_and_a_failed_camera_are_errors_with_the_reason() -> None:
    got = levels(cam_status(state="reconnecting", error="device lost: USB reset"))
    assert got == [(2, "reconnecting: device lost: USB reset")]
    assert levels(cam_status(state="failed", error="no such file"))[0][0] == 2


def test_drops_and_some_failures_warn_and_all_failures_are_an_error() -> None:
    got = levels(cam_status(), cam_status(pairs_in=130, processed=125, dropped=5))
    assert got[1][0] == 1 and "5 pairs dropped" in got[1][1]
    got = levels(
        cam_status(),
        cam_status(pairs_in=130, processed=100, failed=30, processing_error="ValueError: x"),
    )
    assert got[1][0] == 2 and "ValueError" in got[1][1]


def test_an_ended_replay_is_stale_and_an_opening_camera_warns() -> None:
    assert levels(cam_status(state="ended"))[0] == (3, "source ended")
    assert levels(cam_status(state="opening"))[0][0] == 1


def test_diagnostics_are_spaced_by_their_period() -> None:
    d = diagnostics.Diagnostics("retrocam", 2.0)
    assert d.due(HOST_NS)
    d.message(snapshot(cam_status()), HOST_NS)
    assert not d.due(HOST_NS + 1_000_000_000)
    assert d.due(HOST_NS + 2_000_000_000)


def test_reports_remembered_without_a_subscriber_are_the_baseline() -> None:
    # Nobody listened to the first report; the next message still sees the stall.
    d = diagnostics.Diagnostics("retrocam", 1.0)
    d.remember(snapshot(cam_status()), HOST_NS)
    msg = d.message(snapshot(cam_status()), HOST_NS + 1_000_000_000)
    assert msg.status[0].level == diagnostics.ERROR


def test_cameras_that_disagree_make_the_robot_frame_warn() -> None:
    d = diagnostics.Diagnostics("retrocam", 1.0)
    robot = {"frame": "base_link", "inconsistent": 0, "dropped": 0, "errors": 0, "fused": 10}
    first = {**snapshot(cam_status()), "robot": robot}
    msg = roundtrip(d.message(first, HOST_NS), messages.DIAGNOSTIC_ARRAY)
    st = msg.status[-1]
    assert (st.name, st.level, st.message) == ("retrocam: robot frame", 0, "in base_link")
    later = {**snapshot(cam_status(pairs_in=130)), "robot": {**robot, "inconsistent": 3}}
    st = d.message(later, HOST_NS + 10**9).status[-1]
    assert st.level == diagnostics.WARN and "3 markers" in st.message and "mounts" in st.message


def test_the_fused_pose_covariance_in_base_link_matches_poses_moved_there(
    result: PairResult,
) -> None:
    """The whole way of a covariance: a camera's pose spread in its optical frame, each sample
    moved into base_link by the mount's chain, measured the ROS way in base_link, against the
    robot-frame PoseWithCovarianceStamped (robot/transform.py's move, then this module's message).
    Same sampling tolerance as above: 3 % of the largest entry."""
    from retrocam.robot.transform import pose_to_frame

    T_out_opt = mounted_tree().T_output_color_optical("front")
    assert T_out_opt is not None
    m = result.markers[0]
    assert m.cov is not None
    T_fused, cov_fused = pose_to_frame(T_out_opt, m.T_color_marker, m.cov)
    robot = RobotResult("base_link", HOST_NS, (RobotMarker(m.id, T_fused, cov_fused, 0.1, ()),))
    rs = messages.robot_markers(robot)
    got = roundtrip(messages.pose_with_covariance(rs, rs.markers[0]), messages.POSE_WITH_COVARIANCE)
    assert got.header.frame_id == "base_link"
    C = np.asarray(got.pose.covariance).reshape(6, 6)
    mean = msg_transform(got.pose.pose)
    rng = np.random.default_rng(9)
    draws = rng.multivariate_normal(np.zeros(6), m.cov, size=40_000)
    # Each sample seen from base_link, through the mount's chain.
    errs = spread_the_ros_way(m.T_color_marker, draws, mean, T_out_opt)
    for d, e in zip(draws[:3], errs[:3], strict=True):
        one = ros_error(T_out_opt @ pose_retract(m.T_color_marker, d), mean)
        assert one == pytest.approx(e, abs=1e-12)
    empirical = np.cov(errs.T)
    np.testing.assert_allclose(empirical, C, atol=0.03 * np.max(np.abs(C)))
