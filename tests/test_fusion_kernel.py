"""The compiled fusion of a marker's two stream poses gives what its numpy form gives.

``pose_fusion.fuse_two`` and ``mahalanobis2_two`` (``corners/fusion_kernels.py``,
loaded as detection loads kernels: the module built ahead of time where there
is one, numba otherwise) stand in ``fuse.py`` for ``fuse_information_terms`` of
two poses and ``mahalanobis2``, which the robot frame still uses for any
number of cameras. They are held to each other here on random poses and
covariances: near and far apart, turned by up to 3.14 rad, and with the
rotation differences below 1e-5 rad that OpenCV's log reads as none. (Within
1e-5 rad of a half turn OpenCV's log, after its SVD, can differ by 1e-6 rad:
see the kernel's module docstring.)

Tolerance 1e-10 (relative, and absolute in metres and radians): the same
arithmetic summed in another order, its 1e-16 rounding grown by the
covariances' condition numbers (up to about 1e4 here; detection's stream poses
on the simulated moving-marker sequence: 5 to 5e3).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from retrocam.geometry import Transform, pose_difference, rotation_angle
from retrocam.pose_fusion import (
    fuse_information_terms,
    fuse_two,
    mahalanobis2,
    mahalanobis2_two,
)
from retrocam.stages.se3_filter import so3_exp

TOL = 1e-10


def _cov(rng: np.random.Generator, scale: float) -> np.ndarray:
    """A pose covariance as detection makes them: millimetres and centiradians, with
    correlations, conditioned as theirs are (the floor keeps it below about 1e5)."""
    sigma = np.array([1e-3] * 3 + [1e-2] * 3) * scale
    A = rng.normal(size=(6, 6)) * sigma
    return A @ A.T + np.diag(sigma**2) * 0.05


def _pose(rng: np.random.Generator) -> Transform:
    axis = rng.normal(size=3)
    angle = rng.uniform(0.0, math.pi)
    R = so3_exp(axis / np.linalg.norm(axis) * angle)
    return Transform._trusted(R, rng.uniform(-1.0, 1.0, 3) + np.array([0.0, 0.0, 1.5]))


def _near(T: Transform, rng: np.random.Generator, turn: float, shift: float) -> Transform:
    axis = rng.normal(size=3)
    R = so3_exp(axis / np.linalg.norm(axis) * turn) @ T.R
    return Transform._trusted(R, T.t + rng.normal(size=3) * shift)


def _cases(seed: int) -> list[tuple[Transform, np.ndarray, Transform, np.ndarray]]:
    rng = np.random.default_rng(seed)
    out = []
    for turn, shift in ((1e-7, 1e-6), (3e-6, 1e-4), (0.02, 0.003), (0.5, 0.05), (3.14, 0.2)):
        for _ in range(8):
            Ta = _pose(rng)
            Ca, Cb = _cov(rng, rng.uniform(0.2, 5.0)), _cov(rng, rng.uniform(0.2, 5.0))
            out.append((Ta, Ca, _near(Ta, rng, turn, shift), Cb))
    return out


def test_the_cases_are_conditioned_as_detections_covariances_are() -> None:
    conds = [np.linalg.cond(C) for seed in range(3) for c in _cases(seed) for C in (c[1], c[3])]
    assert 1e3 < max(conds) < 1e5


def _close(a: float | np.ndarray, b: float | np.ndarray) -> bool:
    return bool(np.all(np.abs(np.asarray(a) - np.asarray(b)) <= TOL * (1.0 + np.abs(b))))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fuse_two_gives_the_information_form_of_the_two(seed: int) -> None:
    for Ta, Ca, Tb, Cb in _cases(seed):
        fused, cov, share_a, angle = fuse_two(Ta, Ca, Tb, Cb)
        want, want_cov, (info_a, _) = fuse_information_terms([Ta, Tb], [Ca, Cb])
        assert _close(fused.t, want.t)
        assert _close(fused.R, want.R)
        assert _close(cov, want_cov)
        assert np.array_equal(cov, cov.T)
        want_share = min(max(float(np.trace(want_cov @ info_a)) / 6.0, 0.0), 1.0)
        assert abs(share_a - want_share) <= TOL
        assert abs(angle - rotation_angle(Ta.R, Tb.R)) <= TOL


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_mahalanobis2_two_gives_the_numpy_distance(seed: int) -> None:
    for Ta, Ca, Tb, Cb in _cases(seed):
        assert _close(mahalanobis2_two(Ta, Ca, Tb, Cb), mahalanobis2(Ta, Ca, Tb, Cb))


def test_a_rotation_below_opencvs_threshold_is_read_as_none_by_both() -> None:
    Ta = Transform()
    Tb = Transform._trusted(so3_exp(np.array([4e-6, 0.0, 0.0])), np.zeros(3))
    assert np.array_equal(pose_difference(Ta, Tb)[3:], np.zeros(3))
    cov = np.eye(6) * 1e-4
    assert mahalanobis2_two(Ta, cov, Tb, cov) == mahalanobis2(Ta, cov, Tb, cov) == 0.0


def test_a_singular_covariance_raises_as_numpy_does() -> None:
    T = Transform()
    singular = np.zeros((6, 6))
    with pytest.raises(np.linalg.LinAlgError):
        fuse_information_terms([T, T], [singular, np.eye(6)])
    with pytest.raises(np.linalg.LinAlgError):
        fuse_two(T, singular, T, np.eye(6))
    with pytest.raises(np.linalg.LinAlgError):
        mahalanobis2_two(T, singular, T, singular)


def test_a_covariance_that_is_not_a_number_gives_nan_not_an_error() -> None:
    T = Transform()
    cov = np.eye(6)
    cov[2, 2] = np.nan
    assert math.isnan(mahalanobis2(T, cov, T, np.eye(6)))
    assert math.isnan(mahalanobis2_two(T, cov, T, np.eye(6)))


def test_inputs_in_any_layout_or_precision_fuse_the_same_and_wrong_shapes_are_refused() -> None:
    Ta, Ca, Tb, Cb = _cases(4)[12]
    want = fuse_two(Ta, Ca, Tb, Cb)
    Ta_f = Transform(np.asfortranarray(Ta.R), Ta.t)
    got = fuse_two(Ta_f, np.asfortranarray(Ca), Tb, Cb.astype(np.float32).astype(np.float64))
    assert _close(got[0].t, want[0].t)
    assert _close(got[0].R, want[0].R)
    assert mahalanobis2_two(Ta_f, np.asfortranarray(Ca), Tb, Cb) == pytest.approx(
        mahalanobis2_two(Ta, Ca, Tb, Cb), rel=TOL
    )
    for bad in (np.eye(12), np.eye(3), np.ones(36)):
        with pytest.raises(ValueError, match="shape"):
            fuse_two(Ta, bad, Tb, Cb)
        with pytest.raises(ValueError, match="shape"):
            mahalanobis2_two(Ta, Ca, Tb, bad)


def test_a_sum_that_is_not_positive_definite_gives_numpys_number_not_an_error() -> None:
    # Indefinite but invertible: numpy's solve gives a negative distance, and so must the
    # kernel (only an exactly singular sum is an error).
    T = Transform()
    near = Transform._trusted(so3_exp(np.array([0.0, 0.0, 0.01])), np.array([0.01, 0.0, 0.0]))
    Ca = np.diag([1e-4, 1e-4, 1e-4, 1e-4, 1e-4, -2e-4])
    Cb = np.diag([1e-4] * 6) * 0.5
    want = mahalanobis2(T, Ca, near, Cb)
    assert want < 0.0
    assert _close(mahalanobis2_two(T, Ca, near, Cb), want)
