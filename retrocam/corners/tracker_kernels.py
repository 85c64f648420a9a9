"""The tracker's interacting multiple model filter on SE(3), its steps compiled.

``stages/se3_filter.py`` holds the filter (its module docstring has the
method): two models, still and moving, each a pose with a velocity and a 12x12
error-state covariance. Its steps run here on its stacked arrays: the mixing
and prediction over a step, a measurement's innovation against each model, the
Kalman update in Joseph form, and the combined estimate. What is scalar (the
models' weights, the step's transitions and process noise, cached per step
length) stays in Python, as does the rare re-orthonormalisation of the
rotations (numpy's SVD).

SO(3)'s ``Exp``, left Jacobian and ``Log`` are the closed forms of
``se3_filter.py`` in the same order of operations; the 6x6 inverses are LU
factorisations with partial pivoting, as LAPACK's, whose diagonal gives the
log-determinant as numpy's ``slogdet`` does. ``tests/test_floor_equivalence.py``
holds whole tracked sequences to their stored states to 1e-9.

Why compiled: the steps are a few hundred products of 12x12 matrices and
3-vectors, on which numpy's and Python's per-call costs came to 150-200 us a
marker in every pair.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import jit
from .pose_kernels import lu_solve


@jit
def _rodrigues_into(x, y, z, a, b, scale, out):  # type: ignore[no-untyped-def]
    """``out`` = ``scale * (I + a hat(phi) + b hat(phi)^2)`` for ``phi = (x, y, z)``."""
    a2 = x * x + y * y + z * z
    s, sa, sb = scale, scale * a, scale * b
    out[0, 0] = s + sb * (x * x - a2)
    out[0, 1] = sb * x * y - sa * z
    out[0, 2] = sb * x * z + sa * y
    out[1, 0] = sb * x * y + sa * z
    out[1, 1] = s + sb * (y * y - a2)
    out[1, 2] = sb * y * z - sa * x
    out[2, 0] = sb * x * z - sa * y
    out[2, 1] = sb * y * z + sa * x
    out[2, 2] = s + sb * (z * z - a2)


@jit
def _exp_into(x, y, z, out):  # type: ignore[no-untyped-def]
    """``out`` = ``Exp((x, y, z))`` (``se3_filter._exp_list``)."""
    a2 = x * x + y * y + z * z
    if a2 < 1e-12:
        a, b = 1.0 - a2 / 6.0, 0.5 - a2 / 24.0
    else:
        angle = math.sqrt(a2)
        a, b = math.sin(angle) / angle, (1.0 - math.cos(angle)) / a2
    _rodrigues_into(x, y, z, a, b, 1.0, out)


@jit
def _log_into(m, out, o):  # type: ignore[no-untyped-def]
    """``out[o:o+3]`` = ``Log(m)`` (``se3_filter._log``, a half turn included)."""
    ax, ay, az = m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]
    sin2 = math.sqrt(ax * ax + ay * ay + az * az)
    angle = math.atan2(sin2 / 2.0, (m[0, 0] + m[1, 1] + m[2, 2] - 1.0) / 2.0)
    if angle < 1e-8:
        out[o], out[o + 1], out[o + 2] = ax / 2.0, ay / 2.0, az / 2.0
    elif angle < math.pi - 1e-6:
        k = angle / sin2
        out[o], out[o + 1], out[o + 2] = ax * k, ay * k, az * k
    else:
        # Near a half turn the antisymmetric part vanishes: the axis from (m + I) / 2.
        i = 0
        for j in (1, 2):
            if (m[j, j] + 1.0) / 2.0 > (m[i, i] + 1.0) / 2.0:
                i = j
        norm = math.sqrt(max((m[i, i] + 1.0) / 2.0, 1e-12))
        for j in range(3):
            s = (m[j, i] + (1.0 if i == j else 0.0)) / 2.0
            out[o + j] = s / norm * angle


@jit
def _product(a, b, out, transposed):  # type: ignore[no-untyped-def]
    """``out`` = ``a @ b``, or ``a @ b.T`` when ``transposed`` (``out`` may not be ``a``
    or ``b``)."""
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            acc = 0.0
            for k in range(a.shape[1]):
                acc += a[i, k] * (b[j, k] if transposed else b[k, j])
            out[i, j] = acc


@jit
def imm_predict(Rs, x, Ps, d, shares, spreads, dt, Q, F, G):  # type: ignore[no-untyped-def]
    """Mix the two models by ``shares`` and ``spreads`` about their difference ``d``
    (12,), then move them over ``dt`` seconds: ``Rs`` (2, 3, 3), ``x`` (2, 12) and ``Ps``
    (2, 12, 12) in place. ``Q``, ``F``, ``G`` (2, 12, 12) are the step's process noise and
    transitions; the moving model's rotation blocks of ``F`` are written here."""
    P = np.empty((2, 12, 12))
    xm = np.empty((2, 12))
    for m in range(2):
        for i in range(12):
            xm[m, i] = x[m, i] + shares[m] * d[i]
            for j in range(12):
                P[m, i, j] = Ps[m, i, j] + shares[m] * (Ps[1, i, j] - Ps[0, i, j])
                P[m, i, j] += spreads[m] * (d[i] * d[j])
    E = np.empty((3, 3))
    rot = np.empty((3, 3))
    jac = np.empty((3, 3))
    tmp = np.empty((3, 3))
    wx, wy, wz = xm[1, 9] * dt, xm[1, 10] * dt, xm[1, 11] * dt
    a2 = wx * wx + wy * wy + wz * wz
    if a2 < 1e-12:
        a, b, c = 1.0 - a2 / 6.0, 0.5 - a2 / 24.0, 1.0 / 6.0 - a2 / 120.0
    else:
        angle = math.sqrt(a2)
        sin = math.sin(angle)
        a, b, c = sin / angle, (1.0 - math.cos(angle)) / a2, (angle - sin) / (a2 * angle)
    _rodrigues_into(wx, wy, wz, a, b, 1.0, rot)
    _rodrigues_into(wx, wy, wz, b, c, dt, jac)
    _exp_into(xm[0, 3], xm[0, 4], xm[0, 5], E)
    _product(E, Rs[0], tmp, False)
    Rs[0, :, :] = tmp
    _exp_into(xm[1, 3], xm[1, 4], xm[1, 5], E)
    _product(E, Rs[1], tmp, False)
    _product(rot, tmp, E, False)
    Rs[1, :, :] = E
    for m in range(2):
        for i in range(12):
            acc = 0.0
            for j in range(12):
                acc += G[m, i, j] * xm[m, j]
            x[m, i] = acc
    for i in range(3):
        for j in range(3):
            F[1, 3 + i, 3 + j] = rot[i, j]
            F[1, 3 + i, 9 + j] = jac[i, j]
    FP = np.empty((12, 12))
    for m in range(2):
        _product(F[m], P[m], FP, False)
        _product(FP, F[m], Ps[m], True)
        for i in range(12):
            for j in range(12):
                Ps[m, i, j] += Q[m, i, j]


@jit
def imm_innovation(Rs, x, Ps, R_m, t_m, C, r, S_inv, d2, log_det):  # type: ignore[no-untyped-def]
    """The measurement ``(R_m, t_m)`` of covariance ``C`` against each model: residuals
    ``r`` (2, 6), ``S_inv`` (2, 6, 6), ``d2`` (2,) and ``log_det`` (2,) of ``S = P + C``.
    False when an ``S`` is singular."""
    M = np.empty((3, 3))
    S = np.empty((6, 6))
    for m in range(2):
        for i in range(3):
            r[m, i] = t_m[i] - x[m, i]
        _product(R_m, Rs[m], M, True)
        _log_into(M, r[m], 3)
        for i in range(6):
            for j in range(6):
                S[i, j] = Ps[m, i, j] + C[i, j]
                S_inv[m, i, j] = 1.0 if i == j else 0.0
        if not lu_solve(S, S_inv[m]):
            return False
        total = 0.0
        for i in range(6):
            row = 0.0
            for j in range(6):
                row += S_inv[m, i, j] * r[m, j]
            total += r[m, i] * row
        d2[m] = total
        ld = 0.0
        for i in range(6):
            ld += math.log(abs(S[i, i]))
        log_det[m] = ld
    return True


@jit
def imm_update(Rs, x, Ps, C, r, S_inv):  # type: ignore[no-untyped-def]
    """Both models updated with one measurement (its covariance ``C`` and innovation
    ``r``, ``S_inv``), in place: the Kalman gain ``K = P H^T S^-1``, the state moved by
    ``K r`` (its rotation part onto ``Rs``), and the covariance in Joseph form."""
    K = np.empty((12, 6))
    KP = np.empty((12, 12))
    KC = np.empty((12, 6))
    E = np.empty((3, 3))
    tmp = np.empty((3, 3))
    for m in range(2):
        _product(Ps[m, :, :6], S_inv[m], K, False)
        for i in range(12):
            acc = 0.0
            for k in range(6):
                acc += K[i, k] * r[m, k]
            x[m, i] += acc
        _exp_into(x[m, 3], x[m, 4], x[m, 5], E)
        x[m, 3] = x[m, 4] = x[m, 5] = 0.0
        _product(E, Rs[m], tmp, False)
        Rs[m, :, :] = tmp
        # With H = [I6 0]: A = (I - K H) P; P' = A + (K C - A H^T) K^T.
        _product(K, Ps[m, :6, :], KP, False)
        A = Ps[m] - KP
        _product(K, C, KC, False)
        B = KC - A[:, :6]
        _product(B, K, KP, True)
        for i in range(12):
            for j in range(12):
                Ps[m, i, j] = A[i, j] + KP[i, j]
        for i in range(12):
            for j in range(i + 1, 12):
                mean = (Ps[m, i, j] + Ps[m, j, i]) * 0.5
                Ps[m, i, j] = mean
                Ps[m, j, i] = mean


@jit
def imm_combine(Rs, x, Ps, mu0, mu1, d, t, R, pose_cov):  # type: ignore[no-untyped-def]
    """The combined estimate, the moment-matched mixture of the two models: the moving
    model's error state relative to the still one's into ``d`` (12,), the pose into
    ``t`` (3,) and ``R`` (3, 3), its 6x6 covariance into ``pose_cov``."""
    M = np.empty((3, 3))
    for i in range(12):
        d[i] = x[1, i] - x[0, i]
    _product(Rs[1], Rs[0], M, True)
    _log_into(M, d, 3)
    ref = 0 if mu0 >= mu1 else 1
    f = mu1 if ref == 0 else -mu0
    for i in range(3):
        t[i] = x[ref, i] + f * d[i]
    E = np.empty((3, 3))
    _exp_into(f * d[3], f * d[4], f * d[5], E)
    _product(E, Rs[ref], R, False)
    for i in range(6):
        for j in range(6):
            p0 = Ps[0, i, j]
            pose_cov[i, j] = p0 + mu1 * (Ps[1, i, j] - p0) + (mu0 * mu1) * (d[i] * d[j])
