"""Detection and pose accuracy on rendered markers at known poses.

Frames come from the simulator (exact ray-cast geometry, blur, noise; see
retrocam.sim.imaging). Tolerances are set from what OpenCV's detector achieves
on them, with margin, and say why:

- OpenCV's SUBPIX corners sit 0.15-0.3 px inside the true square on these
  renders, so distances read slightly long: about 0.3% at 1 m, 0.7% at 2.5 m on
  1280x720 colour. Colour tolerance: 1% of the distance.
- Low-resolution IR (848x480, 512x424) makes the marker 27-100 px wide, and the
  same corner bias is a larger fraction of it. IR tolerance: one pixel of corner
  error over the marker's apparent side (3.7% for a 27 px Kinect marker at 2 m).
- Rotation is only well defined away from the frontal IPPE ambiguity, so
  rotation is checked at 25-35 degrees of tilt: 1 degree for colour; for IR the
  same one-pixel error model, under which the tilt angle moves by about
  2 * 1 px / (side_px * sin(tilt)) radians (10 degrees for 27 px at 25 degrees;
  measured: 3.9 degrees there, under 1.6 degrees from 40 px up).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from retrocam.camera_model import CameraModel
from retrocam.detect import MarkerDetector, estimate_poses, marker_object_points
from retrocam.detector_config import MarkersConfig, StreamDetectorConfig, build_detector_parameters
from retrocam.dictionary import load_dictionary
from retrocam.errors import ConfigError
from retrocam.frames import MarkerTruth
from retrocam.geometry import Transform, rotation_angle
from retrocam.sim.imaging import render_color, render_ir
from retrocam.sim.scene import facing
from retrocam.sim.sensors import preset

DICT = "DICT_4X4_50"


def detectors(markers: MarkersConfig | None = None) -> tuple[MarkerDetector, MarkerDetector]:
    d = load_dictionary(DICT)
    m = markers or MarkersConfig()
    return MarkerDetector(d, m, stream="color"), MarkerDetector(d, m, stream="ir")


def pose_error(T: Transform, truth: Transform) -> tuple[float, float]:
    """(translation error / distance, rotation error in degrees)."""
    return (
        float(np.linalg.norm(T.t - truth.t) / np.linalg.norm(truth.t)),
        float(np.degrees(rotation_angle(T.R, truth.R))),
    )


@pytest.mark.parametrize("sensor", ["d435", "kinect2"])
@pytest.mark.parametrize("z", [0.6, 1.2, 2.0])
@pytest.mark.parametrize("tilt", [25.0, 35.0])
def test_pose_accuracy_both_streams(sensor: str, z: float, tilt: float) -> None:
    p = preset(sensor)
    rgb, ir = detectors()
    truth = facing((0.06, -0.04, z), yaw_deg=tilt, pitch_deg=8.0)
    markers = (MarkerTruth(7, truth, 0.15),)
    rng = np.random.default_rng(int(z * 10 + tilt))
    color = rgb.detect_image(render_color(p, markers, DICT, rng), p.color)
    infra = ir.detect_image(render_ir(p, markers, DICT, rng), p.ir)
    assert [d.id for d in color] == [7]
    assert [d.id for d in infra] == [7]
    t_err, r_err = pose_error(color[0].candidates[0].T_cam_marker, truth)
    assert t_err < 0.01
    assert r_err < 1.0
    t_err, r_err = pose_error(p.T_color_ir @ infra[0].candidates[0].T_cam_marker, truth)
    side = infra[0].side_px
    assert t_err < 1.0 / side
    assert r_err < max(3.0, np.degrees(2.0 / (side * np.sin(np.radians(tilt)))))


def test_corners_match_the_projected_truth() -> None:
    p = preset("d435")
    rgb, _ = detectors()
    truth = facing((0.0, 0.0, 0.8), yaw_deg=20)
    img = render_color(p, (MarkerTruth(7, truth, 0.15),), DICT, np.random.default_rng(0))
    (det,) = rgb.detect_image(img, p.color)
    expected = p.color.project(truth @ marker_object_points(0.15))
    # Order is OpenCV's (top-left, clockwise) and every corner is within half a pixel.
    assert np.abs(det.corners_px - expected).max() < 0.5


def test_both_ippe_solutions_are_kept_and_sorted() -> None:
    p = preset("d435")
    rgb, _ = detectors()
    truth = facing((0.0, 0.0, 1.5), yaw_deg=3)  # nearly frontal: the ambiguous case
    img = render_color(p, (MarkerTruth(7, truth, 0.15),), DICT, np.random.default_rng(1))
    (det,) = rgb.detect_image(img, p.color)
    first, second = det.candidates
    assert first.reproj_px <= second.reproj_px
    # Head-on, both fit within a pixel, yet they are different poses: that is the ambiguity.
    assert second.reproj_px < 1.0
    assert np.degrees(rotation_angle(first.T_cam_marker.R, second.T_cam_marker.R)) > 2.0
    assert det.ambiguity > 0.0


def test_per_id_sizes_and_id_filter() -> None:
    p = preset("d435")
    truth = (
        MarkerTruth(7, facing((0.1, 0, 1.0), yaw_deg=25), 0.15),
        MarkerTruth(23, facing((-0.2, 0, 1.0), yaw_deg=25), 0.10),
    )
    img = render_color(p, truth, DICT, np.random.default_rng(2))
    rgb, _ = detectors(MarkersConfig(size_m=0.15, sizes_m={23: 0.10}))
    dets = {d.id: d for d in rgb.detect_image(img, p.color)}
    assert dets[23].size_m == 0.10
    assert pose_error(dets[23].candidates[0].T_cam_marker, truth[1].T_color_marker)[0] < 0.01
    only, _ = detectors(MarkersConfig(ids=[23], sizes_m={23: 0.10}))
    assert [d.id for d in only.detect_image(img, p.color)] == [23]
    # The wrong size scales the distance by the same factor: the size really is used.
    wrong, _ = detectors(MarkersConfig(size_m=0.30))
    d7 = next(d for d in wrong.detect_image(img, p.color) if d.id == 7)
    assert np.linalg.norm(d7.candidates[0].T_cam_marker.t) == pytest.approx(
        2 * np.linalg.norm(truth[0].T_color_marker.t), rel=0.02
    )


def test_no_intrinsics_means_corners_only() -> None:
    p = preset("d435")
    rgb, _ = detectors()
    img = render_color(
        p, (MarkerTruth(7, facing((0, 0, 1.0), yaw_deg=20), 0.15),), DICT, np.random.default_rng(3)
    )
    (det,) = rgb.detect_image(img, None)
    assert det.candidates == ()
    assert det.size_m is None


def test_inverted_markers_need_inverted_detection() -> None:
    d = load_dictionary(DICT)
    marker = cv2.aruco.generateImageMarker(d, 5, 120)
    img = np.full((300, 300), 255, np.uint8)
    img[90:210, 90:210] = marker
    inverted = 255 - img
    plain = MarkerDetector(d, MarkersConfig(), StreamDetectorConfig(), "ir")
    both = MarkerDetector(d, MarkersConfig(), StreamDetectorConfig(inverted=True), "ir")
    assert [x.id for x in plain.detect_image(img)] == [5]
    assert plain.detect_image(inverted) == []
    assert [x.id for x in both.detect_image(inverted)] == [5]


def test_distortion_is_used_for_poses() -> None:
    # The same corners give a different pose through a distorted model than through a
    # pinhole one, and estimate_poses undoes the distortion the projection applied.
    distorted = CameraModel.from_coefficients(
        640, 480, [[500, 0, 320], [0, 500, 240], [0, 0, 1]], [-0.3, 0.1, 0.0, 0.0, 0.0]
    )
    truth = Transform.from_euler_xyz((np.radians(160), np.radians(20), 0.1), (0.25, 0.15, 0.9))
    corners = distorted.project(truth @ marker_object_points(0.15))
    best = estimate_poses(corners, 0.15, distorted)[0]
    assert pose_error(best.T_cam_marker, truth)[0] < 1e-6
    assert best.reproj_px < 1e-6
    naive = estimate_poses(corners, 0.15, CameraModel(640, 480, distorted.K))[0]
    assert pose_error(naive.T_cam_marker, truth)[0] > 0.01


def test_aruco_parameter_overrides_are_validated() -> None:
    params = build_detector_parameters(StreamDetectorConfig(aruco={"adaptiveThreshWinSizeMax": 13}))
    assert params.adaptiveThreshWinSizeMax == 13
    assert params.cornerRefinementMethod == cv2.aruco.CORNER_REFINE_SUBPIX
    with pytest.raises(
        ConfigError, match=r"detection.ir.aruco.adaptiveThreshWinSizeMx: .*did you mean"
    ):
        build_detector_parameters(
            StreamDetectorConfig(aruco={"adaptiveThreshWinSizeMx": 13}), "detection.ir"
        )
    with pytest.raises(ConfigError, match="expected an integer"):
        build_detector_parameters(StreamDetectorConfig(aruco={"adaptiveThreshWinSizeMax": 1.5}))
    with pytest.raises(ConfigError, match="expected true or false"):
        build_detector_parameters(StreamDetectorConfig(aruco={"useAruco3Detection": 1}))


def test_detect_is_thread_safe(d435_pairs: list) -> None:
    from concurrent.futures import ThreadPoolExecutor

    rgb, _ = detectors(MarkersConfig(sizes_m={23: 0.10}))
    frames = [p.color for p in d435_pairs] * 3
    sequential = [[(d.id, d.corners_px.tolist()) for d in rgb.detect(f)] for f in frames]
    with ThreadPoolExecutor(4) as pool:
        parallel = list(
            pool.map(lambda f: [(d.id, d.corners_px.tolist()) for d in rgb.detect(f)], frames)
        )
    assert parallel == sequential
