"""One robot-frame answer per marker across cameras: grouping, the bounded wait, fusion, the gate.

The grouping and waiting tests feed the fuser hand-made results (blank images,
poses with a known covariance) and time it with the real clock; the accuracy
test renders two simulated D435s at known mounts looking at one marker from
different sides and runs detection and fusion on the frames.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterable

import numpy as np

from retrocam.camera_model import CameraModel
from retrocam.frame_ids import CameraFrames
from retrocam.frames import Frame, FramePair
from retrocam.fuse import MarkerPose
from retrocam.geometry import Transform, pose_difference, pose_retract
from retrocam.outputs.base import Output
from retrocam.outputs.worker import OutputWorker
from retrocam.result import PairResult
from retrocam.robot.combine import Seen, combine
from retrocam.robot.config import MountConfig, RobotConfig
from retrocam.robot.frames import CameraPlacement, FrameTree
from retrocam.robot.multi_camera import RobotFuser
from retrocam.robot.result import RobotResult
from retrocam.stats import chi2_quantile

START_NS = 1_700_000_000_000_000_000
PERIOD_NS = 33_333_333  # 30 fps
_TINY = CameraModel.pinhole(8, 6, 5.0)
#: A marker 1.5 m ahead of base_link, 0.4 m up, facing back at the robot (its z axis to -x).
T_BASE_MARKER = Transform.from_euler_xyz((0.0, -math.pi / 2, 0.0), (1.5, 0.0, 0.4))
#: Two cameras, 0.3 m to either side, turned towards the marker.
MOUNTS = {
    "left": MountConfig(xyz=(0.0, 0.3, 0.4), rpy=(0.0, 0.0, -math.atan2(0.3, 1.5))),
    "right": MountConfig(xyz=(0.0, -0.3, 0.4), rpy=(0.0, 0.0, math.atan2(0.3, 1.5))),
}
COV = np.diag([0.002, 0.002, 0.008, 0.01, 0.01, 0.004]) ** 2


class Capture(Output):
    """Keeps what it is handed, with the moment it was written."""

    takes_robot = True

    def __init__(self) -> None:
        self.name = "capture"
        self.robot: list[tuple[float, RobotResult]] = []
        self.pairs = 0
        self.lock = threading.Lock()

    def write(self, result: PairResult) -> None:
        self.pairs += 1

    def write_robot(self, result: RobotResult) -> None:
        with self.lock:
            self.robot.append((time.monotonic(), result))


def _tree(mounted: Iterable[str] = ("left", "right"), extra: Iterable[str] = ()) -> FrameTree:
    cams = {n: CameraPlacement(CameraFrames.of(n), MOUNTS[n]) for n in mounted}
    cams.update({n: CameraPlacement(CameraFrames.of(n)) for n in extra})
    return FrameTree.build(cams)


def _result(camera: str, seq: int, markers: Iterable[MarkerPose], offset_ns: int = 0) -> PairResult:
    stamp = START_NS + seq * PERIOD_NS + offset_ns
    color = Frame(np.zeros((6, 8, 3), np.uint8), stamp, stamp, seq, _TINY)
    ir = Frame(np.zeros((6, 8), np.uint8), stamp, stamp, seq, _TINY)
    pair = FramePair(color, ir, Transform.identity(), camera, seq, host_stamp=stamp)
    return PairResult(pair, (), (), tuple(markers))


def _seen_by(
    tree: FrameTree, camera: str, marker_id: int = 7, T_base: Transform = T_BASE_MARKER
) -> MarkerPose:
    """The marker as ``camera`` sees it (exactly), with ``COV`` in its colour optical frame."""
    T_out = tree.T_output_color_optical(camera)
    assert T_out is not None
    return MarkerPose(marker_id, ("color",), T_out.inverse() @ T_base, cov=COV)


def _fuser(tree: FrameTree, capture: Capture, **robot: object) -> tuple[RobotFuser, OutputWorker]:
    worker = OutputWorker(capture, "drop_oldest", 1000)
    worker.start()
    fuser = RobotFuser(tree, RobotConfig(**robot), [worker], lambda i: 0.15)  # type: ignore[arg-type]
    fuser.start()
    return fuser, worker


def _finish(fuser: RobotFuser, worker: OutputWorker) -> None:
    fuser.close()
    assert fuser.join(2.0)
    assert worker.close(2.0)


# -- the pieces --------------------------------------------------------------------------------


def test_both_cameras_see_the_marker_where_it_is() -> None:
    tree = _tree()
    for cam in ("left", "right"):
        T_out = tree.T_output_color_optical(cam)
        assert T_out is not None
        T_cam = T_out.inverse() @ T_BASE_MARKER
        # In front of the camera (optical z forward), about 1.53 m away.
        assert T_cam.t[2] > 1.4
        assert abs(np.linalg.norm(T_cam.t) - math.hypot(1.5, 0.3)) < 1e-9


def test_combine_fuses_in_information_form_and_weighs_by_share() -> None:
    rng = np.random.default_rng(1)
    cov_a, cov_b = COV, COV * 4.0
    a = Seen("a", 1, START_NS, T_BASE_MARKER, cov_a)
    d = rng.normal(size=6) * np.sqrt(np.diag(cov_b))

    b = Seen("b", 1, START_NS, pose_retract(T_BASE_MARKER, d), cov_b)
    m = combine(7, 0.15, [b, a], 0.999)
    assert m.cameras == ("a", "b")
    assert m.consistent is True
    # Information adds: cov = (cov_a^-1 + cov_b^-1)^-1 = cov_a * 4/5; shares 0.8 and 0.2.
    np.testing.assert_allclose(m.cov, cov_a * 0.8, rtol=1e-9)
    assert [round(c.weight, 9) for c in m.contributions] == [0.8, 0.2]
    # The fused pose lies a fifth of the way from a to b (to first order).
    np.testing.assert_allclose(pose_difference(T_BASE_MARKER, m.T_frame_marker), d / 5, atol=1e-6)


def test_combine_publishes_the_more_certain_camera_when_they_disagree() -> None:

    a = Seen("a", 1, START_NS, T_BASE_MARKER, COV)
    b = Seen("b", 1, START_NS, pose_retract(T_BASE_MARKER, [0.05, 0, 0, 0, 0, 0]), COV * 2)
    m = combine(7, 0.15, [a, b], 0.999)
    assert m.consistent is False
    assert m.cameras_d2 is not None and m.cameras_d2 > chi2_quantile(0.999, 6)
    assert m.T_frame_marker.almost_equal(T_BASE_MARKER)
    assert [c.weight for c in m.contributions] == [1.0, 0.0]


# -- the fuser: grouping and waiting -----------------------------------------------------------


def test_two_cameras_one_instant_one_fused_result() -> None:
    tree = _tree()
    cap = Capture()
    fuser, worker = _fuser(tree, cap, wait_ms=200.0)
    for seq in range(5):
        fuser.submit(_result("left", seq, [_seen_by(tree, "left")]))
        fuser.submit(_result("right", seq, [_seen_by(tree, "right")], offset_ns=4_000_000))
    _finish(fuser, worker)
    results = [r for _, r in cap.robot]
    fused = [r for r in results if r.markers and len(r.markers[0].contributions) == 2]
    # The first instant cannot wait for "right" (never seen yet); the other four fuse.
    assert len(fused) == 4
    for r in fused:
        assert r.frame_id == "base_link"
        assert (
            r.stamp_ns == START_NS + int(r.markers[0].contributions[1].seq) * PERIOD_NS + 4_000_000
        )
        assert r.markers[0].T_frame_marker.almost_equal(T_BASE_MARKER, atol_m=1e-9, atol_rad=1e-9)
    c = fuser.counters()
    assert c["fused"] == 4 and c["timeouts"] == 0 and c["late"] == 1


def test_a_marker_only_one_camera_sees_is_not_delayed() -> None:
    """Marker 7 seen by left only, right sees marker 9: neither waits for the other.

    The added latency (arrival at the fuser to the robot result's write) stays
    far below the 300 ms wait: under 30 ms at p99 on a loaded 2-core machine.
    """
    tree = _tree()
    cap = Capture()
    fuser, worker = _fuser(tree, cap, wait_ms=300.0)
    sent: dict[tuple[str, int], float] = {}
    for seq in range(20):
        for cam, mid in (("left", 7), ("right", 9)):
            sent[(cam, seq)] = time.monotonic()
            fuser.submit(_result(cam, seq, [_seen_by(tree, cam, mid)]))
        time.sleep(0.005)
    _finish(fuser, worker)
    lat = []
    for t, r in cap.robot:
        for m in r.markers:
            c = m.contributions[0]
            lat.append(t - sent[(c.camera, c.seq)])
    assert len(lat) == 40
    assert max(lat) < 0.03
    assert fuser.counters()["waits"] == 0


def test_a_camera_that_stops_stalls_the_other_for_at_most_the_wait() -> None:
    tree = _tree()
    cap = Capture()
    wait_s = 0.08
    fuser, worker = _fuser(tree, cap, wait_ms=wait_s * 1000)
    sent = {}
    for seq in range(30):
        sent[seq] = time.monotonic()
        fuser.submit(_result("left", seq, [_seen_by(tree, "left")]))
        if seq < 10:
            fuser.submit(_result("right", seq, [_seen_by(tree, "right")]))
        time.sleep(PERIOD_NS / 1e9)
    time.sleep(0.3)
    _finish(fuser, worker)
    lat = {}
    for t, r in cap.robot:
        for m in r.markers:
            for c in m.contributions:
                if c.camera == "left":
                    lat[c.seq] = t - sent[c.seq]
    assert sorted(lat) == list(range(30))
    after = [lat[s] for s in range(10, 30)]
    # Waited for at most wait_ms (plus scheduling), and only while "right" still seemed alive:
    # recent_frames (3) frame intervals after its last result, then not at all.
    assert max(after) < wait_s + 0.03
    assert sum(1 for v in after if v > wait_s / 2) <= 4
    c = fuser.counters()
    assert 1 <= c["timeouts"] <= 4


def test_an_unmounted_camera_gets_its_own_optical_frame_at_once() -> None:
    tree = _tree(mounted=("left",), extra=("front",))
    cap = Capture()
    fuser, worker = _fuser(tree, cap, wait_ms=500.0)
    T = Transform(t=np.array([0.1, 0.0, 1.0]))
    fuser.submit(_result("front", 0, [MarkerPose(3, ("color",), T, cov=COV)]))
    _finish(fuser, worker)
    [(_, r)] = cap.robot
    assert r.frame_id == "front_color_optical_frame"
    assert r.markers[0].T_frame_marker.almost_equal(T)
    assert fuser.counters()["unmounted"] == 1
