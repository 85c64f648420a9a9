"""Corner accuracy of the ``edges`` refinement, on real photos and on renders.

Real photos (tests/data/charuco_real, see its README): the reference is the
board pose from the chessboard corners, projected to the marker corners; the
figures are deterministic for a given OpenCV build, so the tolerances below
are the targets with the margin that separates them from what was measured
(bench/corner_accuracy.py prints the full table):

- OpenCV's SUBPIX: markers -2.6% small, corners 0.83 px RMS. This is the
  problem the refinement exists for; the test keeps the reference honest.
- ``edges`` as shipped (the halfway crossing, and the shift towards black
  measured on the bits undone): +0.21%, 0.46 px, distance +0.11%. Tolerance:
  the target, +-0.5% and 0.5 px.
- ``edges`` trusting the halfway crossing alone: -0.76%. The photos move every
  edge about 0.11-0.14 px towards black by themselves (print, optics, camera
  processing); no criterion local to one edge sees that.
- That shift, measured two independent ways: on each photo's marker bits
  (corners/edge_shift.py) 0.11-0.13 px; on the chessboard's own squares against the
  saddle points 0.113 px. They must agree within 0.04 px.

Renders (the simulator's lens, noise and JPEG; a 15 cm marker at 0.5-2.5 m,
0-60 degrees of tilt, both presets): the mean distance error must stay within
0.1% for colour and 0.3% for IR, the targets (measured: under 0.02% colour,
0.03% IR).
"""

from __future__ import annotations

import tempfile

import cv2
import numpy as np
import pytest

from bench.corner_accuracy import (
    PhotoReference,
    bit_edge_shift_px,
    chessboard_edge_offset_px,
    photo_errors,
    photo_references,
    photo_sized_errors,
    sim_errors,
    sim_poses,
)
from retrocam.camera_model import CameraModel
from retrocam.corners import Lens, imaging_kernels, jit, refine_edges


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
    assert abs(e.size_bias) <= 0.005
    assert e.corner_rms_px <= 0.5
    assert abs(e.distance_bias) <= 0.005


def test_the_halfway_crossing_alone_leaves_the_photos_shift(photos: list) -> None:
    e = photo_errors("edges", photos, measure_edge_shift=False)
    assert -0.01 < e.size_bias < -0.005
    assert e.corner_rms_px <= 0.5


def test_the_shift_on_the_bits_agrees_with_the_chessboard_squares(photos: list) -> None:
    on_squares = chessboard_edge_offset_px(photos)
    assert 0.05 < on_squares < 0.2
    for ref in photos:
        assert abs(bit_edge_shift_px(ref) - on_squares) <= 0.04, ref.name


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
    corners: np.ndarray,
    sigma: float,
    black: float = 30,
    white: float = 220,
    size: tuple[int, int] = (320, 240),
) -> np.ndarray:
    """A blurred black square with a white margin, drawn at 16x and averaged down."""
    scale = 16
    big = np.full((size[1] * scale, size[0] * scale), white, np.float32)
    pts = np.round((corners + 0.5) * scale - 0.5).astype(np.int32)
    cv2.fillPoly(big, [pts], black)
    img = cv2.resize(big, size, interpolation=cv2.INTER_AREA)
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


def _marker_image(
    cells: np.ndarray, corners: np.ndarray, shrink_px: float, sigma: float = 1.0
) -> np.ndarray:
    """A marker's cells (True white) drawn on a white page into a quad, its black shrunk by
    ``shrink_px`` on every side (a morphological erosion at 16x), then blurred; linear light."""
    scale = 16
    n = cells.shape[0]
    h, w = 240, 320
    square = np.array([[0, 0], [n, 0], [n, n], [0, n]], np.float32)
    H = cv2.getPerspectiveTransform(square, ((corners + 0.5) * scale - 0.5).astype(np.float32))
    black = (~cells).astype(np.uint8) * 255
    # Source pixel p of the 64x cell image covers cells (p + 0.5) / 64 at its centre.
    to_cells = np.array([[1 / 64, 0, 0.5 / 64], [0, 1 / 64, 0.5 / 64], [0, 0, 1]])
    big = cv2.warpPerspective(
        cv2.resize(black, (n * 64, n * 64), interpolation=cv2.INTER_NEAREST),
        H @ to_cells,
        (w * scale, h * scale),
        flags=cv2.INTER_NEAREST,
    )
    r = round(shrink_px * scale)
    if r > 0:
        big = cv2.erode(big, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
    page = np.where(big > 127, 30.0, 220.0).astype(np.float32)
    img = cv2.resize(page, (w, h), interpolation=cv2.INTER_AREA)
    return np.asarray(cv2.GaussianBlur(img, (0, 0), sigma), dtype=np.float32)


def _cells(marker_id: int) -> np.ndarray:
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    return np.asarray(cv2.aruco.generateImageMarker(d, marker_id, 6, borderBits=1)) > 127


def test_a_marker_whose_black_shrinks_is_measured_and_put_back() -> None:
    # Black shrunk by 0.25 px on every side, as an imaging chain that favours white does:
    # the halfway crossing follows the shrunk edges, the bits say by how much.
    truth = np.array([[[100.0, 60.0], [212.0, 70.0], [204.0, 180.0], [92.0, 172.0]]])
    rng = np.random.default_rng(1)
    start = truth + rng.normal(0, 0.5, truth.shape)
    for marker_id in (0, 7, 23):
        cells = _cells(marker_id)[None]
        img = _marker_image(cells[0], truth[0], 0.25)
        plain = refine_edges(img, start, 6)
        fixed = refine_edges(img, start, 6, bits=cells)
        inward = np.linalg.norm(plain - truth, axis=2).mean()
        assert 0.2 < inward < 0.45, marker_id  # a 0.25 px shift per edge moves a corner ~0.35 px
        # Measured: 0.27 px off before, 0.01-0.016 px after; 0.04 px leaves room for the
        # 1/16 px raster of the drawing and its erosion disc.
        assert np.abs(fixed - truth).max() < 0.04, marker_id


def test_an_unshrunk_marker_is_left_where_the_crossing_puts_it() -> None:
    truth = np.array([[[100.0, 60.0], [212.0, 70.0], [204.0, 180.0], [92.0, 172.0]]])
    start = truth + 0.4
    for marker_id in (0, 7, 23):
        cells = _cells(marker_id)[None]
        img = _marker_image(cells[0], truth[0], 0.0, sigma=1.8)
        plain = refine_edges(img, start, 6)
        fixed = refine_edges(img, start, 6, bits=cells)
        # The measured shift is noise about zero: it moves the corners by under 0.02 px
        # (measured: 0.001); both stay on the truth (measured 0.003 px).
        assert np.abs(fixed - plain).max() < 0.02, marker_id
        assert np.abs(fixed - truth).max() < 0.05, marker_id


def test_too_few_bit_boundaries_measure_nothing() -> None:
    # A marker whose interior is all white has no bit boundaries two modules in.
    cells = np.ones((1, 6, 6), bool)
    cells[0, 0, :] = cells[0, -1, :] = cells[0, :, 0] = cells[0, :, -1] = False
    corners = np.array([[[100.0, 60.0], [212.0, 70.0], [204.0, 180.0], [92.0, 172.0]]])
    img = _marker_image(cells[0], corners[0], 0.25)
    assert np.array_equal(refine_edges(img, corners, 6, bits=cells), refine_edges(img, corners, 6))


def _yawed(cx: float, cy: float, side: float, yaw_deg: float, f: float) -> np.ndarray:
    """The image of a square ``side`` px wide at distance ``f``, turned ``yaw_deg`` about y."""
    h = side / 2
    a = np.radians(yaw_deg)
    pts = np.array([[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]])
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    p = pts @ R.T + [0, 0, f]
    return p[:, :2] / p[:, 2:] * f + [cx, cy]


def test_a_strongly_converging_square_reads_its_levels_inside_it() -> None:
    # Turned 75 degrees and close (f 400 px): the near edge is 3.5x the far one, and a
    # level read half a module along an edge's normal near the far corners would land
    # past the next edge. Levels are placed in the marker's cells instead (measured 0.08
    # px; 1.1 px when they were read along the normal).
    truth = _yawed(320.2, 240.3, 200, 75, 400)
    img = _square_image(truth, 0.8, size=(640, 480))
    refined = refine_edges(img, truth[None] + 0.3, 6)[0]
    assert np.abs(refined - truth).max() < 0.25


def test_a_marker_without_finite_corners_keeps_them_and_the_others_are_refined() -> None:
    truth = np.array([[100.3, 60.7], [210.2, 72.1], [199.6, 180.4], [91.8, 170.9]])
    img = _square_image(truth, 1.0)
    quads = np.stack([truth + 0.4, np.full((4, 2), np.nan), np.full((4, 2), np.inf)])
    out = refine_edges(img, quads, 6, bits=np.zeros((3, 6, 6), bool))
    assert np.abs(out[0] - truth).max() < 0.1
    assert np.isnan(out[1]).all() and np.isinf(out[2]).all()


@pytest.mark.parametrize("yaw", [60.0, 75.0])
def test_the_shift_is_measured_in_pixels_along_each_boundary_under_a_tilt(yaw: float) -> None:
    # Turned far, the cells along one axis are a fraction of those along the other; the
    # shift is read per boundary in pixels along its own profile, so a 0.25 px shrink
    # is still put back, and a clean marker gets none.
    truth = _yawed(160.2, 120.3, 150, yaw, 600)
    cells = _cells(7)[None]
    # Measured: 0.023-0.032 px off with the shift, 0.32-0.41 px without it.
    for shrink, limit in ((0.25, 0.08), (0.0, 0.06)):
        img = _marker_image(cells[0], truth, shrink)
        plain = refine_edges(img, truth[None] + 0.3, 6)
        fixed = refine_edges(img, truth[None] + 0.3, 6, bits=cells)
        assert np.abs(fixed - truth).max() < limit, (yaw, shrink)
        if shrink:
            assert np.abs(plain - truth).max() > 0.2


@pytest.mark.parametrize("turn_deg", [0.0, 13.0])
def test_a_square_on_a_clipped_white_margin_is_fitted_below_the_clip(turn_deg: float) -> None:
    # 16-bit IR of a retroreflective margin twice as bright as the sensor's clip. The
    # ramp below the clip is fitted as a blurred step, without the samples that touch a
    # clipped pixel: measured 0.40 px (axis-aligned, where the clip falls on whole
    # pixels) and 0.32 px; the steepest point, which stood in before, sat 1.5 and
    # 1.1 px towards black. Sharp optics and heavy clipping leave little ramp to fit:
    # see docs/performance-and-accuracy.md.
    c, s = np.cos(np.radians(turn_deg)), np.sin(np.radians(turn_deg))
    half = np.array([[-60.0, -60.0], [60.0, -60.0], [60.0, 60.0], [-60.0, 60.0]])
    truth = half @ np.array([[c, s], [-s, c]]) + [160.3, 120.7]
    linear = _square_image(truth, 1.5, black=1300, white=2.0 * 65535)
    img = np.clip(linear, 0, 65535).astype(np.uint16)
    refined = refine_edges(img, truth[None] + 0.3, 6)[0]
    assert np.abs(refined - truth).max() < 0.5


@pytest.mark.parametrize(
    ("model", "coefficients"),
    [
        ("plumb_bob", [-0.35, 0.12, 0.001, -0.002, 0.01]),
        ("rational_polynomial", [0.2, -0.1, 0.001, 0.002, 0.01, 0.3, -0.05, 0.02]),
        ("equidistant", [0.1, -0.02, 0.003, -0.001]),
    ],
)
def test_the_kernels_lens_agrees_with_opencv(model: str, coefficients: list[float]) -> None:
    # The refinement maps corners to ideal pixels and samples back through its own lens
    # code; it must be OpenCV's model (undistortPoints, projectPoints), skew included.
    camera = CameraModel.from_coefficients(
        640, 480, [[500, 2.0, 320], [0, 510, 240], [0, 0, 1]], coefficients, model
    )
    lens = Lens.of(camera)
    px = np.random.default_rng(0).uniform([10, 10], [630, 470], (200, 2))
    ideal = imaging_kernels.to_ideal_points(px, lens.K, lens.D, lens.code)
    assert np.abs(ideal - lens.to_ideal(px)).max() < 1e-8
    back = imaging_kernels.to_image_points(ideal, lens.K, lens.D, lens.code)
    assert np.abs(back - px).max() < 1e-8
    xy = (ideal - [320.0, 240.0]) @ np.linalg.inv(camera.K[:2, :2]).T
    assert np.abs(camera.project(np.c_[xy, np.ones(len(xy))]) - px).max() < 1e-6


def test_the_kernels_are_cached_where_the_user_can_write(
    monkeypatch: pytest.MonkeyPatch, tmp_path: object
) -> None:
    # An installation read-only to a service user without a home: numba could neither
    # keep the kernels beside the module nor in ~/.cache, and would refuse to import them.
    import os

    real_access = os.access
    here = os.path.dirname(jit.__file__)
    monkeypatch.setattr(os, "access", lambda p, m: False if str(p) == here else real_access(p, m))
    monkeypatch.setattr(jit.numba.config, "CACHE_DIR", "", raising=False)
    monkeypatch.setenv("CACHE_DIRECTORY", str(tmp_path))
    assert jit._cache_dir() == os.path.join(str(tmp_path), "retrocam-numba")
    monkeypatch.delenv("CACHE_DIRECTORY")
    monkeypatch.setenv("XDG_CACHE_HOME", "/nonexistent-cache")
    monkeypatch.setenv("HOME", "/nonexistent")
    assert jit._cache_dir().startswith(tempfile.gettempdir())
    monkeypatch.setattr(os, "access", real_access)
    assert jit._cache_dir() is None  # the checkout is writable: beside the module
