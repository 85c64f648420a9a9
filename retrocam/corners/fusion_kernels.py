"""The fusion of a marker's colour and IR poses by their covariances, compiled.

``fuse.py`` fuses the two streams' poses of a marker in information form
(``pose_fusion.fuse_information_terms``: linearised about the pose with more
information, two steps) after choosing, of each stream's plausible IPPE
solutions, the two that agree best by their Mahalanobis distance
(``pose_fusion.mahalanobis2``). Those two functions stay the numpy form (the
robot frame fuses any number of cameras with them); for the pair's two poses
this is the same arithmetic in compiled loops, held to them by
``tests/test_fusion_kernel.py`` to 1e-12.

The rotation log is OpenCV's ``Rodrigues`` (as ``geometry.pose_difference``
takes it), including that it reads a rotation below 1e-5 rad as none; the
inverses are LU factorisations with partial pivoting, as LAPACK's. OpenCV
first makes the matrix orthonormal by SVD, which the log here does not: the
two agree to rounding but within 1e-5 rad of a half turn, where the axis comes
from ``R + I`` and they can differ by up to 1e-6 rad (the distance by 1e-3 of
itself). Poses that far apart are never averaged (``max_disagreement_deg``),
so only the reported ``streams_d2`` of such a pair can show it.

Every input from outside reaches the compiled module through
``aot.kernel_input`` (C order, float64, its shape), as the module reads
whatever it is given as that.

Why compiled: a fused marker's numbers are two 6x6 covariances and two poses,
on which the numpy form's 60-odd calls cost 250-300 us a marker.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import jit
from .pose_kernels import lu_solve, rodrigues


@jit
def rotation_log(R, out):  # type: ignore[no-untyped-def]
    """``out`` (3,): the rotation vector of the rotation ``R``, as OpenCV's ``Rodrigues``
    computes it (after its orthonormalisation, which a rotation leaves as it is)."""
    rx = R[2, 1] - R[1, 2]
    ry = R[0, 2] - R[2, 0]
    rz = R[1, 0] - R[0, 1]
    s = math.sqrt((rx * rx + ry * ry + rz * rz) * 0.25)
    c = (R[0, 0] + R[1, 1] + R[2, 2] - 1.0) * 0.5
    c = 1.0 if c > 1.0 else -1.0 if c < -1.0 else c
    theta = math.acos(c)
    if s < 1e-5:
        if c > 0.0:
            out[0] = out[1] = out[2] = 0.0
            return
        rx = math.sqrt(max((R[0, 0] + 1.0) * 0.5, 0.0))
        ry = math.sqrt(max((R[1, 1] + 1.0) * 0.5, 0.0)) * (-1.0 if R[0, 1] < 0.0 else 1.0)
        rz = math.sqrt(max((R[2, 2] + 1.0) * 0.5, 0.0)) * (-1.0 if R[0, 2] < 0.0 else 1.0)
        if abs(rx) < abs(ry) and abs(rx) < abs(rz) and (R[1, 2] > 0.0) != (ry * rz > 0.0):
            rz = -rz
        theta /= math.sqrt(rx * rx + ry * ry + rz * rz)
        out[0], out[1], out[2] = rx * theta, ry * theta, rz * theta
        return
    vth = 1.0 / (2.0 * s) * theta
    out[0], out[1], out[2] = rx * vth, ry * vth, rz * vth


@jit
def _difference(R_ref, t_ref, R, t, out):  # type: ignore[no-untyped-def]
    """``geometry.pose_difference``: ``out`` (6,) = ``(t - t_ref, Log(R R_ref^T))``."""
    M = np.empty((3, 3))
    for i in range(3):
        out[i] = t[i] - t_ref[i]
        for j in range(3):
            M[i, j] = R[i, 0] * R_ref[j, 0] + R[i, 1] * R_ref[j, 1] + R[i, 2] * R_ref[j, 2]
    w = np.empty(3)
    rotation_log(M, w)
    out[3], out[4], out[5] = w[0], w[1], w[2]


@jit
def _inverse(C, out):  # type: ignore[no-untyped-def]
    """``out`` = ``C^-1`` (6x6); False when ``C`` is singular."""
    A = C.copy()
    for i in range(6):
        for j in range(6):
            out[i, j] = 1.0 if i == j else 0.0
    return lu_solve(A, out)


@jit
def pose_mahalanobis2(R_a, t_a, C_a, R_b, t_b, C_b):  # type: ignore[no-untyped-def]
    """``pose_fusion.mahalanobis2``: the squared Mahalanobis distance between two pose
    estimates; minus infinity when ``C_a + C_b`` is singular (a NaN in them gives NaN,
    and rounding a negative number, as numpy's solve does)."""
    e = np.empty(6)
    _difference(R_a, t_a, R_b, t_b, e)
    S = C_a + C_b
    x = np.empty((6, 1))
    for i in range(6):
        x[i, 0] = e[i]
    if not lu_solve(S, x):
        return -math.inf
    total = 0.0
    for i in range(6):
        total += e[i] * x[i, 0]
    return total


@jit
def fuse_two(R_a, t_a, C_a, R_b, t_b, C_b, R, t, cov, out):  # type: ignore[no-untyped-def]
    """``pose_fusion.fuse_information_terms`` of two poses (two steps): the fused pose
    into ``R`` (3, 3) and ``t`` (3,), its symmetrised covariance into ``cov`` (6, 6),
    and into ``out`` (2,) the first pose's share of the information
    (``trace(cov I_a) / 6``, clipped to 0..1) and the angle between the two rotations
    (``geometry.rotation_angle``). False when a covariance is singular."""
    I_a = np.empty((6, 6))
    I_b = np.empty((6, 6))
    fused = np.empty((6, 6))
    if not (_inverse(C_a, I_a) and _inverse(C_b, I_b) and _inverse(I_a + I_b, fused)):
        return False
    trace_a = 0.0
    trace_b = 0.0
    for i in range(6):
        trace_a += I_a[i, i]
        trace_b += I_b[i, i]
    start = 0 if trace_a >= trace_b else 1
    for i in range(3):
        t[i] = t_a[i] if start == 0 else t_b[i]
        for j in range(3):
            R[i, j] = R_a[i, j] if start == 0 else R_b[i, j]
    d = np.empty(6)
    rhs = np.empty(6)
    step = np.empty(6)
    E = np.empty((3, 3))
    R_new = np.empty((3, 3))
    for it in range(2):
        for i in range(6):
            rhs[i] = 0.0
        for k in range(2):
            if it == 0 and k == start:
                continue
            if k == 0:
                _difference(R, t, R_a, t_a, d)
            else:
                _difference(R, t, R_b, t_b, d)
            for i in range(6):
                acc = 0.0
                for j in range(6):
                    acc += (I_a[i, j] if k == 0 else I_b[i, j]) * d[j]
                rhs[i] += acc
        for i in range(6):
            acc = 0.0
            for j in range(6):
                acc += fused[i, j] * rhs[j]
            step[i] = acc
        rodrigues(step[3:], E)
        for i in range(3):
            for j in range(3):
                R_new[i, j] = E[i, 0] * R[0, j] + E[i, 1] * R[1, j] + E[i, 2] * R[2, j]
        for i in range(3):
            t[i] += step[i]
            for j in range(3):
                R[i, j] = R_new[i, j]
    for i in range(6):
        for j in range(6):
            cov[i, j] = 0.5 * (fused[i, j] + fused[j, i])
    share = 0.0
    for i in range(6):
        for j in range(6):
            share += cov[i, j] * I_a[j, i]
    out[0] = min(max(share / 6.0, 0.0), 1.0)
    # The angle of R_a^T R_b, by atan2 of its sine and cosine (geometry.rotation_angle).
    for i in range(3):
        for j in range(3):
            E[i, j] = R_a[0, i] * R_b[0, j] + R_a[1, i] * R_b[1, j] + R_a[2, i] * R_b[2, j]
    cos = (E[0, 0] + E[1, 1] + E[2, 2] - 1.0) / 2.0
    sx, sy, sz = E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]
    out[1] = math.atan2(math.sqrt(sx * sx + sy * sy + sz * sz) / 2.0, cos)
    return True
