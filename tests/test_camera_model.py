"""Camera models: projection, undistortion, and the calibration file formats."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from retrocam.camera_model import CameraModel
from retrocam.errors import ConfigError

K = np.array([[600.0, 0.0, 319.5], [0.0, 605.0, 241.0], [0.0, 0.0, 1.0]])

MODELS = {
    "pinhole": CameraModel(640, 480, K),
    "plumb_bob": CameraModel(640, 480, K, "plumb_bob", np.array([0.1, -0.25, 0.001, -0.002, 0.08])),
    "rational": CameraModel(
        640,
        480,
        K,
        "rational_polynomial",
        np.array([0.1, -0.2, 0.001, 0.0005, 0.05, 0.01, -0.01, 0.002]),
    ),
    "fisheye": CameraModel(640, 480, K, "equidistant", np.array([0.05, -0.01, 0.002, -0.0005])),
}


@pytest.mark.parametrize("name", MODELS)
def test_normalize_inverts_project(name: str) -> None:
    cam = MODELS[name]
    rng = np.random.default_rng(0)
    pts = np.column_stack(
        [rng.uniform(-0.4, 0.4, 50), rng.uniform(-0.3, 0.3, 50), rng.uniform(0.5, 3, 50)]
    )
    px = cam.project(pts)
    xy = cam.normalize(px)
    # Iterative undistortion converges to well below a micro-radian on this field of view.
    assert np.abs(xy - pts[:, :2] / pts[:, 2:]).max() < 1e-6


def test_plumb_bob_pads_short_coefficient_vectors() -> None:
    cam = CameraModel.from_coefficients(640, 480, K, [0.1, -0.2, 0.0, 0.0])
    assert cam.distortion_model == "plumb_bob"
    assert cam.D.shape == (5,)


@pytest.mark.parametrize(("D", "message"), [([0.0] * 6, "fit no"), ([0.0] * 9, "fit no")])
def test_impossible_coefficient_counts_are_rejected(D: list[float], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        CameraModel.from_coefficients(640, 480, K, D)


def test_bad_camera_matrix_is_rejected() -> None:
    with pytest.raises(ValueError, match="camera matrix"):
        CameraModel(640, 480, np.array([[0.0, 0, 1], [0, 1, 1], [0, 0, 1]]))


@pytest.mark.parametrize("name", ["plumb_bob", "rational", "fisheye"])
def test_opencv_filestorage_round_trip(tmp_path: Path, name: str) -> None:
    cam = MODELS[name]
    path = tmp_path / "cam.yaml"
    cam.save_opencv_yaml(path)
    assert path.read_text().startswith("%YAML")
    assert CameraModel.load(path).almost_equal(cam)


def test_opencv_calibration_sample_layout(tmp_path: Path) -> None:
    # The layout OpenCV's calibration sample writes: no distortion_model key.
    path = tmp_path / "out_camera_data.yml"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", K)
    fs.write("distortion_coefficients", np.array([[0.1], [-0.2], [0.0], [0.0], [0.05]]))
    fs.release()
    cam = CameraModel.load(path)
    assert cam.size == (640, 480)
    assert cam.distortion_model == "plumb_bob"
    assert cam.D[4] == pytest.approx(0.05)


def test_iai_kinect2_layout_needs_the_image_size(tmp_path: Path) -> None:
    # iai_kinect2's calib_ir.yaml: cameraMatrix / distortionCoefficients, no size.
    path = tmp_path / "calib_ir.yaml"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("cameraMatrix", np.array([[365.5, 0, 257.2], [0, 365.5, 208.9], [0, 0, 1]]))
    fs.write("distortionCoefficients", np.array([[0.09, -0.27, 0.0, 0.0, 0.09]]))
    fs.write("rotation", np.eye(3))
    fs.write("projection", np.eye(3, 4))
    fs.release()
    with pytest.raises(ConfigError, match="stores no image size"):
        CameraModel.load(path)
    cam = CameraModel.load(path, size=(512, 424))
    assert cam.size == (512, 424)
    assert cam.fx == pytest.approx(365.5)
    assert cam.D[0] == pytest.approx(0.09)


def test_ros_camera_info_yaml_round_trip(tmp_path: Path) -> None:
    cam = MODELS["rational"]
    path = tmp_path / "camera.yaml"
    path.write_text(cam.to_ros_yaml("front_color"))
    loaded = CameraModel.load(path)
    assert loaded.almost_equal(cam)
    assert loaded.distortion_model == "rational_polynomial"


def test_ros_camera_info_yaml_as_camera_calibration_parsers_writes_it(tmp_path: Path) -> None:
    text = """\
image_width: 848
image_height: 480
camera_name: infra1
camera_matrix:
  rows: 3
  cols: 3
  data: [423.6, 0, 424.2, 0, 423.6, 239.8, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0, 0, 0, 0, 0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [423.6, 0, 424.2, 0, 0, 423.6, 239.8, 0, 0, 0, 1, 0]
"""
    path = tmp_path / "infra1.yaml"
    path.write_text(text)
    cam = CameraModel.load(path)
    assert cam.size == (848, 480)
    assert cam.is_rectified


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("not: [a, camera", "not a camera calibration file"),
        ("just: a mapping\n", "no camera_matrix"),
        ("%YAML:1.0\n---\nimage_width: 10\n", "no camera_matrix"),
    ],
)
def test_bad_calibration_files_give_one_clear_error(
    tmp_path: Path, text: str, message: str
) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message):
        CameraModel.load(path)


def test_missing_calibration_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read calibration file"):
        CameraModel.load(tmp_path / "nope.yaml")


@pytest.mark.parametrize("ros", [2, 1])
def test_from_camera_info_message_of_either_ros_version(ros: int) -> None:
    cam = MODELS["plumb_bob"]
    fields = {"width": 640, "height": 480, "distortion_model": "plumb_bob"}
    if ros == 2:
        msg = SimpleNamespace(**fields, k=cam.K.reshape(9), d=cam.D)
    else:
        msg = SimpleNamespace(**fields, K=cam.K.reshape(9), D=cam.D)
    assert CameraModel.from_camera_info(msg).almost_equal(cam)


def test_empty_plumb_bob_camera_info_means_rectified() -> None:
    msg = SimpleNamespace(width=848, height=480, distortion_model="plumb_bob", k=K.reshape(9), d=[])
    assert CameraModel.from_camera_info(msg).is_rectified
