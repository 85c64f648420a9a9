"""The search predictor's compiled steps give the numpy forms they replaced.

``Predictor._extrapolate`` and ``predict._missed`` were numpy and Python; the
forms below are those, kept here as the reference the compiled steps
(corners/predictor_kernels.py) are held to, on random poses, covariances and
time steps: before and after the observations (a prediction between two is an
interpolation), with and without a second observation or misses, and rotations
up to and near a half turn.

Tolerances: the compiled steps do the same operations in the same order, but a
3x3 product's sums may round differently from numpy's matmul (which may use
fused multiply-adds), and ``Exp`` and ``Log`` amplify that. 1e-12 m and rad on
poses, 1e-12 relative on covariances and misses, is a thousand times the
largest difference seen and a million times below anything the search reads.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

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


def _pose(rng: np.random.Generator, turn: float) -> Transform:
    axis = rng.normal(size=3)
    R = so3_exp(axis / np.linalg.norm(axis) * turn)
    return Transform(R, np.array([0.0, 0.0, 1.5]) + rng.normal(scale=0.5, size=3))


def _cov(rng: np.random.Generator) -> np.ndarray:
    a = rng.normal(scale=1e-3, size=(6, 6))
    return a @ a.T + np.eye(6) * 1e-8


def _observation(rng: np.random.Generator, stamp_ns: int, turn: float, miss: bool) -> _Observation:
    m = (float(rng.uniform(0, 30)), float(rng.uniform(0, 60))) if miss else None
    return _Observation(stamp_ns, _pose(rng, turn), _cov(rng), 0.1, {}, m)


def _close(a: Transform, b: Transform) -> None:
    np.testing.assert_allclose(a.t, b.t, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.R, b.R, rtol=0, atol=1e-12)


@pytest.mark.parametrize("turn", [0.0, 1e-9, 0.3, 2.5, math.pi - 1e-7])
def test_extrapolation_is_the_numpy_forms(turn: float) -> None:
    rng = np.random.default_rng(int(turn * 1e6))
    p = Predictor(accel_m_s2=4.0, spin_accel_rad_s2=15.0)
    moved = 0
    for _ in range(300):
        ref = _observation(rng, int(rng.integers(0, 10**9)), turn, bool(rng.integers(0, 3)))
        gap = int(rng.integers(1, 10**8)) * (1 if rng.integers(0, 2) else -1)
        other = _observation(rng, ref.stamp_ns - gap, rng.uniform(0, turn + 1e-3), True)
        stamp = ref.stamp_ns + int(rng.integers(-(10**8), 10**8))
        for obs in ([ref], [ref, other], [ref, ref]):
            got = p._extrapolate(7, obs, stamp)
            T, cov, motion = _numpy_extrapolate(p, 7, obs, stamp)
            _close(got.T_color_marker, T)
            np.testing.assert_allclose(got.cov, cov, rtol=1e-12, atol=0)
            assert got.age_s == abs((stamp - ref.stamp_ns) / 1e9)
            assert (got.motion_cov is None) == (motion is None)
            if got.motion_cov is not None and motion is not None:
                np.testing.assert_allclose(got.motion_cov, motion, rtol=1e-12, atol=0)
                moved += 1
            assert got.cov.flags.writeable  # a prediction's own arrays
    assert moved > 100  # the branch with both misses was taken


@pytest.mark.parametrize("turn", [0.0, 0.2, 3.0])
def test_the_miss_is_the_numpy_forms(turn: float) -> None:
    rng = np.random.default_rng(7 + int(turn * 10))
    for _ in range(300):
        t0 = int(rng.integers(0, 10**9))
        steps = np.cumsum(rng.integers(1, 10**8, size=3))
        history = [_observation(rng, t0 + int(s), turn, False) for s in steps[:2]]
        obs = _observation(rng, t0 + int(steps[2]), turn, False)
        got = predict._missed(history, obs)
        assert got is not None
        np.testing.assert_allclose(got, _numpy_missed(history, obs), rtol=1e-12, atol=1e-300)
    assert predict._missed(history[:1], obs) is None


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
