"""Corner accuracy of the ``edges`` refinement, on real photos and on renders.

Real photos (tests/data/charuco_real, see its README): the reference is the
board pose from the chessboard corners, projected to the marker corners; the
figures are deterministic for a given OpenCV build, so the tolerances below
are the targets with the margin that separates them from what was measured
(bench/corner_accuracy.py prints the full table):

- OpenCV's SUBPIX: markers -2.6% small, corners 0.83 px RMS. This is the
  problem the refinement exists for; the test keeps the reference honest.
- ``edges`` as shipped: -0.76%, 0.47 px. The chessboard's own black squares,
  measured with the same halfway crossing, come out 0.11 px per edge smaller
  than the saddle points place them, which is -0.7% on these 32 px markers: the
  photos (print, optics, camera processing) shift edges by themselves, and no
  local edge criterion sees that. Tolerance: within 1% small, RMS 0.5 px.
- ``edges`` with ``edge_offset_px`` measured on those chessboard squares:
  +0.14%, 0.44 px. Tolerance: the target, +-0.5% and 0.5 px.

Renders (the simulator's lens, noise and JPEG; a 15 cm marker at 0.5-2.5 m,
0-60 degrees of tilt, both presets): the mean distance error must stay within
0.1% for colour and 0.3% for IR, the targets (measured: under 0.02% colour,
0.07% for Kinect IR, whose white saturates at 0.5 m).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from bench.corner_accuracy import (
    PhotoReference,
    chessboard_edge_offset_px,
    photo_errors,
    photo_references,
    photo_sized_errors,
    sim_errors,
    sim_poses,
)
from retrocam.camera_model import CameraModel
from retrocam.corners import refine_edges


@pytest.fixture(scope="module")
def photos() -> list[PhotoReference]:
    return photo_references()


def test_opencv_subpix_shows_the_bias_the_refinement_removes(photos: list) -> None:
    e = photo_errors("subpix", photos)
    assert e.markers == 51
    assert -0.03 < e.size_bias < -0.02
    assert e.corner_rms_px > 0.75


def test_edges_on_real_photos(photos: list) -> None:
    e = photo_errors("edges", photos)
    assert e.markers == 51
    assert -0.01 < e.size_bias < 0.0
    assert e.corner_rms_px <= 0.5


def test_edges_with_the_chessboard_edge_offset_on_real_photos(photos: list) -> None:
    offset = chessboard_edge_offset_px(photos)
    assert 0.05 < offset < 0.2
    e = photo_errors("edges", photos, offset)
    assert abs(e.size_bias) <= 0.005
    assert e.corner_rms_px <= 0.5
    assert abs(e.distance_bias) <= 0.005


@pytest.mark.parametrize("sensor", ["d435", "kinect2"])
@pytest.mark.parametrize(("stream", "limit"), [("color", 0.001), ("ir", 0.003)])
def test_edges_distance_bias_in_simulation(sensor: str, stream: str, limit: float) -> None:
    poses = sim_poses(quick=True)
    e = sim_errors(sensor, stream, "edges", poses)
    # Every pose is detected, except the 22 px Kinect IR marker at 2.5 m and 60 degrees.
    assert e.markers >= len(poses) - 1
    assert abs(e.distance_bias) <= limit


def test_renders_bias_subpix_like_the_real_photos() -> None:
    # The simulator's optics were tuned so that OpenCV's SUBPIX shrinks a marker the
    # size of the photos' (32 px, 6x6 bits) as much as the photos show (-2.6%), within
    # a factor 1.5 (-1.7% to -4.0%).
    e = photo_sized_errors("subpix")
    assert e.markers == 8
    assert -0.040 < e.size_bias < -0.017


def _square_image(
    corners: np.ndarray, sigma: float, black: float = 30, white: float = 220
) -> np.ndarray:
    """A blurred black square with a white margin, drawn at 16x and averaged down."""
    scale = 16
    big = np.full((240 * scale, 320 * scale), white, np.float32)
    pts = np.round((corners + 0.5) * scale - 0.5).astype(np.int32)
    cv2.fillPoly(big, [pts], black)
    img = cv2.resize(big, (320, 240), interpolation=cv2.INTER_AREA)
    return np.asarray(cv2.GaussianBlur(img, (0, 0), sigma), dtype=np.float32)


def test_a_blurred_square_is_found_where_it_is() -> None:
    truth = np.array([[100.3, 60.7], [210.2, 72.1], [199.6, 180.4], [91.8, 170.9]])
    start = truth + np.random.default_rng(0).normal(0, 0.6, truth.shape)
    for sigma in (0.7, 1.5, 2.5):
        img = _square_image(truth, sigma)
        refined = refine_edges(img, start[None], 6)[0]
        # 0.1 px: the square is rastered at 1/16 px and fillPoly's outline adds half of that.
        assert np.abs(refined - truth).max() < 0.1, sigma


def test_distorted_frames_are_fitted_in_undistorted_pixels() -> None:
    camera = CameraModel.from_coefficients(
        320, 240, [[250, 0, 160], [0, 250, 120], [0, 0, 1]], [-0.35, 0.12, 0.0, 0.0, 0.0]
    )
    # A square whose edges are straight in undistorted pixels, drawn through the lens.
    ideal = np.array([[40.0, 30.0], [150.0, 40.0], [140.0, 150.0], [30.0, 140.0]])
    dense = np.concatenate([np.linspace(ideal[i], ideal[(i + 1) % 4], 200) for i in range(4)])
    xy = (dense - camera.K[:2, 2]) / [camera.fx, camera.fy]
    outline = camera.project(np.c_[xy, np.ones(len(xy))])
    img = _square_image(outline, 1.0)
    corner_xy = (ideal - camera.K[:2, 2]) / [camera.fx, camera.fy]
    truth = camera.project(np.c_[corner_xy, np.ones(4)])
    start = truth + 0.5
    refined = refine_edges(img, start[None], 6, camera)[0]
    assert np.abs(refined - truth).max() < 0.1
    # Fitted as straight lines in the distorted image instead, the corners land off.
    naive = refine_edges(img, start[None], 6, None)[0]
    assert np.abs(naive - truth).max() > 0.2


def test_a_marker_without_an_edge_keeps_its_corners() -> None:
    corners = np.array([[[50.0, 50.0], [150.0, 50.0], [150.0, 150.0], [50.0, 150.0]]])
    flat = np.full((240, 320), 128, np.uint8)
    assert np.array_equal(refine_edges(flat, corners, 6), corners)
    inverted = 250 - _square_image(corners[0], 1.0)  # white square on black: not ours
    assert np.array_equal(refine_edges(inverted, corners, 6), corners)
    assert refine_edges(flat, np.zeros((0, 4, 2)), 6).shape == (0, 4, 2)
