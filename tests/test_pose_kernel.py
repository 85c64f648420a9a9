"""The compiled pose step (``pose_solutions.solve``) gives what the numpy forms give.

``solve`` replaces ``estimate_poses`` followed by ``with_covariances`` in detection
for speed. It is held to the stored results of every detection of
tests/floor_cases.py (the same tolerances as tests/test_floor_equivalence.py:
1e-9 relative, 1e-9 m and rad), with the compiled kernel loaded the way
detection loads it (the module built ahead of time where there is one, numba
otherwise), and to the numpy forms on lenses of every model, on degenerate
quads and at the image's border: to 1e-9, but covariances through a
distorting lens to 1e-7 (``DISTORTED_REL`` says why).
"""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np
import pytest

from retrocam.camera_model import CameraModel
from retrocam.detect import estimate_poses, marker_object_points
from retrocam.geometry import Transform, rotation_angle
from retrocam.pose_covariance import clipped_near, model_for, with_covariances
from retrocam.pose_solutions import beyond_kernels, solve
from retrocam.sim.sensors import preset

from .floor_cases import PATH
from .test_floor_equivalence import POSE_TOL, _cases, _detections, _pose_of, _same
from .test_floor_equivalence import _same_pose as _same_rounding

MODEL = model_for("edges")

#: OpenCV hands IPPE's rotations out as rotation vectors (its ``rot2vec``, an ``acos``
#: of the trace), which near a half turn, a marker seen face on, lose precision (up to
#: 1.6e-5 of a matrix entry on noise-free corners); the kernel hands the matrices on, to
#: 1e-11 of the truth (``test_ippe_keeps_its_rotations_to_rounding_near_a_half_turn``).
#: The stored poses and the numpy forms come from OpenCV, so a rotation within
#: ``HALF_TURN_RAD`` of a half turn is held to ``HALF_TURN_TOL`` against them, ten times
#: the largest difference on the stored face-on sequence and this module's poses (1e-9
#: rad); translations, and every other rotation, to ``POSE_TOL``. The reprojection error
#: and covariance move with it, by up to 6e-9 of themselves there (1e-10 elsewhere);
#: ``HALF_TURN_REL`` bounds them. A pose OpenCV rounds further off than that is not one
#: these tests hold.
HALF_TURN_RAD = 0.05
HALF_TURN_TOL = 1e-8
HALF_TURN_REL = 1e-7


def _near_half_turn(T: Transform) -> bool:
    return math.pi - rotation_angle(T.R, np.eye(3)) <= HALF_TURN_RAD


def _same_pose(a: Transform, b: Transform, what: str) -> None:
    if not _near_half_turn(b):
        _same_rounding(a, b, what)
        return
    dt = float(np.linalg.norm(a.t - b.t))
    da = rotation_angle(a.R, b.R)
    assert dt <= POSE_TOL and da <= HALF_TURN_TOL, f"{what}: {dt:.2e} m, {da:.2e} rad apart"


@pytest.fixture(scope="module")
def ref() -> dict[str, Any]:
    if not PATH.exists():
        pytest.skip("stored cases missing")
    with np.load(PATH) as data:
        return {k: data[k] for k in data.files}


def test_every_stored_detection_gets_its_stored_poses_and_covariances(ref: dict[str, Any]) -> None:
    checked = 0
    for name, sensor, k in _cases(ref):
        cams = {"color": preset(sensor).color, "ir": preset(sensor).ir}
        for stream in ("color", "ir"):
            gray = ref[f"{name}/{k}/{stream}/gray"]
            raw = ref[f"{name}/{k}/{stream}/raw"]
            for p in _detections(ref, name, k, stream):
                corners = ref[p + "corners"]
                obj = marker_object_points(float(ref[p + "size"]))
                clipped = clipped_near(raw, corners)
                got = solve(corners, obj, cams[stream], gray, MODEL, clipped)
                assert len(got) == int(ref[p + "n"]), p
                for i, (T, e, cov) in enumerate(got):
                    want = _pose_of(ref, f"{p}{i}/")
                    _same_pose(T, want, p)
                    rel = HALF_TURN_REL if _near_half_turn(want) else 1e-9
                    _same(e, ref[f"{p}{i}/reproj"], p + " reprojection", rel)
                    c = np.nan if cov is None else cov
                    _same(c, ref[f"{p}{i}/cov"], f"{p}{i} cov", rel)
                checked += 1
    assert checked >= 80


def _numpy(corners: Any, size: float, cam: CameraModel, gray: Any, clipped: bool) -> list[Any]:
    cands = estimate_poses(corners, size, cam)
    obj = marker_object_points(size)
    cands = with_covariances(cands, gray, corners, obj, cam, MODEL, clipped) if cands else ()
    return [(c.T_cam_marker, c.reproj_px, c.cov) for c in cands]


#: Covariances through a distorting lens: the lens's 2x2 Jacobian is a forward
#: difference (step 1e-6) of the projection, and the kernel's projection (Horner form)
#: and OpenCV's (power sums, times 1/r) differ by up to 2e-13 px, which the step turns
#: into 2e-9 relative on strong lenses (fisheye at 58 degrees). The difference itself is
#: only good to about 1e-6, so 1e-7 still tells a changed method from rounding.
DISTORTED_REL = 1e-7


def _close(a: Any, b: Any, what: str, rel: float) -> None:
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    assert x.shape == y.shape, what
    if np.all(np.isnan(y)):
        assert np.all(np.isnan(x)), f"{what}: expected none"
        return
    err = float(np.max(np.abs(x - y))) / max(float(np.max(np.abs(y))), 1e-300)
    assert err <= rel, f"{what}: {err:.2e} relative"


def _agree(a: list[Any], b: list[Any], what: str, cov_rel: float = 1e-9) -> None:
    assert len(a) == len(b), what
    for (Ta, ea, ca), (Tb, eb, cb) in zip(a, b, strict=True):
        _same_pose(Ta, Tb, what)
        _same(ea, eb, what + " reprojection")
        _close(np.nan if ca is None else ca, np.nan if cb is None else cb, what + " cov", cov_rel)


def _scene(cam: CameraModel, T: Transform, size: float, seed: int) -> tuple[Any, Any]:
    """The marker's projected corners with 0.2 px noise, and a noisy image with a dark
    square where the marker is (enough texture for the noise prior's statistics)."""
    rng = np.random.default_rng(seed)
    pts = T @ marker_object_points(size)
    corners = cam.project(pts) + rng.normal(0.0, 0.2, (4, 2))
    w, h = cam.size
    gray = np.clip(rng.normal(180.0, 3.0, (h, w)), 0, 255).astype(np.uint8)
    cv2.fillConvexPoly(gray, np.round(corners).astype(np.int32), 30)
    return corners, gray


LENSES = {
    "pinhole": CameraModel(640, 480, np.array([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]])),
    "pinhole with skew": CameraModel(
        640, 480, np.array([[600.0, 2.0, 320], [0, 610.0, 240], [0, 0, 1]])
    ),
    "plumb_bob": CameraModel(
        1280,
        720,
        np.array([[910.0, 0, 640], [0, 905.0, 360], [0, 0, 1]]),
        D=np.array([0.1, -0.25, 0.001, -0.002, 0.08]),
    ),
    "rational_polynomial": CameraModel(
        512,
        424,
        np.array([[365.0, 0, 256], [0, 365.0, 212], [0, 0, 1]]),
        "rational_polynomial",
        np.array([0.09, -0.27, 0.0005, 0.001, 0.09, 0.01, -0.02, 0.03]),
    ),
    "equidistant": CameraModel(
        848,
        800,
        np.array([[285.0, 0, 424], [0, 285.0, 400], [0, 0, 1]]),
        "equidistant",
        np.array([-0.01, 0.04, -0.04, 0.007]),
    ),
}


@pytest.mark.parametrize("lens", sorted(LENSES))
def test_every_lens_model_gives_the_numpy_forms(lens: str) -> None:
    cam = LENSES[lens]
    poses = [
        Transform.from_euler_xyz((0.3, -0.2, 0.1), (0.05, -0.03, 0.9)),
        Transform.from_euler_xyz((0.0, 0.05, 0.0), (-0.1, 0.08, 2.5)),  # far, ambiguous
        Transform.from_euler_xyz((0.7, 0.0, 0.3), (0.15, 0.1, 0.6)),  # steep, off-centre
    ]
    rel = 1e-9 if cam.is_rectified else DISTORTED_REL
    for seed, T in enumerate(poses):
        corners, gray = _scene(cam, T, 0.15, seed)
        for clipped in (False, True):
            want = _numpy(corners, 0.15, cam, gray, clipped)
            assert want, (lens, seed)
            got = solve(corners, marker_object_points(0.15), cam, gray, MODEL, clipped)
            _agree(got, want, f"{lens} pose {seed} clipped {clipped}", rel)


def test_strong_lenses_at_wide_angles_agree_within_the_forward_differences_reach() -> None:
    fisheye = LENSES["equidistant"]
    wide = CameraModel(
        1280,
        800,
        np.array([[400.0, 0, 640], [0, 400.0, 400], [0, 0, 1]]),
        "rational_polynomial",
        np.array([2.5, 0.8, 0.0, 0.0, 0.02, 2.9, 1.5, 0.15]),
    )
    for cam, T, seed in (
        (fisheye, Transform.from_euler_xyz((0.4, -0.6, 0.2), (1.3, 0.9, 1.0)), 7),
        (wide, Transform.from_euler_xyz((0.3, 0.4, 0.1), (0.9, -0.5, 0.8)), 2),
    ):
        corners, gray = _scene(cam, T, 0.15, seed)
        want = _numpy(corners, 0.15, cam, gray, False)
        assert want
        got = solve(corners, marker_object_points(0.15), cam, gray, MODEL)
        _agree(got, want, cam.distortion_model, DISTORTED_REL)


def test_an_equidistant_lens_without_coefficients_is_the_ideal_fisheye_not_a_pinhole() -> None:
    # All four coefficients zero: theta_d = theta. project() maps it so; normalize() and
    # the kernels once took it for a pinhole (is_rectified), and a pose then reprojected
    # 11 px off in the numpy forms while the kernel's matched its own wrong pose.
    K = np.array([[285.0, 0, 424], [0, 285.0, 400], [0, 0, 1]])
    cam = CameraModel(848, 800, K, "equidistant", np.zeros(4))
    assert not cam.is_rectified
    pts = np.array([[0.3, -0.2, 0.9], [-0.6, 0.4, 0.5], [0.0, 0.0, 2.0]])
    px = cam.project(pts)
    xy = cam.normalize(px)
    assert np.allclose(xy, pts[:, :2] / pts[:, 2:], atol=1e-9)
    T = Transform.from_euler_xyz((0.3, -0.2, 0.1), (0.4, -0.3, 0.9))
    corners, gray = _scene(cam, T, 0.15, 4)
    got = solve(corners, marker_object_points(0.15), cam, gray, MODEL)
    want = _numpy(corners, 0.15, cam, gray, False)
    _agree(got, want, "ideal fisheye", DISTORTED_REL)
    assert got[0][1] < 1.0  # reprojects onto the noisy corners (0.2 px), not 11 px off


def test_inputs_of_other_types_are_converted_or_refused_not_misread() -> None:
    cam = LENSES["pinhole"]
    T = Transform.from_euler_xyz((0.3, -0.2, 0.1), (0.05, -0.03, 0.9))
    corners, gray = _scene(cam, T, 0.15, 1)
    obj = marker_object_points(0.15)
    for odd in (obj.astype(np.float32), obj.reshape(4, 1, 3), np.asfortranarray(obj)):
        # The same values as (4, 3) doubles: 0.075 m in float32 is a slightly other marker.
        want = solve(corners, np.array(odd, dtype=np.float64).reshape(4, 3), cam, gray, MODEL)
        assert want
        _agree(solve(corners, odd, cam, gray, MODEL), want, f"points {odd.dtype} {odd.shape}")
    with pytest.raises(ValueError, match="8-bit grey"):
        solve(corners, obj, cam, gray.astype(np.uint16), MODEL)
    with pytest.raises(ValueError, match="8-bit grey"):
        solve(corners, obj, cam, np.dstack([gray] * 3), MODEL)


def test_a_marker_at_the_image_border_and_an_image_smaller_than_a_patch() -> None:
    cam = LENSES["pinhole"]
    T = Transform.from_euler_xyz((0.2, 0.1, 0.0), (-0.47, -0.345, 1.0))
    corners, gray = _scene(cam, T, 0.1, 3)
    assert corners.min() < 10.0  # the patches are shifted inside the image
    _agree(
        solve(corners, marker_object_points(0.1), cam, gray, MODEL),
        _numpy(corners, 0.1, cam, gray, False),
        "border",
    )
    tiny = gray[:5, :5].copy()  # no patch fits: the model's floors
    _agree(
        solve(corners, marker_object_points(0.1), cam, tiny, MODEL),
        _numpy(corners, 0.1, cam, tiny, False),
        "tiny image",
    )


def test_a_quad_through_its_centre_has_poses_without_covariances() -> None:
    cam = LENSES["pinhole"]
    corners = np.array([[300.0, 200.0], [340.0, 200.0], [300.0, 240.0], [320.0, 220.0]])
    gray = np.full((480, 640), 120, np.uint8)
    got = solve(corners, marker_object_points(0.1), cam, gray, MODEL)
    want = _numpy(corners, 0.1, cam, gray, False)
    _agree(got, want, "degenerate quad")
    assert all(cov is None for _, _, cov in got)


def test_a_lens_beyond_eight_coefficients_is_left_to_the_numpy_forms() -> None:
    K = np.array([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]])
    D = np.r_[0.1, -0.2, 0.0, 0.0, 0.05, 0, 0, 0, 0.01, 0, 0, 0]
    prism = CameraModel(640, 480, K, "opencv", D)
    assert beyond_kernels(prism)
    D[8] = 0.0
    assert not beyond_kernels(CameraModel(640, 480, K, "opencv", D))
    assert not beyond_kernels(LENSES["rational_polynomial"])


def test_non_finite_corners_give_no_pose_or_the_numpy_error() -> None:
    cam = LENSES["pinhole"]
    gray = np.full((480, 640), 120, np.uint8)
    corners = np.array([[300.0, 200.0], [np.nan, 200.0], [340.0, 240.0], [300.0, 240.0]])
    try:
        want: Any = _numpy(corners, 0.1, cam, gray, False)
    except ValueError as exc:
        want = exc
    if isinstance(want, ValueError):
        with pytest.raises(ValueError, match="NaN or infinite"):
            solve(corners, marker_object_points(0.1), cam, gray, MODEL)
    else:
        _agree(solve(corners, marker_object_points(0.1), cam, gray, MODEL), want, "nan corner")


# Not the skewed camera matrix: CameraModel.project (OpenCV's projectPoints) leaves skew
# out where normalize takes it in, so its corners are of another pose.
@pytest.mark.parametrize("lens", ["pinhole", "plumb_bob", "rational_polynomial"])
def test_ippe_keeps_its_rotations_to_rounding_near_a_half_turn(lens: str) -> None:
    # Noise-free corners of a marker seen face on (a half turn about x: the marker's z
    # towards the camera), its rotation vector perturbed by normal noise of 0 to 0.5 rad
    # a component: one of the two solutions is the true pose, to rounding. (OpenCV's
    # solvePnPGeneric gave rotations up to 1.6e-5 off on these, 1e-12 from a face-on
    # view: its rotation vectors.)
    cam = LENSES[lens]
    rng = np.random.default_rng(3)
    obj = marker_object_points(0.15)
    gray = np.full((cam.height, cam.width), 120, np.uint8)
    worst_R = worst_t = 0.0
    for tilt in (0.0, 1e-6, 1e-4, 1e-2, 0.2, 0.5):
        for _ in range(20):
            w = np.array([math.pi, 0.0, 0.0]) + rng.normal(0.0, tilt + 1e-12, 3)
            T = Transform.from_rvec(w, (0.02, -0.01, 0.8))
            got = solve(cam.project(T @ obj), obj, cam, gray, MODEL)
            assert got, tilt
            R_err = min(float(np.abs(S.R - T.R).max()) for S, _, _ in got)
            t_err = min(float(np.abs(S.t - T.t).max()) for S, _, _ in got)
            worst_R, worst_t = max(worst_R, R_err), max(worst_t, t_err)
    # Through the camera model's projection and back: up to 2e-12 on a pinhole (40 seeds
    # of this loop), and through a lens its iteration's 1e-12 (normalised) on top.
    tol = 1e-11 if cam.is_rectified else 1e-10
    assert worst_R <= tol and worst_t <= tol, (worst_R, worst_t)


def test_ippe_gives_no_solution_for_a_degenerate_quad() -> None:
    cam = LENSES["pinhole"]
    gray = np.full((480, 640), 120, np.uint8)
    obj = marker_object_points(0.1)
    line = np.array([[300.0, 200.0], [320.0, 200.0], [340.0, 200.0], [360.0, 200.0]])
    point = np.full((4, 2), 250.0)
    for corners in (line, point):
        assert solve(corners, obj, cam, gray, MODEL) == []
        assert estimate_poses(corners, 0.1, cam) == ()


def test_a_face_on_square_symmetric_about_the_principal_point_has_its_poses() -> None:
    # 1 - r**2 rounds a little below zero here: OpenCV takes its square root (a NaN) and
    # the numpy forms refuse the marker; the kernel takes it as 0.
    cam = LENSES["pinhole"]
    gray = np.full((480, 640), 120, np.uint8)
    corners = np.array([[319.0, 74.0], [321.0, 74.0], [321.0, 76.0], [319.0, 76.0]])
    got = solve(corners, marker_object_points(0.1), cam, gray, MODEL)
    assert got and all(np.isfinite(T.t).all() and np.isfinite(T.R).all() for T, _, _ in got)
    assert got[0][1] < 1e-9  # noise-free: it reprojects onto them
    assert got[0][0].t[2] == pytest.approx(0.1 * 600.0 / 2.0, rel=1e-9)


def test_corners_the_lens_cannot_be_inverted_at_are_undistorted_as_opencv_does() -> None:
    # Far outside a plumb_bob image the fixed-point iteration stops short, and beyond a
    # fisheye's 90 degrees there is no ray: both are undistorted by OpenCV instead (the
    # kernel's own would give a pose 0.23 m off, or another pose).
    bob, fisheye = LENSES["plumb_bob"], LENSES["equidistant"]
    far = Transform.from_rvec(np.array([math.pi, 0.0, 0.0]), (1.10, 0.616, 0.9))
    exact = bob.project(far @ marker_object_points(0.15))
    noise = np.random.default_rng(5).normal(0.0, 0.2, (4, 2))
    cases = [
        (bob, exact + noise, 0.15),
        (fisheye, np.array([[20.0, 20.0], [40.0, 20.0], [40.0, 40.0], [20.0, 40.0]]), 0.1),
    ]
    for cam, corners, size in cases:
        gray = np.full((cam.height, cam.width), 120, np.uint8)
        want = _numpy(corners, size, cam, gray, False)
        got = solve(corners, marker_object_points(size), cam, gray, MODEL)
        assert len(got) == len(want)
        for (Ta, ea, ca), (Tb, eb, cb) in zip(got, want, strict=True):
            _same_pose(Ta, Tb, cam.distortion_model)
            # Projected there, the kernel's Horner form and OpenCV's power sums round
            # apart by 1e-7 of the small reprojection error, and the covariance with it.
            _same(ea, eb, "reprojection", 1e-6)
            _close(np.nan if ca is None else ca, np.nan if cb is None else cb, "cov", 1e-6)
    got = solve(exact, marker_object_points(0.15), bob, np.full((720, 1280), 120, np.uint8), MODEL)
    assert float(np.abs(got[0][0].t - far.t).max()) < 1e-9


def test_corners_too_large_for_the_arithmetic_are_refused_as_not_finite() -> None:
    cam = LENSES["pinhole"]
    gray = np.full((480, 640), 120, np.uint8)
    corners = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.1]]) * 1e150
    with pytest.raises(ValueError, match="NaN or infinite"):
        _numpy(corners, 0.1, cam, gray, False)
    with pytest.raises(ValueError, match="NaN or infinite"):
        solve(corners, marker_object_points(0.1), cam, gray, MODEL)
