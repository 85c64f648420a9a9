"""The per-detection pose steps after OpenCV's detection, compiled: one call per detection.

The corners are undistorted to normalised coordinates (``to_normalised``, as
``CameraModel.normalize``; checked by projecting them back, and left to OpenCV where
they miss), and IPPE gives the square's two poses
(``ippe_square``, the method of OpenCV's ``SOLVEPNP_IPPE_SQUARE``). For each:
whether it lies in front of the camera, its reprojection error; once per
detection, the corner-noise prior from the grey patches around the four
corners; and for each solution in front, its 6x6 covariance. The numpy forms of the same steps are
``retrocam.detect.estimate_poses`` and ``retrocam.pose_covariance``
(``corner_noise``, ``pose_covariances``): the module docstrings there hold the
method, and ``tests/test_pose_kernel.py`` holds this kernel to them (and to
the stored results of ``tests/test_floor_equivalence.py``) to 1e-9.

Why compiled: a detection's numbers are 4 corners and 2 solutions, on which
each numpy call costs more than its arithmetic; in numpy these steps took
0.5-0.7 ms per detection (a pair of three markers seen in both streams: 3-4
ms, the largest share of a pair's CPU after OpenCV's detection). The same
arithmetic in one compiled loop takes tens of microseconds.

The same operations in the same order as the numpy forms where rounding could
tell (the patch statistics are exact: integer grey levels in float32); the
linear solve is an LU factorisation with partial pivoting, as LAPACK's, and
the lens's 2x2 Jacobian the same forward difference (through
``from_normalised``, OpenCV's projection).
"""

from __future__ import annotations

import math

import numpy as np

from .imaging_kernels import from_normalised, to_normalised
from .ippe_kernels import NOT_FINITE, SOLVED, ippe_square
from .jit import jit
from .lens import LENS_NONE
from .pose_layout import (
    COV_OK,
    NONFINITE,
    P_CLIPPED,
    P_CLIPPED_PX,
    P_COMMON_FLOOR,
    P_COMMON_PER_BLUR,
    P_COMMON_PER_RANDOM,
    P_EDGE_PX_ERROR,
    P_EDGE_SAMPLES,
    P_MIN_BLUR,
    P_MIN_NOISE,
    P_PRIOR_DOF,
    P_RANDOM_FLOOR,
    POSE_OK,
    UNDISTORT_FAILED,
)

_SQRT_2PI = math.sqrt(2.0 * math.pi)
#: The lens's forward-difference step (pose_covariance.pixel_jacobians).
_EPS = 1e-6
#: How far (px) undistorted corners may land from the corners when projected back:
#: inside the image they land within 1e-9 px.
_UNDISTORT_PX = 1e-6


@jit
def rodrigues(r, R):  # type: ignore[no-untyped-def]
    """``R`` (3, 3) of the rotation vector ``r``, as OpenCV's ``Rodrigues``."""
    theta = math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
    if theta < 2.220446049250313e-16:
        for i in range(3):
            for j in range(3):
                R[i, j] = 1.0 if i == j else 0.0
        return
    c = math.cos(theta)
    s = math.sin(theta)
    c1 = 1.0 - c
    x, y, z = r[0] / theta, r[1] / theta, r[2] / theta
    R[0, 0] = c + c1 * x * x
    R[0, 1] = c1 * x * y - s * z
    R[0, 2] = c1 * x * z + s * y
    R[1, 0] = c1 * x * y + s * z
    R[1, 1] = c + c1 * y * y
    R[1, 2] = c1 * y * z - s * x
    R[2, 0] = c1 * x * z - s * y
    R[2, 1] = c1 * y * z + s * x
    R[2, 2] = c + c1 * z * z


@jit
def _rank_index(count, fraction):  # type: ignore[no-untyped-def]
    return round(fraction * (count - 1))


@jit
def _level_at(counts, k):  # type: ignore[no-untyped-def]
    """The ``k``-th smallest (from 0) of the levels whose histogram is ``counts``."""
    seen = 0
    for level in range(counts.shape[0]):
        seen += counts[level]
        if seen > k:
            return np.float32(level)
    return np.float32(counts.shape[0] - 1)


@jit
def kth_smallest(a, k):  # type: ignore[no-untyped-def]
    """The ``k``-th smallest (from 0) element of ``a``, which is reordered (Hoare's
    selection: what ``np.partition(a, k)[k]`` gives, without sorting the rest)."""
    lo, hi = 0, a.shape[0] - 1
    while hi > lo:
        x, y, z = a[lo], a[(lo + hi) // 2], a[hi]
        pivot = max(min(x, y), min(max(x, y), z))  # the median of three
        i, j = lo, hi
        while i <= j:
            while a[i] < pivot:
                i += 1
            while a[j] > pivot:
                j -= 1
            if i <= j:
                a[i], a[j] = a[j], a[i]
                i += 1
                j -= 1
        if k <= j:
            hi = j
        elif k >= i:
            lo = i
        else:
            return a[k]
    return a[k]


@jit
def corner_windows(c, h, w, x0s, y0s):  # type: ignore[no-untyped-def]
    """The corner patches the corner-noise prior reads around the quad ``c`` (4, 2), as
    ``pose_covariance._side_and_radius`` and ``_windows`` place them: returns the quad's
    mean side and the patches' half-width ``r``, and puts their top-left corners into
    ``x0s``, ``y0s`` (4,) when an ``h`` x ``w`` image holds a ``2r+1`` window. Rounded half
    to even, as Python's ``round``, and clamped as floats (a corner far outside would
    overflow an integer); ``r`` is -1 when a corner or the side is not finite."""
    side = 0.0
    for k in range(4):
        if not (math.isfinite(c[k, 0]) and math.isfinite(c[k, 1])):
            return math.nan, -1
        j = (k + 1) % 4
        side += math.sqrt((c[j, 0] - c[k, 0]) ** 2 + (c[j, 1] - c[k, 1]) ** 2)
    side /= 4.0
    if not math.isfinite(side):
        return side, -1
    r = int(min(max(np.rint(side / 10.0), 3.0), 8.0))
    n = 2 * r + 1
    if h >= n and w >= n:
        for k in range(4):
            x0s[k] = int(min(max(np.rint(c[k, 0]) - r, 0.0), float(w - n)))
            y0s[k] = int(min(max(np.rint(c[k, 1]) - r, 0.0), float(h - n)))
    return side, r


@jit
def corner_noise_into(gray, c, params, steepest, widths, sigma):  # type: ignore[no-untyped-def]
    """The corner-noise prior (``pose_covariance.corner_noise``) of the quad ``c`` (4, 2),
    whose corners are finite: ``sigma`` (4,) gains each corner's random error; returns the
    common error."""
    h, w = gray.shape
    x0s = np.empty(4, dtype=np.int64)
    y0s = np.empty(4, dtype=np.int64)
    side, r = corner_windows(c, h, w, x0s, y0s)
    n = 2 * r + 1
    contrast = np.ones(4)
    blur = np.full(4, params[P_MIN_BLUR])
    noise = params[P_MIN_NOISE]
    if h >= n and w >= n:
        p = np.empty((4, n, n), dtype=np.float32)
        for k in range(4):
            for i in range(n):
                for j in range(n):
                    p[k, i, j] = gray[y0s[k] + i, x0s[k] + j]
        k05 = _rank_index(n * n, 0.05)
        k95 = _rank_index(n * n, 0.95)
        m = n - 2
        kg = _rank_index(m * m, 0.95)
        g = np.empty(m * m, dtype=np.float32)
        hp = np.empty(4 * m * m, dtype=np.float32)
        counts = np.empty(256, dtype=np.int64)
        for k in range(4):
            # The patch's levels are whole grey levels: its ranks from their histogram.
            counts[:] = 0
            for i in range(n):
                for j in range(n):
                    counts[gray[y0s[k] + i, x0s[k] + j]] += 1
            con = max(np.float64(_level_at(counts, k95) - _level_at(counts, k05)), 1.0)
            contrast[k] = con
            for i in range(m):
                for j in range(m):
                    gx = np.float32(0.5) * (p[k, i + 1, j + 2] - p[k, i + 1, j])
                    gy = np.float32(0.5) * (p[k, i + 2, j + 1] - p[k, i, j + 1])
                    # float32 hypot as numpy's (C's hypotf): the double root, rounded.
                    g[i * m + j] = np.float32(math.sqrt(np.float64(gx) * gx + np.float64(gy) * gy))
                    # Separable [1 -2 1] x [1 -2 1]: exact on integer levels.
                    d0 = p[k, i, j + 2] - np.float32(2.0) * p[k, i, j + 1] + p[k, i, j]
                    d1 = p[k, i + 1, j + 2] - np.float32(2.0) * p[k, i + 1, j + 1] + p[k, i + 1, j]
                    d2 = p[k, i + 2, j + 2] - np.float32(2.0) * p[k, i + 2, j + 1] + p[k, i + 2, j]
                    hp[(k * m + i) * m + j] = abs(d2 - np.float32(2.0) * d1 + d0)
            steep = np.float64(kth_smallest(g, kg)) / con
            blur[k] = max(np.interp(steep, steepest, widths), params[P_MIN_BLUR])
        mad = np.float64(kth_smallest(hp, _rank_index(4 * m * m, 0.5)))
        noise = max(1.4826 * mad / 6.0, params[P_MIN_NOISE])
    samples = params[P_EDGE_SAMPLES] if params[P_EDGE_SAMPLES] > 0 else 2.0 * r + 1.0
    sampling = 2.0 * params[P_EDGE_PX_ERROR] / math.sqrt(max(side, 1.0))
    clip = params[P_CLIPPED_PX] if params[P_CLIPPED] != 0 else 0.0
    gain = 2.0 * noise * _SQRT_2PI
    root = math.sqrt(samples)
    sampling2 = sampling**2
    floor2 = params[P_RANDOM_FLOOR] ** 2
    clip2 = clip**2
    for k in range(4):
        img = gain * blur[k] / (contrast[k] * root)
        sigma[k] = math.sqrt(img * img + sampling2 + floor2 + clip2)
    mean_blur = (blur[0] + blur[1] + blur[2] + blur[3]) / 4.0
    sq = (sigma[0] ** 2 + sigma[1] ** 2 + sigma[2] ** 2 + sigma[3] ** 2) / 4.0
    common = (
        params[P_COMMON_PER_BLUR] * mean_blur
        + params[P_COMMON_FLOOR]
        + params[P_COMMON_PER_RANDOM] * math.sqrt(sq)
    )
    return math.hypot(common, clip)


@jit
def clipped_near(img, c, top):  # type: ignore[no-untyped-def]
    """``pose_covariance.clipped_near`` of the quad ``c`` (4, 2) in ``img`` (8- or 16-bit):
    1 when a pixel of the four windows ``corner_noise_into`` reads reaches ``top``, 0 when
    none does (or the image is smaller than a window), -1 when a corner or the mean side
    is not finite (Python's ``round`` refuses those; the caller's numpy form says how).

    One compiled call: the numpy form's four slices and reductions cost 18 us a
    detection, most of it numpy's per-call cost on windows of a few dozen pixels."""
    h, w = img.shape
    x0s = np.empty(4, dtype=np.int64)
    y0s = np.empty(4, dtype=np.int64)
    _, r = corner_windows(c, h, w, x0s, y0s)
    if r < 0:
        return -1
    n = 2 * r + 1
    if h < n or w < n:
        return 0
    for k in range(4):
        for i in range(n):
            for j in range(n):
                if img[y0s[k] + i, x0s[k] + j] >= top:
                    return 1
    return 0


@jit
def pixel_jacobian_into(R, t, obj, K, D, lens, J):  # type: ignore[no-untyped-def]
    """``J`` (8, 6): the corner pixels' Jacobian w.r.t. ``(dt, dtheta)``
    (``pose_covariance.pixel_jacobians``)."""
    for c in range(4):
        a0 = R[0, 0] * obj[c, 0] + R[0, 1] * obj[c, 1] + R[0, 2] * obj[c, 2]
        a1 = R[1, 0] * obj[c, 0] + R[1, 1] * obj[c, 1] + R[1, 2] * obj[c, 2]
        a2 = R[2, 0] * obj[c, 0] + R[2, 1] * obj[c, 1] + R[2, 2] * obj[c, 2]
        z = a2 + t[2]
        iz = 1.0 / z
        xz = (a0 + t[0]) / z
        yz = (a1 + t[1]) / z
        if lens == LENS_NONE:
            l00, l01, l10, l11 = K[0, 0], K[0, 1], K[1, 0], K[1, 1]
        else:
            u0, v0 = from_normalised(xz, yz, K, D, lens)
            u1, v1 = from_normalised(xz + _EPS, yz, K, D, lens)
            u2, v2 = from_normalised(xz, yz + _EPS, K, D, lens)
            l00, l10 = (u1 - u0) / _EPS, (v1 - v0) / _EPS
            l01, l11 = (u2 - u0) / _EPS, (v2 - v0) / _EPS
        for i in range(2):
            li0, li1 = (l00, l01) if i == 0 else (l10, l11)
            b0 = li0 * iz
            b1 = li1 * iz
            b2 = -(li0 * xz + li1 * yz) * iz
            row = 2 * c + i
            J[row, 0] = b0
            J[row, 1] = b1
            J[row, 2] = b2
            J[row, 3] = a1 * b2 - a2 * b1
            J[row, 4] = a2 * b0 - a0 * b2
            J[row, 5] = a0 * b1 - a1 * b0


@jit
def lu_solve(A, B):  # type: ignore[no-untyped-def]
    """``A^-1 B`` in place in ``B`` (A square, factorised in place, partial pivoting as
    LAPACK's ``gesv``); False when a pivot is exactly zero (numpy's LinAlgError)."""
    n = A.shape[0]
    for k in range(n):
        piv = k
        best = abs(A[k, k])
        for i in range(k + 1, n):
            if abs(A[i, k]) > best:
                best = abs(A[i, k])
                piv = i
        if best == 0.0:
            return False
        if piv != k:
            for j in range(n):
                A[k, j], A[piv, j] = A[piv, j], A[k, j]
            for j in range(B.shape[1]):
                B[k, j], B[piv, j] = B[piv, j], B[k, j]
        inv = 1.0 / A[k, k]
        for i in range(k + 1, n):
            f = A[i, k] * inv
            A[i, k] = f
            for j in range(k + 1, n):
                A[i, j] -= f * A[k, j]
            for j in range(B.shape[1]):
                B[i, j] -= f * B[k, j]
    for j in range(B.shape[1]):
        for i in range(n - 1, -1, -1):
            acc = B[i, j]
            for m in range(i + 1, n):
                acc -= A[i, m] * B[m, j]
            B[i, j] = acc / A[i, i]
    return True


@jit
def solve_detection(  # type: ignore[no-untyped-def]
    gray, corners, obj, K, D, lens, params, steepest, widths, norm, given, R_out, tvecs, reproj, cov
):
    """One detection's two IPPE solutions: ``R_out`` (2, 3, 3), ``tvecs`` (2, 3),
    ``reproj`` (2,), ``cov`` (2, 6, 6) filled; returns the flags (``POSE_OK``, ``COV_OK``
    per solution ``s``, shifted by ``2 s``; ``NONFINITE``: a corner or IPPE's translation
    is NaN or infinite; ``UNDISTORT_FAILED``). No flag: IPPE found no solution. A
    solution behind the camera or with a non-finite error has no pose.

    ``norm`` (4, 2): the corners undistorted to normalised coordinates; with ``given`` 0
    they are computed here (``to_normalised``) and checked by projecting them back
    through the lens. Where that misses a corner by more than ``_UNDISTORT_PX`` (far
    outside the image a fixed-point iteration need not converge, and beyond a fisheye's
    90 degrees there is no ray) nothing is solved and ``UNDISTORT_FAILED`` is returned:
    the caller undistorts them as OpenCV does and calls again with ``given`` 1."""
    n = 2
    flags = 0
    for c in range(4):
        if not (math.isfinite(corners[c, 0]) and math.isfinite(corners[c, 1])):
            return NONFINITE
    if given == 0:
        for c in range(4):
            u, v = corners[c, 0], corners[c, 1]
            x, y = to_normalised(u, v, K, D, lens)
            norm[c, 0], norm[c, 1] = x, y
            if lens != LENS_NONE:
                pu, pv = from_normalised(x, y, K, D, lens)
                if not (abs(pu - u) <= _UNDISTORT_PX and abs(pv - v) <= _UNDISTORT_PX):
                    return UNDISTORT_FAILED
    status = ippe_square(obj, norm, R_out, tvecs)
    if status == NOT_FINITE:
        return NONFINITE
    if status != SOLVED:
        return flags
    for s in range(n):
        for i in range(3):
            if not math.isfinite(tvecs[s, i]):
                return NONFINITE
    for s in range(n):
        R = R_out[s]
        t = tvecs[s]
        if not t[2] > 0.0:
            continue
        err = 0.0
        for c in range(4):
            x = R[0, 0] * obj[c, 0] + R[0, 1] * obj[c, 1] + R[0, 2] * obj[c, 2] + t[0]
            y = R[1, 0] * obj[c, 0] + R[1, 1] * obj[c, 1] + R[1, 2] * obj[c, 2] + t[1]
            z = R[2, 0] * obj[c, 0] + R[2, 1] * obj[c, 1] + R[2, 2] * obj[c, 2] + t[2]
            u, v = from_normalised(x / z, y / z, K, D, lens)
            err += (u - corners[c, 0]) ** 2 + (v - corners[c, 1]) ** 2
        e = math.sqrt(err / 4.0)
        if math.isfinite(e):
            reproj[s] = e
            flags |= POSE_OK << (2 * s)
    if flags == 0:
        return flags
    sigma = np.empty(4)
    common_px = corner_noise_into(gray, corners, params, steepest, widths, sigma)
    prior = (sigma[0] ** 2 + sigma[1] ** 2 + sigma[2] ** 2 + sigma[3] ** 2) / 4.0
    if not prior > 0.0:
        return flags
    cx = (corners[0, 0] + corners[1, 0] + corners[2, 0] + corners[3, 0]) / 4.0
    cy = (corners[0, 1] + corners[1, 1] + corners[2, 1] + corners[3, 1]) / 4.0
    out = np.empty(8)
    for c in range(4):
        dx, dy = corners[c, 0] - cx, corners[c, 1] - cy
        length = math.sqrt(dx * dx + dy * dy)
        if length == 0.0:  # a corner on the centre: no quad, no in/out direction
            return flags
        out[2 * c] = dx / length
        out[2 * c + 1] = dy / length
    J = np.empty((8, 6))
    A = np.empty((6, 6))
    P = np.empty((6, 8))
    V = np.empty(6)
    for s in range(n):
        if not flags & (POSE_OK << (2 * s)):
            continue
        pixel_jacobian_into(R_out[s], tvecs[s], obj, K, D, lens, J)
        for a in range(6):
            for b in range(6):
                acc = 0.0
                for j in range(8):
                    acc += J[j, a] * J[j, b]
                A[a, b] = acc
            for j in range(8):
                P[a, j] = J[j, a]
        if not lu_solve(A, P):
            continue
        scale = (prior + 4.0 * reproj[s] ** 2 / params[P_PRIOR_DOF]) / prior
        common2 = scale * common_px**2
        C = cov[s]
        for a in range(6):
            acc = 0.0
            for j in range(8):
                acc += P[a, j] * out[j]
            V[a] = acc
        for a in range(6):
            for b in range(6):
                acc = 0.0
                for j in range(8):
                    acc += P[a, j] * (sigma[j // 2] ** 2 * scale) * P[b, j]
                C[a, b] = acc + common2 * (V[a] * V[b])
        finite = True
        for a in range(6):
            for b in range(a, 6):
                m = 0.5 * (C[a, b] + C[b, a])
                C[a, b] = m
                C[b, a] = m
                finite = finite and math.isfinite(m)
        if finite:
            flags |= COV_OK << (2 * s)
    return flags
