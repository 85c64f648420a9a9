"""The compiled projection of predicted markers gives what its numpy form gives.

``roi.projected_corners`` places each predicted marker's corners in a stream's
image with their pixel covariances, through the compiled kernel
(``corners/projection_kernels.py``, loaded as detection loads it: the module
built ahead of time where there is one, numba otherwise), and through numpy and
OpenCV's ``projectPoints`` for a lens with more than 8 coefficients. Both are
held to each other here on every lens model, with and without motion
covariances, and for markers partly behind the camera.

Tolerances: corners to 1e-9 px (the lens's arithmetic in another order than
OpenCV's); covariances to 1e-6 relative, as the Jacobian is a difference of
projections 1e-4 m apart, which turns a 1e-13 px difference in a projection
into 1e-9 of the Jacobian, and a covariance is two of them.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from retrocam.camera_model import CameraModel
from retrocam.geometry import Transform
from retrocam.search import roi
from retrocam.search.predict import Prediction
from retrocam.sim.sensors import preset

from .test_camera_model import MODELS, K

LENSES = {**MODELS, "kinect2 colour": preset("kinect2").color}


def _predictions(rng: np.random.Generator, n: int, motion: bool) -> list[Prediction]:
    out = []
    for k in range(n):
        t = np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.3, 0.3), rng.uniform(0.4, 3.0)])
        angles = rng.uniform(-0.6, 0.6, 3) + np.array([math.pi, 0.0, 0.0])
        A = rng.normal(size=(6, 6)) * np.array([1e-3] * 3 + [1e-2] * 3)
        B = rng.normal(size=(6, 6)) * np.array([3e-3] * 3 + [2e-2] * 3)
        out.append(
            Prediction(
                k,
                float(rng.uniform(0.05, 0.2)),
                Transform.from_euler_xyz(angles, t),
                A @ A.T,
                0.03,
                motion_cov=B @ B.T if motion and k % 2 == 0 else None,
            )
        )
    return out


def _numpy_projection(
    preds: list[Prediction], T: Transform, camera: CameraModel
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray | None] | None]:
    """``projected_corners`` by its numpy form, whatever the lens."""
    real = roi.beyond_kernels
    roi.beyond_kernels = lambda camera: True  # type: ignore[assignment]
    try:
        return roi.projected_corners(preds, T, camera)
    finally:
        roi.beyond_kernels = real  # type: ignore[assignment]


def _same(got: list, want: list) -> None:
    assert len(got) == len(want)
    for g, w in zip(got, want, strict=True):
        assert (g is None) == (w is None)
        if g is None or w is None:
            continue
        assert np.abs(g[0] - w[0]).max() <= 1e-9
        np.testing.assert_allclose(g[1], w[1], rtol=1e-6, atol=1e-12)
        assert (g[2] is None) == (w[2] is None)
        if g[2] is not None and w[2] is not None:
            np.testing.assert_allclose(g[2], w[2], rtol=1e-6, atol=1e-12)


@pytest.mark.parametrize("lens", sorted(LENSES))
def test_the_kernel_projects_as_numpy_and_opencv_do(lens: str) -> None:
    camera = LENSES[lens]
    rng = np.random.default_rng(sorted(LENSES).index(lens))
    T_ir_color = Transform.from_euler_xyz((0.01, -0.02, 0.005), (-0.05, 0.001, 0.002))
    for n in (1, 3):
        for motion in (False, True):
            preds = _predictions(rng, n, motion)
            for T in (Transform(), T_ir_color):
                _same(roi.projected_corners(preds, T, camera), _numpy_projection(preds, T, camera))


def test_a_marker_partly_behind_the_camera_is_none_and_the_others_are_kept() -> None:
    camera = LENSES["plumb_bob"]
    preds = _predictions(np.random.default_rng(3), 3, True)
    # The middle marker straddles the camera plane: one edge in front, one behind.
    preds[1] = Prediction(
        1, 0.2, Transform.from_euler_xyz((1.5, 0.0, 0.0), (0.0, 0.0, 0.06)), preds[1].cov, 0.03
    )
    got = roi.projected_corners(preds, Transform(), camera)
    assert got[1] is None
    assert got[0] is not None
    assert got[2] is not None
    _same(got, _numpy_projection(preds, Transform(), camera))


def test_a_lens_beyond_8_coefficients_takes_the_numpy_form() -> None:
    D = np.array([0.1, -0.2, 0.001, 0.0, 0.05, 0.0, 0.0, 0.0, 0.002, 0.0, 0.0, 0.0])
    camera = CameraModel(640, 480, K, "opencv", D)
    assert roi.beyond_kernels(camera)
    preds = _predictions(np.random.default_rng(5), 2, True)
    got = roi.projected_corners(preds, Transform(), camera)
    # Held to OpenCV's projection of the predicted corners with all 12 coefficients.
    for p, g in zip(preds, got, strict=True):
        assert g is not None
        want = camera.project(p.T_color_marker @ roi.marker_object_points(p.size_m))
        assert np.abs(g[0] - want).max() <= 1e-9


def test_arrays_in_any_layout_or_precision_project_the_same() -> None:
    # The built module reads its inputs as C-ordered float64 whatever they are: a
    # Fortran-ordered rotation or camera matrix, or a float32 covariance, must reach it
    # converted, not reinterpreted.
    preds = _predictions(np.random.default_rng(11), 2, True)
    camera = LENSES["plumb_bob"]
    T = Transform.from_euler_xyz((0.01, -0.02, 0.005), (-0.05, 0.001, 0.002))
    want = roi.projected_corners(preds, T, camera)
    T_f = Transform(np.asfortranarray(T.R), T.t)
    camera_f = CameraModel(640, 480, np.asfortranarray(camera.K), "plumb_bob", camera.D)
    assert T_f.R.flags.c_contiguous and camera_f.K.flags.c_contiguous
    single = [
        Prediction(p.id, p.size_m, p.T_color_marker, p.cov.astype(np.float32), p.age_s)
        for p in preds
    ]
    got = roi.projected_corners(preds, T_f, camera_f)
    _same(got, want)
    for g, w in zip(roi.projected_corners(single, T, camera), want, strict=True):
        assert g is not None and w is not None
        assert np.abs(g[0] - w[0]).max() < 1e-9  # the corners do not depend on the covariance


def test_a_covariance_of_the_wrong_shape_is_refused() -> None:
    preds = _predictions(np.random.default_rng(12), 1, False)
    bad = Prediction(0, 0.1, preds[0].T_color_marker, np.eye(3) * 1e-6, 0.03)
    with pytest.raises(ValueError, match="6x6"):
        roi.projected_corners([bad], Transform(), LENSES["pinhole"])
