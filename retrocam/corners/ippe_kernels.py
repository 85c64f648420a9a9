"""IPPE for a square marker, compiled: the two poses of its four corners.

Collins and Bartoli's infinitesimal plane-based pose estimation, as OpenCV's
``SOLVEPNP_IPPE_SQUARE`` computes it (its ``IPPE::PoseSolver::solveSquare``):
the homography of the square in closed form, its Jacobian at the centre, the
two rotations that Jacobian allows, and each one's least-squares translation.
The arithmetic is OpenCV's, in its order; the rotations are handed on as
matrices (see ``ippe_square``). Called from ``pose_kernels.solve_detection``;
``tests/test_pose_kernel.py`` holds it to OpenCV's poses and to the truth.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import jit

#: ``ippe_square``'s outcomes.
SOLVED = 0
#: Where OpenCV's solver raises and ``solvePnPGeneric`` gives no solution.
NO_SOLUTION = 1
#: Where OpenCV's carries a NaN or an infinity into the translation (its callers then
#: refuse the pose).
NOT_FINITE = 2

#: OpenCV's IPPE refuses a rotation whose scale is below float32's epsilon.
_FLOAT_EPS = 1.1920928955078125e-07


@jit
def _rotate_to_z(ax, ay, az, Ra):  # type: ignore[no-untyped-def]
    """``Ra`` (3, 3): a rotation taking the direction ``(ax, ay, az)`` to the z axis."""
    nrm = math.sqrt(ax * ax + ay * ay + az * az)
    ax = ax / nrm
    ay = ay / nrm
    az = az / nrm
    c = az
    if abs(1.0 + c) < _FLOAT_EPS:
        for i in range(3):
            for j in range(3):
                Ra[i, j] = 0.0
        Ra[0, 0] = 1.0
        Ra[1, 1] = 1.0
        Ra[2, 2] = -1.0
        return
    d = 1.0 / (1.0 + c)
    ax2 = ax * ax
    ay2 = ay * ay
    axay = ax * ay
    Ra[0, 0] = -ax2 * d + 1.0
    Ra[0, 1] = -axay * d
    Ra[0, 2] = -ax
    Ra[1, 0] = -axay * d
    Ra[1, 1] = -ay2 * d + 1.0
    Ra[1, 2] = -ay
    Ra[2, 0] = ax
    Ra[2, 1] = ay
    Ra[2, 2] = 1.0 - (ax2 + ay2) * d


@jit
def _translation(obj, p, R, t):  # type: ignore[no-untyped-def]
    """``t`` (3,): the least-squares translation of the plane's points ``obj`` (x, y of
    (4, 3)) seen at the normalised points ``p`` (4, 2) under the rotation ``R``, from the
    normal equations' 3x3 system in closed form; False where that system is singular."""
    ata00 = 4.0
    ata02 = 0.0
    ata11 = 4.0
    ata12 = 0.0
    ata20 = 0.0
    ata21 = 0.0
    ata22 = 0.0
    atb0 = 0.0
    atb1 = 0.0
    atb2 = 0.0
    for i in range(4):
        ox, oy = obj[i, 0], obj[i, 1]
        rx = R[0, 0] * ox + R[0, 1] * oy
        ry = R[1, 0] * ox + R[1, 1] * oy
        rz = R[2, 0] * ox + R[2, 1] * oy
        a2 = -p[i, 0]
        b2 = -p[i, 1]
        ata02 = ata02 + a2
        ata12 = ata12 + b2
        ata20 = ata20 + a2
        ata21 = ata21 + b2
        ata22 = ata22 + a2 * a2 + b2 * b2
        bx = -a2 * rz - rx
        by = -b2 * rz - ry
        atb0 = atb0 + bx
        atb1 = atb1 + by
        atb2 = atb2 + a2 * bx + b2 * by
    det = ata00 * ata11 * ata22 - ata00 * ata12 * ata21 - ata02 * ata11 * ata20
    if det == 0.0:  # every point on one ray: OpenCV divides by it and gives no number
        return False
    inv = 1.0 / det
    s00 = ata11 * ata22 - ata12 * ata21
    s01 = ata02 * ata21
    s02 = -ata02 * ata11
    s10 = ata12 * ata20
    s11 = ata00 * ata22 - ata02 * ata20
    s12 = -ata00 * ata12
    s20 = -ata11 * ata20
    s21 = -ata00 * ata21
    s22 = ata00 * ata11
    t[0] = inv * (s00 * atb0 + s01 * atb1 + s02 * atb2)
    t[1] = inv * (s10 * atb0 + s11 * atb1 + s12 * atb2)
    t[2] = inv * (s20 * atb0 + s21 * atb1 + s22 * atb2)
    return True


@jit
def ippe_square(obj, p, R_out, t_out):  # type: ignore[no-untyped-def]
    """The two poses of a square marker (Collins and Bartoli's IPPE, as OpenCV's
    ``SOLVEPNP_IPPE_SQUARE`` computes them): ``R_out`` (2, 3, 3) and ``t_out`` (2, 3).

    ``obj`` (4, 3): the square's corners on z = 0, in ``marker_object_points``' order
    (``(-s, s), (s, s), (s, -s), (-s, -s)`` for a half side ``s``); ``p`` (4, 2): where
    they are seen, in undistorted normalised coordinates. The homography of the square is
    OpenCV's closed form; its Jacobian at the centre gives the two rotations, and each
    its translation by least squares. Returns ``SOLVED``; ``NO_SOLUTION`` where OpenCV's
    raises and ``solvePnPGeneric`` gives no solution (a degenerate quad: the homography's
    determinant, or the rotations' scale, vanishes); ``NOT_FINITE`` where OpenCV's
    arithmetic would carry a NaN or an infinity into the translation (corners so large
    that the determinant overflows, or a division by an exact zero).

    One departure: ``1 - r00**2 - r10**2`` (and its twin), which cannot be negative as
    ``r`` is scaled by its largest singular value, is taken as 0 where rounding makes it
    a little negative. OpenCV takes its square root, a NaN, and refuses a face-on marker
    centred on the principal point's column or row; here it has its pose.

    The rotations are handed on as matrices. OpenCV returns them as rotation vectors
    (its ``rot2vec``, an ``acos`` of the trace), which near a half turn (a marker seen
    face on) lose up to 1.6e-5 of a matrix entry on noise-free corners; these are 1e-13
    off the truth (docs/performance-and-accuracy.md; tests/test_pose_kernel.py holds
    them to 1e-11 through the camera model).
    """
    dx = obj[1, 0] - obj[0, 0]
    dy = obj[1, 1] - obj[0, 1]
    half = math.sqrt(dx * dx + dy * dy) / 2.0
    p1x, p1y = -p[0, 0], -p[0, 1]
    p2x, p2y = -p[1, 0], -p[1, 1]
    p3x, p3y = -p[2, 0], -p[2, 1]
    p4x, p4y = -p[3, 0], -p[3, 1]
    det = half * (
        p1x * p2y
        - p2x * p1y
        - p1x * p4y
        + p2x * p3y
        - p3x * p2y
        + p4x * p1y
        + p3x * p4y
        - p4x * p3y
    )
    if not math.isfinite(det):
        return NOT_FINITE
    if abs(det) < 1e-9:
        return NO_SOLUTION
    k = -1.0 / det
    h00 = k * (
        p1x * p3x * p2y
        - p2x * p3x * p1y
        - p1x * p4x * p2y
        + p2x * p4x * p1y
        - p1x * p3x * p4y
        + p1x * p4x * p3y
        + p2x * p3x * p4y
        - p2x * p4x * p3y
    )
    h01 = k * (
        p1x * p2x * p3y
        - p1x * p3x * p2y
        - p1x * p2x * p4y
        + p2x * p4x * p1y
        + p1x * p3x * p4y
        - p3x * p4x * p1y
        - p2x * p4x * p3y
        + p3x * p4x * p2y
    )
    h02 = (
        k
        * half
        * (
            p1x * p2x * p3y
            - p2x * p3x * p1y
            - p1x * p2x * p4y
            + p1x * p4x * p2y
            - p1x * p4x * p3y
            + p3x * p4x * p1y
            + p2x * p3x * p4y
            - p3x * p4x * p2y
        )
    )
    h10 = k * (
        p1x * p2y * p3y
        - p2x * p1y * p3y
        - p1x * p2y * p4y
        + p2x * p1y * p4y
        - p3x * p1y * p4y
        + p4x * p1y * p3y
        + p3x * p2y * p4y
        - p4x * p2y * p3y
    )
    h11 = k * (
        p2x * p1y * p3y
        - p3x * p1y * p2y
        - p1x * p2y * p4y
        + p4x * p1y * p2y
        + p1x * p3y * p4y
        - p4x * p1y * p3y
        - p2x * p3y * p4y
        + p3x * p2y * p4y
    )
    h12 = (
        k
        * half
        * (
            p1x * p2y * p3y
            - p3x * p1y * p2y
            - p2x * p1y * p4y
            + p4x * p1y * p2y
            - p1x * p3y * p4y
            + p3x * p1y * p4y
            + p2x * p3y * p4y
            - p4x * p2y * p3y
        )
    )
    h20 = -k * (
        p1x * p3y
        - p3x * p1y
        - p1x * p4y
        - p2x * p3y
        + p3x * p2y
        + p4x * p1y
        + p2x * p4y
        - p4x * p2y
    )
    h21 = k * (
        p1x * p2y
        - p2x * p1y
        - p1x * p3y
        + p3x * p1y
        + p2x * p4y
        - p4x * p2y
        - p3x * p4y
        + p4x * p3y
    )
    # The homography's Jacobian at the square's centre, and where the centre is seen.
    j00 = h00 - h20 * h02
    j01 = h01 - h21 * h02
    j10 = h10 - h20 * h12
    j11 = h11 - h21 * h12
    v0 = h02
    v1 = h12
    # The rotations: the ray to the centre turned onto the z axis (Rv, the transpose
    # of the rotation taking it there), then the 2x2 part's largest singular value.
    Ra = np.empty((3, 3))
    _rotate_to_z(v0, v1, 1.0, Ra)
    rv00, rv01, rv02 = Ra[0, 0], Ra[1, 0], Ra[2, 0]
    rv10, rv11, rv12 = Ra[0, 1], Ra[1, 1], Ra[2, 1]
    rv20, rv21, rv22 = Ra[0, 2], Ra[1, 2], Ra[2, 2]
    b00 = rv00 - v0 * rv20
    b01 = rv01 - v0 * rv21
    b10 = rv10 - v1 * rv20
    b11 = rv11 - v1 * rv21
    b_det = b00 * b11 - b01 * b10
    if not (math.isfinite(b_det) and b_det != 0.0):
        return NOT_FINITE
    dtinv = 1.0 / b_det
    binv00 = dtinv * b11
    binv01 = -dtinv * b01
    binv10 = -dtinv * b10
    binv11 = dtinv * b00
    a00 = binv00 * j00 + binv01 * j10
    a01 = binv00 * j01 + binv01 * j11
    a10 = binv10 * j00 + binv11 * j10
    a11 = binv10 * j01 + binv11 * j11
    ata00 = a00 * a00 + a01 * a01
    ata01 = a00 * a10 + a01 * a11
    ata11 = a10 * a10 + a11 * a11
    gamma2 = 0.5 * (
        ata00 + ata11 + math.sqrt((ata00 - ata11) * (ata00 - ata11) + 4.0 * ata01 * ata01)
    )
    if not math.isfinite(gamma2):
        return NOT_FINITE
    if gamma2 < 0.0:
        return NO_SOLUTION
    gamma = math.sqrt(gamma2)
    if abs(gamma) < _FLOAT_EPS:
        return NO_SOLUTION
    r00 = a00 / gamma
    r01 = a01 / gamma
    r10 = a10 / gamma
    r11 = a11 / gamma
    # Not below 0 but by rounding (see the docstring).
    b0 = math.sqrt(max(-r00 * r00 - r10 * r10 + 1.0, 0.0))
    b1 = math.sqrt(max(-r01 * r01 - r11 * r11 + 1.0, 0.0))
    if -r00 * r01 - r10 * r11 < 0.0:
        b1 = -b1
    c0 = b1 * r10 - b0 * r11
    c1 = b0 * r01 - b1 * r00
    c2 = r00 * r11 - r01 * r10
    rows = ((rv00, rv01, rv02), (rv10, rv11, rv12), (rv20, rv21, rv22))
    for i in range(3):
        x, y, z = rows[i]
        R_out[0, i, 0] = r00 * x + r10 * y + b0 * z
        R_out[0, i, 1] = r01 * x + r11 * y + b1 * z
        R_out[0, i, 2] = c0 * x + c1 * y + c2 * z
        R_out[1, i, 0] = r00 * x + r10 * y + (-b0) * z
        R_out[1, i, 1] = r01 * x + r11 * y + (-b1) * z
        R_out[1, i, 2] = (-c0) * x + (-c1) * y + c2 * z
    if not (_translation(obj, p, R_out[0], t_out[0]) and _translation(obj, p, R_out[1], t_out[1])):
        return NOT_FINITE
    return SOLVED
