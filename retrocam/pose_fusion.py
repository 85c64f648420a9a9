"""Combining estimates of one pose: weighted means and information-form fusion on SE(3).

The algebra shared by the fusion of a pair's two streams (``fuse.py``) and of
several cameras in the robot frame (``robot/combine.py``). Every covariance
follows ``POSE_COVARIANCE`` (``fuse.py``): 6x6, x y z rx ry rz, about the
fixed axes of the frame the poses are given in.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import lru_cache

import numpy as np

from .corners.aot import fusion_kernels, kernel_input
from .geometry import (
    FloatArray,
    Transform,
    average_quaternions,
    matrix_from_quat,
    pose_difference,
    pose_retract,
)
from .stats import chi2_quantile


@lru_cache(maxsize=64)
def chi2_quantile_6dof(probability: float) -> float:
    """The ``probability`` quantile of the chi-square distribution with 6 degrees of freedom
    (found by bisection; remembered, as every fused pair asks for the configured one)."""
    return chi2_quantile(probability, 6)


def fuse_transforms(poses: Sequence[Transform], weights: Sequence[float]) -> Transform:
    """Weighted mean pose: mean translation, Markley mean rotation."""
    w = np.asarray(weights, dtype=np.float64)
    t = np.sum([p.t * wi for p, wi in zip(poses, w, strict=True)], axis=0) / float(np.sum(w))
    q = average_quaternions(np.stack([p.quat for p in poses]), w)
    return Transform._trusted(matrix_from_quat(q), t)


def fuse_information(
    poses: Sequence[Transform], covs: Sequence[FloatArray], iterations: int = 2
) -> tuple[Transform, FloatArray]:
    """Information-form fusion of poses with covariances (``POSE_COVARIANCE``), one frame.

    Linearised about the pose with the most information, the tangent-space
    estimate ``(sum I_i)^-1 sum I_i d_i`` (``I_i = cov_i^-1``, ``d_i`` the i-th
    pose's difference from the linearisation point) is applied and the step
    repeated about the result. Returns the fused pose and ``(sum I_i)^-1``.
    """
    x, cov, _ = fuse_information_terms(poses, covs, iterations)
    return x, cov


def fuse_information_terms(
    poses: Sequence[Transform], covs: Sequence[FloatArray], iterations: int = 2
) -> tuple[Transform, FloatArray, list[FloatArray]]:
    """``fuse_information`` and the informations ``I_i`` it used.

    Sums run in the order of the poses, as numpy's reduction over a first axis
    does. The first step's term of the linearisation pose itself is left out: its
    difference from itself is zero but for rounding (``Exp`` of ``R R^T``, 1e-16).
    """
    infos: list[FloatArray] = [np.asarray(np.linalg.inv(c), dtype=np.float64) for c in covs]
    total = infos[0]
    for info in infos[1:]:
        total = total + info
    fused_cov = np.linalg.inv(total)
    traces = [sum(i.diagonal().tolist()) for i in infos]
    start = traces.index(max(traces))
    x = poses[start]
    for step in range(iterations):
        rhs = None
        for k, (i, p) in enumerate(zip(infos, poses, strict=True)):
            if step == 0 and k == start:
                continue
            term = i @ pose_difference(x, p)
            rhs = term if rhs is None else rhs + term
        if rhs is not None:
            x = pose_retract(x, fused_cov @ rhs)
    return x, 0.5 * (fused_cov + fused_cov.T), infos


def mahalanobis2(Ta: Transform, cov_a: FloatArray, Tb: Transform, cov_b: FloatArray) -> float:
    """Squared Mahalanobis distance between two independent pose estimates."""
    e = pose_difference(Ta, Tb)
    return float(e @ np.linalg.solve(cov_a + cov_b, e))


def _pose_inputs(T: Transform, cov: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """A pose and its covariance as the fusion kernels take them (``kernel_input``)."""
    return kernel_input(T.R, (3, 3)), kernel_input(T.t, (3,)), kernel_input(cov, (6, 6))


def fuse_two(
    Ta: Transform, cov_a: FloatArray, Tb: Transform, cov_b: FloatArray
) -> tuple[Transform, FloatArray, float, float]:
    """``fuse_information_terms`` of two poses, compiled (``corners/fusion_kernels.py``):
    the fused pose, its covariance, the first pose's share of the information
    (``trace(cov I_a) / 6``, 0..1) and the angle between the two rotations (radians).

    Raises:
        numpy.linalg.LinAlgError: a covariance is singular (as numpy's inverse).
    """
    R, t, cov, out = np.empty((3, 3)), np.empty(3), np.empty((6, 6)), np.empty(2)
    args = (*_pose_inputs(Ta, cov_a), *_pose_inputs(Tb, cov_b))
    if not fusion_kernels()[0](*args, R, t, cov, out):
        msg = "Singular matrix"
        raise np.linalg.LinAlgError(msg)
    return Transform._trusted(R, t), cov, float(out[0]), float(out[1])


def mahalanobis2_two(Ta: Transform, cov_a: FloatArray, Tb: Transform, cov_b: FloatArray) -> float:
    """``mahalanobis2``, compiled (``corners/fusion_kernels.py``).

    Raises:
        numpy.linalg.LinAlgError: ``cov_a + cov_b`` is singular (as numpy's solve).
    """
    d2 = float(fusion_kernels()[1](*_pose_inputs(Ta, cov_a), *_pose_inputs(Tb, cov_b)))
    if d2 == -math.inf:  # the kernel's word for singular (rounding can make d2 negative)
        msg = "Singular matrix"
        raise np.linalg.LinAlgError(msg)
    return d2
