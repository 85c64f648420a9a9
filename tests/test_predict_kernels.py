"""The search predictor's compiled steps give the numpy forms they replaced.

``Predictor._extrapolate`` and ``predict._missed`` were numpy and Python; the
forms below are those, kept here as the reference the compiled steps
(corners/predictor_kernels.py) are held to, on random poses, covariances and
time steps: before and after the observations (a prediction between two is an
interpolation), with and without a second observation or misses on either, and
rotations between the two observations from none to a half turn.

Tolerances: the compiled steps do the same operations in the same order, but a
3x3 product's sums may round differently from numpy's matmul. Neither form is
the more accurate, and two things magnify that rounding: ``Log`` divides it by
``sin`` of the rotation it takes (past a quarter turn; an error of ``eps`` in a
rotation matrix becomes about ``eps / sin(angle)``), and the extrapolation
scales the rotation vector by ``dt / span``. So poses are held to
``1e-13 (1 + |dt / span|)``, divided by ``sin(angle)`` past a quarter turn
(about 500 times the double-precision rounding of a unit), and covariances and
misses to 1e-12 relative. The draws keep to what a camera gives: observations
1-100 ms apart, predictions up to 100 ms from them.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from retrocam.corners.aot import kernel_input
from retrocam.geometry import Transform
from retrocam.search import predict
from retrocam.search.predict import Predictor, _Observation
from retrocam.small_arrays import norm
from retrocam.stages.se3_filter import so3_exp, so3_log


def _numpy_extrapolate(
    p: Predictor, marker_id: int, obs: list[_Observation], stamp_ns: int
) -> tuple[Transform, np.ndarray, np.ndarray | None]:
    ref = obs[0]
    dt = (stamp_ns - ref.stamp_ns) / 1e9
    cov = ref.cov.copy()
    R, t = ref.T.R, ref.T.t
    motion_cov = None
    if len(obs) == 2 and obs[1].stamp_ns != ref.stamp_ns:
        other = obs[1]
        span = (ref.stamp_ns - other.stamp_ns) / 1e9
        v = (ref.T.t - other.T.t) / span
        w = so3_log(ref.T.R @ other.T.R.T) / span
        t = t + v * dt
        R = so3_exp(w * dt) @ R
        cov += (dt / span) ** 2 * (ref.cov + other.cov)
        if ref.miss is not None and other.miss is not None:
            reach = abs(dt) * (abs(dt) + abs(span)) / 2.0
            lin = max(ref.miss[0], other.miss[0]) * reach
            ang = max(ref.miss[1], other.miss[1]) * reach
            motion_cov = cov.copy()
            motion_cov[:3, :3] += np.eye(3) * lin**2
            motion_cov[3:, 3:] += np.eye(3) * ang**2
    else:
        cov[:3, :3] += np.eye(3) * (predict._SPEED_M_S * dt) ** 2
        cov[3:, 3:] += np.eye(3) * (predict._SPIN_RAD_S * dt) ** 2
    half = dt * dt / 2.0
    cov[:3, :3] += np.eye(3) * (p.accel_m_s2 * half) ** 2
    cov[3:, 3:] += np.eye(3) * (p.spin_accel_rad_s2 * half) ** 2
    return Transform(R, t), cov, motion_cov


def _numpy_missed(before: list[_Observation], obs: _Observation) -> tuple[float, float]:
    other, ref = before[-2], before[-1]
    span = (ref.stamp_ns - other.stamp_ns) / 1e9
    dt = (obs.stamp_ns - ref.stamp_ns) / 1e9
    t = ref.T.t + (ref.T.t - other.T.t) * (dt / span)
    R = so3_exp(so3_log(ref.T.R @ other.T.R.T) * (dt / span)) @ ref.T.R
    scale = 2.0 / (dt * (dt + span))
    return norm(obs.T.t - t) * scale, norm(so3_log(obs.T.R @ R.T)) * scale


def _rotation(rng: np.random.Generator, angle: float) -> np.ndarray:
    axis = rng.normal(size=3)
    return so3_exp(axis / np.linalg.norm(axis) * angle)


def _cov(rng: np.random.Generator) -> np.ndarray:
    a = rng.normal(scale=1e-3, size=(6, 6))
    # As ``Predictor._add`` keeps it: read-only, C-ordered float64.
    return kernel_input(a @ a.T + np.eye(6) * 1e-8, (6, 6))


def _miss(rng: np.random.Generator, has: bool) -> tuple[float, float] | None:
    return (float(rng.uniform(0, 30)), float(rng.uniform(0, 60))) if has else None


def _two(
    rng: np.random.Generator, stamp_ns: int, gap_ns: int, between: float
) -> tuple[_Observation, _Observation]:
    """An observation at ``stamp_ns`` and one ``gap_ns`` before it, turned ``between``
    rad from each other; either, both or neither with a miss."""
    R = _rotation(rng, rng.uniform(0, math.pi))
    t = np.array([0.0, 0.0, 1.5]) + rng.normal(scale=0.5, size=3)
    ref = _Observation(
        stamp_ns, Transform(R, t), _cov(rng), 0.1, {}, _miss(rng, bool(rng.integers(0, 2)))
    )
    R_other = _rotation(rng, between).T @ R  # ref.R @ other.R.T turns by ``between``
    t_other = t - rng.normal(scale=0.05, size=3)
    other = _Observation(
        stamp_ns - gap_ns,
        Transform(R_other, t_other),
        _cov(rng),
        0.1,
        {},
        _miss(rng, bool(rng.integers(0, 2))),
    )
    return ref, other


def _close(a: Transform, b: Transform, atol: float) -> None:
    np.testing.assert_allclose(a.t, b.t, rtol=0, atol=atol)
    np.testing.assert_allclose(a.R, b.R, rtol=0, atol=atol)


def _check(p: Predictor, obs: list[_Observation], stamp: int, atol: float) -> bool:
    """``p``'s prediction from ``obs`` to ``stamp`` against the numpy form; True when it
    carried a motion covariance."""
    got = p._extrapolate(7, obs, stamp)
    T, cov, motion = _numpy_extrapolate(p, 7, obs, stamp)
    _close(got.T_color_marker, T, atol)
    np.testing.assert_allclose(got.cov, cov, rtol=1e-12, atol=0)
    assert got.age_s == abs((stamp - obs[0].stamp_ns) / 1e9)
    assert (got.motion_cov is None) == (motion is None)
    assert got.cov.flags.writeable  # a prediction's own arrays
    if got.motion_cov is not None and motion is not None:
        np.testing.assert_allclose(got.motion_cov, motion, rtol=1e-12, atol=0)
        return True
    return False


def _pose_tolerance(dt_over_span: float, between: float) -> float:
    """See the module docstring."""
    atol = 1e-13 * (1.0 + abs(dt_over_span))
    return atol / math.sin(between) if between > math.pi / 2 else atol


@pytest.mark.parametrize("seed", range(4))
def test_extrapolation_is_the_numpy_forms(seed: int) -> None:
    rng = np.random.default_rng(seed)
    p = Predictor(accel_m_s2=4.0, spin_accel_rad_s2=15.0)
    moved = 0
    for between in (0.0, 1e-9, *rng.uniform(1e-6, math.pi - 0.01, size=150)):
        gap = int(rng.integers(10**6, 10**8)) * (1 if rng.integers(0, 2) else -1)
        ref, other = _two(rng, int(rng.integers(10**8, 10**9)), gap, float(between))
        ahead = int(rng.integers(-(10**8), 10**8))
        atol = _pose_tolerance(ahead / gap, float(between))
        for obs in ([ref], [ref, other], [ref, ref]):
            moved += _check(p, obs, ref.stamp_ns + ahead, atol)
    assert moved > 20  # both misses (a quarter of the 152 draws): that branch was taken


@pytest.mark.parametrize("short", [1e-5, 1e-6 + 1e-9, 5e-7, 0.0])
def test_extrapolation_near_a_half_turn(short: float) -> None:
    """Between two observations a half turn apart, or nearly: ``Log``'s own branch for
    a half turn (within 1e-6) and its ordinary form just outside it."""
    rng = np.random.default_rng(int(short * 1e9))
    p = Predictor()
    angle = math.pi - short
    # Inside the half-turn branch (within 1e-6) the axis comes from R + I, unmagnified.
    atol = _pose_tolerance(1.0, angle) if short >= 1e-6 else 1e-12
    for _ in range(50):
        ref, other = _two(rng, 10**9, 33_000_000, angle)
        _check(p, [ref, other], 10**9 + 33_000_000, atol)


@pytest.mark.parametrize("seed", range(3))
def test_the_miss_is_the_numpy_forms(seed: int) -> None:
    rng = np.random.default_rng(7 + seed)
    for between in rng.uniform(0, math.pi - 0.01, size=300):
        t0 = int(rng.integers(0, 10**9))
        steps = np.cumsum(rng.integers(10**6, 10**8, size=3))
        other, ref = _two(rng, t0 + int(steps[1]), int(steps[1] - steps[0]), float(between))[::-1]
        obs = _two(rng, t0 + int(steps[2]), 1, float(between))[0]
        got = predict._missed([other, ref], obs)
        assert got is not None
        want = _numpy_missed([other, ref], obs)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-300)
    assert predict._missed([ref], obs) is None


def test_a_predictors_accelerations_are_fixed_when_it_is_made() -> None:
    p = Predictor(accel_m_s2=3.0, spin_accel_rad_s2=9.0)
    assert (p.accel_m_s2, p.spin_accel_rad_s2) == (3.0, 9.0)
    with pytest.raises(AttributeError):
        p.accel_m_s2 = 50.0  # type: ignore[misc]


def test_a_predictor_on_a_moving_marker_keeps_its_predictions() -> None:
    """Observed along a steady turn and slide, the marker is predicted where it goes."""
    p = Predictor()
    step = 33_333_333
    for k in range(5):
        T = Transform(so3_exp(np.array([0.0, 0.02 * k, 0.0])), np.array([0.01 * k, 0.0, 1.0]))
        p.observe("cam", k * step, [(3, 0.1, T, np.eye(6) * 1e-8)])
    (pred,) = p.predict("cam", 5 * step)
    # A constant velocity is extrapolated exactly (to rounding).
    np.testing.assert_allclose(pred.T_color_marker.t, [0.05, 0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(
        pred.T_color_marker.R, so3_exp(np.array([0.0, 0.1, 0.0])), atol=1e-12
    )
    assert pred.motion_cov is not None
    # The marker showed no acceleration: the motion covariance is the one without the
    # prior's, so it is the tighter.
    assert np.trace(pred.motion_cov) < np.trace(pred.cov)
