"""Transforms, quaternions and Markley averaging."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from retrocam.geometry import (
    Transform,
    average_quaternions,
    canonical_quat,
    matrix_from_quat,
    quat_angle,
    quat_from_matrix,
    rotation_angle,
)

finite = st.floats(-1.0, 1.0, allow_nan=False)
quats = arrays(np.float64, 4, elements=finite).filter(lambda q: np.linalg.norm(q) > 0.1)
vectors = arrays(np.float64, 3, elements=st.floats(-10, 10, allow_nan=False))


@given(quats)
def test_quaternion_matrix_round_trip(q: np.ndarray) -> None:
    q = canonical_quat(q)
    assert np.allclose(quat_from_matrix(matrix_from_quat(q)), q, atol=1e-9)


@given(quats)
def test_matrix_from_quat_is_a_rotation(q: np.ndarray) -> None:
    R = matrix_from_quat(q)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_half_turns_round_trip() -> None:
    # The singular case of naive matrix-to-quaternion formulas: trace = -1.
    for axis in np.eye(3):
        q = np.append(axis, 0.0)
        assert quat_angle(quat_from_matrix(matrix_from_quat(q)), q) < 1e-9


@given(quats, vectors, quats, vectors)
def test_compose_and_inverse(
    q1: np.ndarray, t1: np.ndarray, q2: np.ndarray, t2: np.ndarray
) -> None:
    a = Transform.from_quat(q1, t1)
    b = Transform.from_quat(q2, t2)
    p = np.array([0.3, -0.2, 1.5])
    assert np.allclose((a @ b) @ p, a @ (b @ p), atol=1e-9)
    assert (a @ a.inverse()).almost_equal(Transform(), atol_m=1e-9, atol_rad=1e-7)


def test_matrix_round_trip_and_validation() -> None:
    T = Transform.from_euler_xyz((0.1, -0.4, 2.0), (1.0, 2.0, 3.0))
    assert Transform.from_matrix(T.matrix).almost_equal(T)
    with pytest.raises(ValueError, match="rotation"):
        Transform(np.diag([1.0, 1.0, -1.0]))  # a reflection
    with pytest.raises(ValueError, match="NaN"):
        Transform(t=np.array([0.0, np.nan, 0.0]))


def test_arrays_are_read_only() -> None:
    T = Transform()
    with pytest.raises(ValueError, match="read-only"):
        T.t[0] = 1.0


def test_rvec_round_trip() -> None:
    T = Transform.from_euler_xyz((0.3, 0.2, -0.1), (0, 0, 1))
    assert Transform.from_rvec(T.rvec, T.t).almost_equal(T, atol_rad=1e-9)


@given(quats, st.floats(0.01, 100.0))
def test_average_of_copies_is_the_rotation(q: np.ndarray, w: float) -> None:
    q = canonical_quat(q)
    assert quat_angle(average_quaternions([q, q, -q], [w, 1.0, 2.0]), q) < 1e-6


@given(quats, quats)
def test_average_ignores_quaternion_signs(a: np.ndarray, b: np.ndarray) -> None:
    m1 = average_quaternions([a, b])
    m2 = average_quaternions([-a, b])
    assert quat_angle(m1, m2) < 1e-6


def test_average_at_plus_minus_180_degrees() -> None:
    # 179 and -179 degrees about z: the mean is 180 degrees, where Euler averaging gives 0.
    qa = Transform.from_euler_xyz((0, 0, math.radians(179))).quat
    qb = Transform.from_euler_xyz((0, 0, math.radians(-179))).quat
    mean = matrix_from_quat(average_quaternions([qa, qb]))
    assert math.degrees(rotation_angle(mean, Transform.from_euler_xyz((0, 0, math.pi)).R)) < 1e-6


@given(st.floats(1.0, 170.0), st.floats(0.05, 20.0))
def test_weighted_average_of_two_rotations_has_markleys_closed_form(
    angle_deg: float, ratio: float
) -> None:
    # Two rotations theta apart about one axis, weights ratio:1. Maximising
    # ratio*cos^2(a) + cos^2(theta/2 - a) over the half angle a puts the mean at
    # atan(sin(theta) / (ratio + cos(theta))) from the first rotation, on the same axis.
    theta = math.radians(angle_deg)
    qa = Transform.from_euler_xyz((0, 0, 0.0)).quat
    qb = Transform.from_euler_xyz((0, 0, theta)).quat
    mean = average_quaternions([qa, qb], [ratio, 1.0])
    expected = math.atan2(math.sin(theta), ratio + math.cos(theta))
    assert quat_angle(mean, qa) == pytest.approx(expected, abs=1e-7)
    assert quat_angle(mean, qa) + quat_angle(mean, qb) == pytest.approx(theta, abs=1e-7)


def test_average_rejects_bad_weights() -> None:
    with pytest.raises(ValueError, match="weights"):
        average_quaternions([[0, 0, 0, 1]], [-1.0])
    with pytest.raises(ValueError, match="zero"):
        average_quaternions(np.zeros((0, 4)))


@settings(max_examples=50)
@given(quats)
def test_rotation_angle_matches_quaternion_angle(q: np.ndarray) -> None:
    R = matrix_from_quat(q)
    assert rotation_angle(np.eye(3), R) == pytest.approx(quat_angle([0, 0, 0, 1], q), abs=1e-6)


def _eigenvector_quat(R: np.ndarray) -> np.ndarray:
    """``quat_from_matrix``'s general method (Bar-Itzhack), forced: a matrix 1e-9 off
    orthonormal takes it, and the result is then moved back by that much at most."""
    return quat_from_matrix(R + 1e-9 * np.eye(3))


@given(quats)
def test_the_fast_quaternion_of_a_rotation_is_the_eigenvectors(q: np.ndarray) -> None:
    """Shepperd's formula (rotations to 1e-12) against the eigenvector (anything else):
    the same quaternion, sign included, to what the 1e-9 perturbation moves it."""
    R = matrix_from_quat(q)
    fast = quat_from_matrix(R)
    assert np.allclose(fast, _eigenvector_quat(R), atol=5e-9)
    assert np.allclose(fast, canonical_quat(q), atol=1e-12)


@pytest.mark.parametrize(
    "R",
    [np.eye(3), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])],
)
def test_half_turns_get_the_canonical_sign(R: np.ndarray) -> None:
    """w = 0: the first non-zero component is made positive, by both methods."""
    fast = quat_from_matrix(R)
    assert np.array_equal(fast, canonical_quat(fast))
    assert np.allclose(fast, _eigenvector_quat(R), atol=5e-9)


def test_a_matrix_not_quite_a_rotation_gets_the_nearest_rotations_quaternion() -> None:
    R = matrix_from_quat([0.1, 0.7, -0.2, 0.6]) * (1 + 1e-7)  # scaled: not orthonormal
    q = quat_from_matrix(R)
    assert np.linalg.norm(q) == pytest.approx(1.0)
    assert np.allclose(q, canonical_quat([0.1, 0.7, -0.2, 0.6]), atol=1e-9)


def test_a_matrix_with_nan_is_refused_not_turned_into_a_quaternion() -> None:
    R = np.eye(3)
    R[2, 2] = np.nan
    with pytest.raises(ValueError, match="NaN or infinite"):
        quat_from_matrix(R)


def test_quaternions_of_rotations_about_an_axis_carry_no_negative_zero() -> None:
    s = math.sqrt(0.5)
    for q in ([0.0, 0.0, s, s], [s, 0.0, 0.0, s], [0.0, -s, 0.0, s]):
        out = quat_from_matrix(Transform.from_quat(q).inverse().R)
        assert not np.any(np.signbit(out[out == 0.0]))


def test_a_rotation_given_in_single_precision_is_taken_as_the_nearest_rotation() -> None:
    # An SDK's extrinsics are float32: a rotation to 1e-7, not to rounding.
    exact = Transform.from_euler_xyz((0.3, -0.2, 1.1)).R
    single = exact.astype(np.float32).astype(np.float64)
    assert np.abs(single @ single.T - np.eye(3)).max() > 1e-9
    T = Transform(single, np.zeros(3))
    assert np.abs(T.R @ T.R.T - np.eye(3)).max() < 1e-15
    assert np.abs(T.R - exact).max() < 1e-7
    assert not T.R.flags.writeable
    # A rotation to rounding is kept as given, to the bit.
    assert np.array_equal(Transform(exact, np.zeros(3)).R, exact)
