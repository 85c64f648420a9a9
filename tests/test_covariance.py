"""Pose covariance: the Jacobian, the propagation, the image measurements, and calibration (NEES).

The calibration test renders markers at random poses from 0.5 m to 2.5 m in
front of the simulated D435 and Kinect V2 and prints the mean NEES
(normalised estimation error squared, 6 dof: 6 when the covariance is right)
per stream and distance bin (``pytest -s``). Frames where the detector's best
IPPE solution is the wrong branch are left out and counted.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from retrocam.camera_model import CameraModel
from retrocam.detect import MarkerDetector, estimate_poses, marker_object_points
from retrocam.detector_config import MarkersConfig
from retrocam.dictionary import load_dictionary
from retrocam.frames import MarkerTruth
from retrocam.fuse import FusionConfig, fuse
from retrocam.geometry import Transform, pose_difference, pose_retract, rotation_angle
from retrocam.pose_covariance import (
    DEFAULT_MODEL,
    CornerNoise,
    corner_noise,
    pixel_jacobian,
    pose_covariance,
    rotate_covariance,
)
from retrocam.sim.imaging import render_color, render_ir
from retrocam.sim.scene import facing
from retrocam.sim.sensors import preset

DISTORTED = CameraModel.from_coefficients(
    640, 480, [[500, 0, 320], [0, 500, 240], [0, 0, 1]], [-0.3, 0.1, 0.001, -0.001, 0.0]
)
POSE = Transform.from_euler_xyz((math.radians(160), math.radians(25), 0.2), (0.1, -0.05, 0.8))
OBJ = marker_object_points(0.15)


def noise_of(sigma_px: float, common_px: float = 0.0) -> CornerNoise:
    return CornerNoise(np.full(4, sigma_px), common_px, 1.0, np.full(4, 200.0), np.full(4, 1.0))


def nees(T: Transform, truth: Transform, cov: np.ndarray) -> float:
    e = pose_difference(truth, T)
    return float(e @ np.linalg.solve(cov, e))


def test_jacobian_matches_finite_differences_in_the_convention() -> None:
    J = pixel_jacobian(POSE, OBJ, DISTORTED)
    base = DISTORTED.project(POSE @ OBJ).reshape(8)
    for k in range(6):
        d = np.zeros(6)
        d[k] = 1e-6
        moved = DISTORTED.project(pose_retract(POSE, d) @ OBJ).reshape(8)
        assert np.allclose((moved - base) / 1e-6, J[:, k], rtol=1e-3, atol=1e-2)


def test_covariance_matches_monte_carlo_of_the_solver() -> None:
    # Gaussian corner noise of known sigma through IPPE: the sample covariance of the
    # solutions matches the propagated one (NEES mean 6 within its sampling error).
    # The noise is known here, so no residual enters (reproj_px 0: the prior alone).
    rng = np.random.default_rng(0)
    sigma = 0.3
    clean = DISTORTED.project(POSE @ OBJ)
    cov = pose_covariance(POSE, OBJ, clean, DISTORTED, noise_of(sigma), 0.0)
    assert cov is not None
    values = []
    for _ in range(400):
        (best, *_) = estimate_poses(clean + rng.normal(0, sigma, (4, 2)), 0.15, DISTORTED)
        if rotation_angle(best.T_cam_marker.R, POSE.R) < math.radians(10):
            values.append(nees(best.T_cam_marker, POSE, cov))
    assert len(values) > 380
    assert 5.0 < float(np.mean(values)) < 7.0


def test_residuals_widen_the_covariance_but_never_narrow_it() -> None:
    # The predictive covariance: the image prior plus what the residuals show (SSR / nu0).
    clean = DISTORTED.project(POSE @ OBJ)
    n = noise_of(0.05)
    base = pose_covariance(POSE, OBJ, clean, DISTORTED, n, 0.0)
    wide = pose_covariance(POSE, OBJ, clean, DISTORTED, n, 0.2)
    assert base is not None and wide is not None
    nu0 = DEFAULT_MODEL.prior_dof
    expected = (0.05**2 + 4 * 0.2**2 / nu0) / 0.05**2
    assert np.allclose(wide, base * expected)


def test_the_common_term_moves_the_pose_along_the_ray() -> None:
    clean = DISTORTED.project(POSE @ OBJ)
    cov = pose_covariance(POSE, OBJ, clean, DISTORTED, noise_of(1e-3, 0.3), 0.0)
    assert cov is not None
    w, v = np.linalg.eigh(cov[:3, :3])
    ray = POSE.t / np.linalg.norm(POSE.t)
    # The largest position uncertainty points (nearly) along the viewing ray.
    assert abs(float(v[:, -1] @ ray)) > 0.95
    assert w[-1] > 100 * w[-2]


def test_depth_is_the_weak_direction() -> None:
    clean = DISTORTED.project(POSE @ OBJ)
    cov = pose_covariance(POSE, OBJ, clean, DISTORTED, noise_of(0.2), 0.0)
    assert cov is not None
    along = POSE.t / np.linalg.norm(POSE.t)
    across = np.cross(along, [0.0, 1.0, 0.0])
    across /= np.linalg.norm(across)
    assert along @ cov[:3, :3] @ along > 10 * (across @ cov[:3, :3] @ across)


def test_rotating_a_covariance_is_blockdiag() -> None:
    rng = np.random.default_rng(1)
    a = rng.normal(size=(6, 6))
    cov = a @ a.T
    R = Transform.from_euler_xyz((0.3, -0.2, 1.0)).R
    out = rotate_covariance(cov, R)
    assert np.allclose(out[:3, :3], R @ cov[:3, :3] @ R.T)
    assert np.allclose(out[:3, 3:], R @ cov[:3, 3:] @ R.T)
    assert np.allclose(out[3:, 3:], R @ cov[3:, 3:] @ R.T)


def test_image_measurements_of_a_blurred_noisy_square() -> None:
    rng = np.random.default_rng(2)
    img = np.full((200, 200), 200.0, np.float32)
    img[60:140, 60:140] = 40.0
    blur, sigma_n = 1.2, 3.0
    img = cv2.GaussianBlur(img, (0, 0), blur) + rng.normal(0, sigma_n, img.shape)
    gray = np.clip(img + 0.5, 0, 255).astype(np.uint8)
    corners = np.array([[59.5, 59.5], [139.5, 59.5], [139.5, 139.5], [59.5, 139.5]])
    n = corner_noise(gray, corners)
    assert n.noise_dn == pytest.approx(sigma_n, rel=0.35)
    assert np.all(np.abs(n.contrast_dn - 160.0) < 25.0)
    assert np.all(np.abs(n.blur_px - blur) < 0.5)
    # Twice the noise, twice the random error (above the floors).
    noisier = np.clip(img + rng.normal(0, 2 * sigma_n, img.shape) + 0.5, 0, 255).astype(np.uint8)
    assert np.all(corner_noise(noisier, corners).sigma_px > n.sigma_px)


def test_every_candidate_carries_a_covariance() -> None:
    p = preset("d435")
    d = load_dictionary("DICT_4X4_50")
    truth = (MarkerTruth(7, facing((0.0, 0.0, 1.5), yaw_deg=3), 0.15),)
    img = render_color(p, truth, "DICT_4X4_50", np.random.default_rng(1))
    (det,) = MarkerDetector(d, MarkersConfig()).detect_image(img, p.color)
    assert len(det.candidates) == 2
    for c in det.candidates:
        assert c.cov is not None
        assert c.cov.shape == (6, 6)
        assert np.allclose(c.cov, c.cov.T)
        assert np.all(np.linalg.eigvalsh(c.cov) > 0)


BINS = ((0.5, 1.0), (1.0, 1.5), (1.5, 2.0), (2.0, 2.5))
#: Frames per sensor: about 35 per distance bin (a bin's mean NEES of 35 frames has a
#: sampling error of about 20 %).
FRAMES = 140


def _calibration_frames(sensor: str, frames: int, seed: int) -> list[tuple[float, str, float]]:
    """(distance, what, NEES) of each stream's and the fused pose.

    A stream whose best IPPE solution is the mirror branch (further from the truth
    than its rival) has an error its covariance does not describe: the covariance
    is that of the solution's own neighbourhood, and choosing the branch is
    fusion's (and the tracker's) task. Such a pose is left out of its stream's
    NEES and counted (``wrong-rgb``, ``wrong-ir``). The fused pose is left out
    only when it is on the wrong branch itself (more than 10 degrees off,
    ``wrong-fused``); markers a stream missed are counted as ``missed``.
    """
    p = preset(sensor)
    d = load_dictionary("DICT_4X4_50")
    m = MarkersConfig()
    color, ir = MarkerDetector(d, m, stream="color"), MarkerDetector(d, m, stream="ir")
    rng = np.random.default_rng(seed)
    rows: list[tuple[float, str, float]] = []
    for _ in range(frames):
        z = rng.uniform(0.5, 2.5)
        pos = (rng.uniform(-0.25, 0.25) * z, rng.uniform(-0.15, 0.15) * z, z)
        truth = facing(pos, yaw_deg=rng.uniform(-40, 40), pitch_deg=rng.uniform(-40, 40))
        mk = (MarkerTruth(7, truth, 0.15),)
        dc = color.detect_image(render_color(p, mk, "DICT_4X4_50", rng), p.color)
        di = ir.detect_image(render_ir(p, mk, "DICT_4X4_50", rng), p.ir)
        if len(dc) != 1 or len(di) != 1:
            rows.append((z, "missed", 0.0))
            continue
        for name, det, T_c in (("rgb", dc[0], Transform()), ("ir", di[0], p.T_color_ir)):
            best, others = det.candidates[0], det.candidates[1:]
            local = T_c.inverse() @ truth
            if others and rotation_angle(others[0].T_cam_marker.R, local.R) < rotation_angle(
                best.T_cam_marker.R, local.R
            ):
                rows.append((z, f"wrong-{name}", 0.0))
                continue
            assert best.cov is not None
            rows.append((z, name, nees(best.T_cam_marker, local, best.cov)))
        (fused,) = fuse(dc, di, p.T_color_ir, FusionConfig())
        assert fused.cov is not None
        if rotation_angle(fused.T_color_marker.R, truth.R) > math.radians(10):
            rows.append((z, "wrong-fused", 0.0))
        else:
            rows.append((z, "fused", nees(fused.T_color_marker, truth, fused.cov)))
    return rows


#: chi-square(6)'s 99 % point: a calibrated covariance leaves 1 % of frames beyond it.
CHI2_6_99 = 16.81


def tail_share(rows: list[tuple[float, str, float]], name: str) -> float:
    """The share of ``name``'s frames whose NEES is beyond chi-square(6)'s 99 % point."""
    v = [n for _, s, n in rows if s == name]
    return sum(1 for n in v if n > CHI2_6_99) / max(len(v), 1)


def nees_table(sensor: str, rows: list[tuple[float, str, float]]) -> dict[tuple[str, float], float]:
    """Mean NEES per stream and distance bin, printed with the excluded frames."""
    print(f"\nNEES (6 dof, ideal 6) by distance, {sensor}:")
    means = {}
    for name in ("rgb", "ir", "fused"):
        cells = []
        for lo, hi in BINS:
            v = [n for z, s, n in rows if s == name and lo <= z < hi]
            means[name, lo] = float(np.mean(v)) if v else math.nan
            cells.append(f"{lo}-{hi} m: {means[name, lo]:5.2f} (n={len(v)})")
        pooled = float(np.mean([n for _, s, n in rows if s == name]))
        beyond = tail_share(rows, name)
        print(
            f"  {name:5s} " + "  ".join(cells) + f"  all: {pooled:.2f}  beyond 99 %: {beyond:.0%}"
        )
    left_out = {
        k: sum(1 for _, s, _ in rows if s == k)
        for k in ("missed", "wrong-rgb", "wrong-ir", "wrong-fused")
    }
    print("  left out: " + ", ".join(f"{k} {v}" for k, v in left_out.items()))
    return means


@pytest.mark.parametrize("sensor", ["d435", "kinect2"])
def test_nees_per_distance_bin(sensor: str) -> None:
    rows = _calibration_frames(sensor, FRAMES, seed={"d435": 1, "kinect2": 2}[sensor])
    means = nees_table(sensor, rows)
    # Calibrated: the mean NEES within [0.5, 2] x 6 for each stream and the fused
    # pose in every distance bin, each bin holding enough frames to say so.
    for name in ("rgb", "ir", "fused"):
        for lo, hi in BINS:
            assert sum(1 for z, s, _ in rows if s == name and lo <= z < hi) >= 15, (name, lo)
    for key, value in means.items():
        assert 3.0 <= value <= 12.0, (key, value)
    # The tail, 1 % when calibrated. Colour's is heavier, 8 % (D435) and 13 % (Kinect V2)
    # of these frames: the edges refinement's halfway crossing errs with the pixel phase
    # of a sharp edge, coherently along an edge parallel to the pixel grid, which the
    # corner-noise model does not describe (docs/detection.md, "Colour's heavy tail").
    # These bounds hold today's tail from growing; a fix of that error should lower them.
    for name, bound in (("rgb", 0.20), ("ir", 0.10), ("fused", 0.20)):
        assert tail_share(rows, name) <= bound, (name, tail_share(rows, name))
    # Frames left out are few: a missed marker or a wrong branch is rare at these tilts.
    assert sum(1 for _, s, _ in rows if s not in {"rgb", "ir", "fused"}) <= 0.03 * FRAMES


def test_a_clipped_margin_widens_the_corner_noise() -> None:
    # 16-bit IR of a retroreflective margin beyond the sensor's clip: the refinement reads
    # each edge off the ramp below the clip, which the image's noise and contrast cannot
    # show, so the corners' random and common errors gain clipped_px.
    from retrocam.pose_covariance import DEFAULT_MODEL, clipped_near, corner_noise

    corners = np.array([[60.0, 50.0], [160.0, 50.0], [160.0, 150.0], [60.0, 150.0]])
    img = np.full((200, 220), 65535, np.uint16)
    img[50:150, 60:160] = 1300
    assert clipped_near(img, corners)
    assert not clipped_near((img // 2).astype(np.uint16), corners)
    assert not clipped_near(np.zeros((200, 220, 3), np.uint8), corners)  # not the sensor's image
    gray = (img // 257).astype(np.uint8)
    plain = corner_noise(gray, corners, DEFAULT_MODEL)
    clipped = corner_noise(gray, corners, DEFAULT_MODEL, clipped=True)
    assert np.all(clipped.sigma_px >= DEFAULT_MODEL.clipped_px)
    assert np.all(clipped.sigma_px > plain.sigma_px)
    assert clipped.common_px >= DEFAULT_MODEL.clipped_px > plain.common_px


def test_the_compiled_clip_check_answers_as_the_numpy_form() -> None:
    """``clipped_near`` (corners/pose_kernels.clipped_near) against ``clipped_near_numpy``
    on 3,000 random quads in 8- and 16-bit images: small and large markers (windows of 7
    to 17 px), corners at and beyond the border, images smaller than a window, a
    clipped pixel at a window's edge or just outside it; and non-finite corners refused
    as the numpy form refuses them."""
    from retrocam.pose_covariance import clipped_near, clipped_near_numpy

    rng = np.random.default_rng(21)
    answers = {True: 0, False: 0}
    for case in range(3000):
        dtype = (np.uint8, np.uint16)[case % 2]
        top = int(np.iinfo(dtype).max)
        h, w = (int(v) for v in rng.integers(5, 160, 2))
        img = rng.integers(0, top // 2, (h, w)).astype(dtype)
        for _ in range(int(rng.integers(0, 4))):  # a few clipped pixels somewhere
            img[int(rng.integers(0, h)), int(rng.integers(0, w))] = top
        centre = rng.uniform(-20, max(h, w) + 20, 2)
        side = rng.uniform(5, 180)
        turn = rng.uniform(0, 2 * np.pi)
        square = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * side / 2
        rot = np.array([[np.cos(turn), -np.sin(turn)], [np.sin(turn), np.cos(turn)]])
        corners = square @ rot.T + centre + rng.normal(0, 2, (4, 2))
        if case % 7 == 0:  # corners on half pixels: rounding half to even decides
            corners = np.round(corners) + 0.5
        want = clipped_near_numpy(img, corners)
        assert clipped_near(img, corners) is want, case
        assert clipped_near(np.asfortranarray(img), corners) is want, case
        answers[want] += 1
    assert min(answers.values()) > 300  # both answers well represented
    # Sides on a tie of the window's half-width (45 px: 4.5, 65 px: 6.5), rounded half to
    # even (4, 6) as Python rounds: a clipped pixel one beyond that half-width is outside.
    for side, r in ((45, 4), (65, 6)):
        x0 = y0 = 100
        quad = np.array([[x0, y0], [x0 + side, y0], [x0 + side, y0 + side], [x0, y0 + side]])
        for dx, want in ((r, True), (r + 1, False)):
            img = np.zeros((300, 300), np.uint8)
            img[y0, x0 - dx] = 255
            assert clipped_near_numpy(img, quad.astype(float)) is want
            assert clipped_near(img, quad.astype(float)) is want
    img = np.zeros((40, 40), np.uint8)
    for bad in (np.nan, np.inf):
        corners = np.array([[5.0, 5.0], [20.0, 5.0], [20.0, bad], [5.0, 20.0]])
        with pytest.raises((ValueError, OverflowError)):
            clipped_near_numpy(img, corners)
        with pytest.raises((ValueError, OverflowError)):
            clipped_near(img, corners)
