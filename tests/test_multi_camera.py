"""One robot-frame answer per marker across cameras: grouping, the bounded wait, fusion, the gate.

The grouping and waiting tests feed the fuser hand-made results (blank images,
poses with a known covariance) and time it with the real clock; the accuracy
test renders two simulated D435s at known mounts looking at one marker from
different sides and runs detection and fusion on the frames.
"""

from __future__ import annotations

import functools
import json
import math
import threading
import time
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import pytest

from retrocam.camera_model import CameraModel
from retrocam.config import parse_config
from retrocam.detect import MarkerDetector
from retrocam.detector_config import MarkersConfig
from retrocam.dictionary import load_dictionary
from retrocam.frame_ids import CameraFrames, optical_frame
from retrocam.frames import Frame, FramePair, MarkerTruth
from retrocam.fuse import MarkerPose
from retrocam.geometry import Transform, pose_difference, pose_retract
from retrocam.outputs.base import Output
from retrocam.outputs.worker import OutputWorker
from retrocam.pipeline import PairProcessor
from retrocam.pose_fusion import mahalanobis2
from retrocam.result import PairResult
from retrocam.robot.combine import Seen, combine
from retrocam.robot.config import MountConfig, RobotConfig
from retrocam.robot.frames import CameraPlacement, FrameTree
from retrocam.robot.multi_camera import RobotFuser
from retrocam.robot.result import RobotResult
from retrocam.sim.imaging import render_color, render_ir
from retrocam.sim.sensors import preset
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

    The fuser's own count of waits is the direct evidence. The added latency
    (arrival at the fuser to the robot result's write) backs it up: typically
    1-7 ms on a loaded 2-core machine, so the median is held under 10 ms, and
    every result under the 300 ms a wait would cost. A single bound on the
    maximum is not held: once, on a CI machine, one instant's two results were
    held up 190-220 ms together by a stall of the whole process (a collection
    of the suite's heap, or the machine descheduled), which no fuser causes.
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
    c = fuser.counters()
    assert c["waits"] == 0 and c["timeouts"] == 0
    assert float(np.median(lat)) < 0.01
    assert max(lat) < 0.3


def test_two_copies_of_an_id_give_one_robot_frame_marker() -> None:
    """The fuser knows markers by id (docs/robot-frame.md): of one camera's two copies
    of marker 7, listed by id then distance as fusion lists them, the robot frame
    has one marker, the one listed last, the farther."""
    tree = _tree(mounted=("left",))
    cap = Capture()
    fuser, worker = _fuser(tree, cap)
    near = _seen_by(
        tree, "left", T_base=Transform.from_euler_xyz((0.0, -math.pi / 2, 0.0), (1.0, 0.0, 0.4))
    )
    far = _seen_by(tree, "left")
    for seq in range(3):
        fuser.submit(_result("left", seq, [near, far]))
    _finish(fuser, worker)
    assert cap.robot
    for _, r in cap.robot:
        (m,) = r.markers
        np.testing.assert_allclose(m.T_frame_marker.t, T_BASE_MARKER.t, atol=1e-9)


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
    time.sleep(1.0)
    _finish(fuser, worker)
    lat = {}
    for t, r in cap.robot:
        for m in r.markers:
            for c in m.contributions:
                if c.camera == "left":
                    lat[c.seq] = t - sent[c.seq]
    assert sorted(lat) == list(range(30))
    after = [lat[s] for s in range(10, 30)]
    # Waited for at most wait_ms, and only while "right" still seemed alive: recent_frames
    # (3) frame intervals after its last result, then not at all. A wait that never ended
    # would hold seq 10 for the second slept after the loop; the 0.4 s over the wait is
    # room for a stall of the whole process (one of 200 ms was seen in CI), which can land
    # on any instant. Typically the longest is 81 ms.
    assert max(after) < wait_s + 0.4
    # ... and no instant waits past wait_ms but the one a stall may hold up: a fuser
    # waiting longer than told would hold every instant that waits.
    assert sum(1 for v in after if v > wait_s + 0.03) <= 1
    # Up to 4 instants wait for "right" (those while it seemed alive), and a stall can
    # slow one more.
    assert sum(1 for v in after if v > wait_s / 2) <= 5
    c = fuser.counters()
    assert c["timeouts"] <= 4  # a stall only shortens the waits
    # "right" seemed alive when seq 10 came, unless a stall held the loop between seq 9
    # and seq 10 past its recent_frames window.
    if sent[10] - sent[9] < 2 * PERIOD_NS / 1e9:
        assert c["timeouts"] >= 1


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


# -- accuracy on rendered frames ---------------------------------------------------------------

#: Wider apart for the rendered test: 0.6 m to either side of a marker 1.2 m ahead, so
#: each camera sees it turned by 27 degrees, from opposite sides.
WIDE = {
    "left": MountConfig(xyz=(0.0, 0.6, 0.4), rpy=(0.0, 0.0, -math.atan2(0.6, 1.2))),
    "right": MountConfig(xyz=(0.0, -0.6, 0.4), rpy=(0.0, 0.0, math.atan2(0.6, 1.2))),
}
#: The marker upright, facing the robot: its z axis to -x, its x axis to the robot's right.
T_WALL = Transform(
    np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]), np.array([1.2, 0.0, 0.4])
)
RENDERED_FRAMES = 40


def _wall_at(k: int) -> Transform:
    """Frame ``k``'s marker pose in base_link: 1.0 m to 2.2 m ahead, 0.2 m to either side,
    turned up to 20 degrees, so each frame's rendering errors differ."""
    s = k / (RENDERED_FRAMES - 1)
    turn = Transform.from_euler_xyz((0.0, 0.0, math.radians(20.0 * math.sin(5.0 * s))))
    return Transform(
        (turn @ T_WALL).R, np.array([1.0 + 1.2 * s, 0.2 * math.sin(7.0 * s), 0.4 + 0.1 * s])
    )


@functools.cache
def _processor() -> PairProcessor:
    d = load_dictionary("DICT_4X4_50")
    return PairProcessor(
        MarkerDetector(d, MarkersConfig(), None, "color"),
        MarkerDetector(d, MarkersConfig(), None, "ir"),
    )


def _rendered(tree: FrameTree, camera: str, k: int, seed: int) -> PairResult:
    """Frame ``k`` of ``camera`` rendered as a D435 sees the marker, detected and fused."""
    p = preset("d435")
    T_out = tree.T_output_color_optical(camera)
    assert T_out is not None
    truth = (MarkerTruth(7, T_out.inverse() @ _wall_at(k), 0.15),)
    rng = np.random.default_rng([seed, k])
    stamp = START_NS + k * PERIOD_NS
    img = render_color(p, truth, "DICT_4X4_50", rng)
    color = Frame(img, stamp, stamp, k, p.color, optical_frame(camera, "color"))
    img = render_ir(p, truth, "DICT_4X4_50", rng)
    ir = Frame(img, stamp + p.skew_ns, stamp, k, p.ir, optical_frame(camera, "ir"))
    return _processor().process(
        FramePair(color, ir, p.T_color_ir, camera, k, truth, host_stamp=stamp)
    )


def _wide_tree(shift_right_m: float = 0.0) -> FrameTree:
    right = WIDE["right"]
    moved = MountConfig(
        xyz=(right.xyz[0], right.xyz[1] + shift_right_m, right.xyz[2]), rpy=right.rpy
    )
    mounts = {"left": WIDE["left"], "right": moved}
    return FrameTree.build({n: CameraPlacement(CameraFrames.of(n), mounts[n]) for n in mounts})


@pytest.fixture(scope="module")
def rendered_pairs() -> tuple[list[PairResult], list[PairResult]]:
    tree = _wide_tree()
    left = [_rendered(tree, "left", k, seed=11) for k in range(RENDERED_FRAMES)]
    right = [_rendered(tree, "right", k, seed=12) for k in range(RENDERED_FRAMES)]
    return left, right


def _run_fuser(
    tree: FrameTree, left: list[PairResult], right: list[PairResult]
) -> tuple[list[RobotResult], dict[str, object]]:
    # Rendered first, then handed over at once: the fuser waits only for cameras that
    # still deliver, and rendering a pair takes longer than the frame interval.
    cap = Capture()
    fuser, worker = _fuser(tree, cap, wait_ms=1000.0)
    for a, b in zip(left, right, strict=True):  # as from recordings: lossless
        fuser.submit(a, lossless=True)
        fuser.submit(b, lossless=True)
    _finish(fuser, worker)
    return [r for _, r in cap.robot], fuser.counters()


@pytest.fixture(scope="module")
def rendered_run(
    rendered_pairs: tuple[list[PairResult], list[PairResult]],
) -> tuple[list[RobotResult], dict[str, object]]:
    return _run_fuser(_wide_tree(), *rendered_pairs)


def test_a_mount_off_by_a_centimetre_is_reported_not_averaged(rendered_pairs) -> None:  # type: ignore[no-untyped-def]
    """The right camera's mount 1 cm off sideways: the gate (0.999) catches most instants.

    Its poses then sit 1 cm from the left camera's, some 10 sigma of their
    sideways uncertainty: the fuser publishes the more certain camera's pose
    (weight 1) and marks the marker inconsistent instead of averaging.
    """
    results, counters = _run_fuser(_wide_tree(0.01), *rendered_pairs)
    two = [m for r in results for m in r.markers if len(m.contributions) == 2]
    flagged = [m for m in two if m.consistent is False]
    print(f"\nmount 1 cm off: {len(flagged)} of {len(two)} instants flagged inconsistent")
    assert len(flagged) >= 0.9 * len(two)
    assert counters["inconsistent"] == len(flagged)
    for m in flagged:
        chosen = [c for c in m.contributions if c.weight == 1.0]
        assert len(chosen) == 1 and m.T_frame_marker.almost_equal(chosen[0].T_frame_marker)


def test_rendered_cameras_agree_within_their_covariances(rendered_run) -> None:  # type: ignore[no-untyped-def]
    """Two cameras' robot-frame poses of one marker, frame by frame.

    Each camera's pose comes with the covariance fusion gives it; moved into
    base_link, the two should differ by no more than the sum of both allows:
    d2 (6 dof) within the 0.99 quantile (16.8) in at least 80 % of the frames.
    Exact covariances would put 99 % there; measured (seeded, so repeatable):
    87 %, median d2 9.5 against chi-square's 5.3, i.e. the per-camera pose
    covariances of these renderings are about 1.8 times optimistic. That is
    the detector's covariance model, not the transform: the Monte Carlo test
    in test_robot_frame.py checks the transform on its own.
    """
    results, _ = rendered_run
    fused = [m for r in results for m in r.markers if len(m.contributions) == 2]
    assert len(fused) >= RENDERED_FRAMES - 2  # the first instant cannot wait: no history yet
    gate = chi2_quantile(0.99, 6)
    d2 = []
    for m in fused:
        a, b = m.contributions
        assert a.cov is not None and b.cov is not None
        d2.append(mahalanobis2(a.T_frame_marker, a.cov, b.T_frame_marker, b.cov))
    within = np.mean(np.array(d2) <= gate)
    print(f"\nd2 median {np.median(d2):.2f}, within the 0.99 gate: {within:.0%}")
    assert within >= 0.8


def test_rendered_fused_error_is_at_most_the_better_cameras(rendered_run) -> None:  # type: ignore[no-untyped-def]
    """RMS position and rotation error over the frames: fused <= 1.05 x the better camera's.

    Two independent estimates fused by information should beat both; the 5 %
    allowance covers the sampling noise of 40 frames in a ratio of RMS values.
    Measured: position 0.90 / 0.91 mm per camera, 0.25 mm fused; rotation
    0.45 / 0.34 degrees, 0.12 fused (the cameras look from opposite sides, so
    one's poorly measured depth and tilt are the other's well measured axes).
    """
    results, _ = rendered_run
    fused = [m for r in results for m in r.markers if len(m.contributions) == 2]
    err: dict[str, list[float]] = {"left": [], "right": [], "fused": []}
    rot: dict[str, list[float]] = {"left": [], "right": [], "fused": []}
    for m in fused:
        truth = _wall_at(m.contributions[0].seq)
        for c in m.contributions:
            e = pose_difference(truth, c.T_frame_marker)
            err[c.camera].append(float(np.linalg.norm(e[:3])))
            rot[c.camera].append(float(np.linalg.norm(e[3:])))
        e = pose_difference(truth, m.T_frame_marker)
        err["fused"].append(float(np.linalg.norm(e[:3])))
        rot["fused"].append(float(np.linalg.norm(e[3:])))
    rms = {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in err.items()}
    rms_rot = {k: float(np.degrees(np.sqrt(np.mean(np.square(v))))) for k, v in rot.items()}
    print("\nRMS position mm: " + ", ".join(f"{k} {v * 1000:.2f}" for k, v in rms.items()))
    print("RMS rotation deg: " + ", ".join(f"{k} {v:.3f}" for k, v in rms_rot.items()))
    assert rms["fused"] <= 1.05 * min(rms["left"], rms["right"])
    assert rms_rot["fused"] <= 1.05 * min(rms_rot["left"], rms_rot["right"])


# -- the daemon, end to end --------------------------------------------------------------------


def test_daemon_writes_robot_lines_beside_pair_lines(tmp_path: Path) -> None:
    """Two synthetic cameras on one mount (so they render one consistent scene) into jsonl.

    Pair lines stay as they were (they have ``camera``); robot lines have
    ``frame`` and no ``camera``, carry the markers in base_link, and fuse the
    two cameras' poses; the status reports the fuser's counters.
    """
    from retrocam.daemon import Daemon

    out = tmp_path / "poses.jsonl"
    mount = {"xyz": [0.1, 0.0, 0.5], "rpy": [0.0, 0.1, 0.0]}
    cam = {"backend": "synthetic", "preset": "d435", "speed": 0, "frames": 12, "mount": mount}
    cfg = parse_config(
        {
            "cameras": {"a": {**cam, "seed": 1}, "b": {**cam, "seed": 2}},
            "robot": {"wait_ms": 1000},
            "outputs": [{"jsonl": {"path": str(out)}}],
        },
        "test",
        tmp_path,
    )
    daemon = Daemon(cfg)
    assert daemon.run() == 0
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    pairs = [x for x in lines if "camera" in x]
    robot = [x for x in lines if "frame" in x]
    assert len(pairs) == 24
    assert robot and all("camera" not in x for x in robot)
    assert {x["frame"] for x in robot} == {"base_link"}
    two = [m for x in robot for m in x["markers"] if len(m["cameras"]) == 2]
    assert two, "no marker was fused from both cameras"
    for m in two:
        assert abs(sum(c["weight"] for c in m["cameras"]) - 1.0) < 1e-5
        assert len(m["cov"]) == 36
    # Each robot-frame pose is the mount applied to that camera's colour-frame pose.
    tree = cfg.frame_tree()
    T_out = tree.T_output_color_optical("a")
    assert T_out is not None
    by_seq = {(p["camera"], p["seq"]): p for p in pairs}
    for m in two:
        c = m["cameras"][0]
        pair = by_seq[(c["camera"], c["seq"])]
        [pm] = [x for x in pair["markers"] if x["id"] == m["id"]]
        expected = T_out @ Transform.from_quat(pm["q"], pm["t"])
        assert np.allclose(c["t"], expected.t, atol=2e-6)
    status = daemon.status()["robot"]
    assert status["frame"] == "base_link" and status["fused"] == len(two)


def test_robot_results_share_an_outputs_queue_and_its_policy() -> None:
    """drop_oldest for robot results as for pairs; their drops are counted under ``robot``."""
    cap = Capture()
    worker = OutputWorker(cap, "drop_oldest", 2)  # not started: the queue fills
    for k in range(3):
        assert worker.put_robot(RobotResult("base_link", START_NS + k, ()))
    worker.put(_result("left", 0, []))
    stats = worker.stats()
    assert stats.dropped == 2 and stats.dropped_by_camera == {"robot": 2}
    assert worker.close(1.0)
    assert [r.stamp_ns for _, r in cap.robot] == [START_NS + 2] and cap.pairs == 1

    class PairsOnly(Capture):
        takes_robot = False

    assert not OutputWorker(PairsOnly()).put_robot(RobotResult("base_link", START_NS, ()))


def test_a_second_camera_on_other_markers_adds_no_latency() -> None:
    """bench/robot_latency's load for 1.5 s: one camera, then two on different markers.

    Neither waits (no instant waits, no timeouts), and the median added latency
    with the second camera stays within 2 ms of the single camera's (both are a
    thread hand-over, ~0.3 ms; the allowance is for a loaded machine).
    """
    from bench.robot_latency import measure

    one = measure("one", seconds=1.5)
    two = measure("two_disjoint", seconds=1.5)
    assert two["counters"]["waits"] == 0 and two["counters"]["timeouts"] == 0
    assert one["latency_ms"]["n"] == 45 and two["latency_ms"]["n"] == 90
    assert two["latency_ms"]["p50"] <= one["latency_ms"]["p50"] + 2.0
    shared = measure("two_shared", seconds=1.5)
    # With the marker shared the first camera's result waits for the second's (5 ms later),
    # but never for the whole frame interval.
    assert shared["counters"]["fused"] >= 40
    assert 3.0 <= shared["first_ms"]["p50"] < 33.0
