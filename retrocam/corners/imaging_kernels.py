"""Compiled helpers of the corner refinement: reading an image, mapping points.

Images are read with bilinear interpolation at exact positions (``cv2.remap``
would round to 1/32 px and to whole grey levels); ``lut`` (256 entries, or
empty) maps uint8 values to linear light first. Lens models (``lens``, see
lens.py): 0 none (ideal pixels are image pixels), 1 Brown-Conrady (plumb_bob
and rational_polynomial, ``D`` padded to 8), 2 equidistant, each as OpenCV
has it. Homographies map a marker's cells to ideal pixels.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import jit
from .lens import LENS_EQUIDISTANT, LENS_NONE


@jit
def bilinear(img, lut, x, y):  # type: ignore[no-untyped-def]
    if not (math.isfinite(x) and math.isfinite(y)):
        return math.nan
    h, w = img.shape
    x = min(max(x, 0.0), w - 1.001)
    y = min(max(y, 0.0), h - 1.001)
    x0 = int(x)
    y0 = int(y)
    fx = x - x0
    fy = y - y0
    if lut.shape[0] > 0:
        # Only uint8 images come with a table; int() types the index for the others too.
        a = lut[int(img[y0, x0])]
        b = lut[int(img[y0, x0 + 1])]
        c = lut[int(img[y0 + 1, x0])]
        d = lut[int(img[y0 + 1, x0 + 1])]
    else:
        a = float(img[y0, x0])
        b = float(img[y0, x0 + 1])
        c = float(img[y0 + 1, x0])
        d = float(img[y0 + 1, x0 + 1])
    top = a + fx * (b - a)
    bottom = c + fx * (d - c)
    return top + fy * (bottom - top)


@jit
def bilinear_unclipped(img, lut, x, y, clip):  # type: ignore[no-untyped-def]
    """``_bilinear``, or NaN where one of the four pixels read is at or above ``clip``."""
    if not (math.isfinite(x) and math.isfinite(y)):
        return math.nan
    h, w = img.shape
    x0 = int(min(max(x, 0.0), w - 1.001))
    y0 = int(min(max(y, 0.0), h - 1.001))
    for dy in range(2):
        for dx in range(2):
            v = img[y0 + dy, x0 + dx]
            level = lut[int(v)] if lut.shape[0] > 0 else float(v)
            if level >= clip:
                return math.nan
    return bilinear(img, lut, x, y)


@jit
def to_image(u, v, K, D, lens):  # type: ignore[no-untyped-def]
    """An ideal pixel ``(u, v)`` to the image pixel the lens puts it at."""
    if lens == LENS_NONE:
        return u, v
    y = (v - K[1, 2]) / K[1, 1]
    x = (u - K[0, 2] - K[0, 1] * y) / K[0, 0]
    return from_normalised(x, y, K, D, lens)


@jit
def from_normalised(x, y, K, D, lens):  # type: ignore[no-untyped-def]
    """Undistorted normalised coordinates ``(x/z, y/z)`` to the image pixel the lens puts
    them at, as OpenCV's ``projectPoints`` does (fx, fy, cx, cy; no skew)."""
    if lens == LENS_NONE:
        return K[0, 0] * x + K[0, 2], K[1, 1] * y + K[1, 2]
    if lens == LENS_EQUIDISTANT:
        r = math.sqrt(x * x + y * y)
        if r > 1e-12:
            th = math.atan(r)
            th2 = th * th
            thd = th * (1 + th2 * (D[0] + th2 * (D[1] + th2 * (D[2] + th2 * D[3]))))
            xd = x * thd / r
            yd = y * thd / r
        else:
            xd, yd = x, y
    else:
        r2 = x * x + y * y
        radial = (1 + r2 * (D[0] + r2 * (D[1] + r2 * D[4]))) / (
            1 + r2 * (D[5] + r2 * (D[6] + r2 * D[7]))
        )
        xd = x * radial + 2 * D[2] * x * y + D[3] * (r2 + 2 * x * x)
        yd = y * radial + D[2] * (r2 + 2 * y * y) + 2 * D[3] * x * y
    # As OpenCV projects a distorted point: fx, fy, cx, cy, no skew (its undistortPoints,
    # which made the ideal pixels, ignores skew the same way).
    return K[0, 0] * xd + K[0, 2], K[1, 1] * yd + K[1, 2]


@jit
def to_ideal(px, py, K, D, lens):  # type: ignore[no-untyped-def]
    """An image pixel to the ideal pixel whose image it is (``_to_image`` inverted).

    Brown-Conrady by OpenCV's fixed-point iteration (``cv2.undistortPoints``), the
    equidistant model by Newton's method on the angle; both to 1e-12.
    """
    if lens == LENS_NONE:
        return px, py
    x, y = to_normalised(px, py, K, D, lens)
    return K[0, 0] * x + K[0, 1] * y + K[0, 2], K[1, 1] * y + K[1, 2]


@jit
def to_normalised(px, py, K, D, lens):  # type: ignore[no-untyped-def]
    """An image pixel to the undistorted normalised coordinates ``(x/z, y/z)`` of its ray,
    as ``CameraModel.normalize`` gives them: through the camera matrix alone (with its
    skew) where there is no lens, else as ``to_ideal`` inverts the lens (fx, fy, cx, cy,
    as OpenCV's ``undistortPoints`` reads the matrix). Within the image the two agree to
    1e-12; far outside it (a strong plumb_bob beyond about 1.4x its width) the
    fixed-point iteration can stop short, and beyond a fisheye's 90 degrees there is no
    ray: a caller that must know projects the result back (``solve_detection`` does)."""
    if lens == LENS_NONE:
        y = (py - K[1, 2]) / K[1, 1]
        x = (px - K[0, 2]) / K[0, 0]
        if K[0, 1] != 0.0:
            x -= K[0, 1] * y / K[0, 0]
        return x, y
    x0 = (px - K[0, 2]) / K[0, 0]
    y0 = (py - K[1, 2]) / K[1, 1]
    if lens == LENS_EQUIDISTANT:
        thd = math.sqrt(x0 * x0 + y0 * y0)
        if thd > 1e-12:
            th = thd
            for _ in range(20):
                t2 = th * th
                f = th * (1 + t2 * (D[0] + t2 * (D[1] + t2 * (D[2] + t2 * D[3])))) - thd
                df = 1 + t2 * (3 * D[0] + t2 * (5 * D[1] + t2 * (7 * D[2] + t2 * 9 * D[3])))
                step = f / df
                th -= step
                if abs(step) < 1e-12:
                    break
            scale = math.tan(th) / thd
            return x0 * scale, y0 * scale
        return x0, y0
    x, y = x0, y0
    for _ in range(50):
        r2 = x * x + y * y
        icdist = (1 + r2 * (D[5] + r2 * (D[6] + r2 * D[7]))) / (
            1 + r2 * (D[0] + r2 * (D[1] + r2 * D[4]))
        )
        dx = 2 * D[2] * x * y + D[3] * (r2 + 2 * x * x)
        dy = D[2] * (r2 + 2 * y * y) + 2 * D[3] * x * y
        nx = (x0 - dx) * icdist
        ny = (y0 - dy) * icdist
        done = abs(nx - x) < 1e-12 and abs(ny - y) < 1e-12
        x, y = nx, ny
        if done:
            break
    return x, y


@jit
def to_ideal_points(px, K, D, lens):  # type: ignore[no-untyped-def]
    """Image pixels ``(N, 2)`` to ideal pixels."""
    out = np.empty_like(px)
    for i in range(px.shape[0]):
        out[i, 0], out[i, 1] = to_ideal(px[i, 0], px[i, 1], K, D, lens)
    return out


@jit
def to_image_points(ideal, K, D, lens):  # type: ignore[no-untyped-def]
    """Ideal pixels ``(N, 2)`` to image pixels."""
    out = np.empty_like(ideal)
    for i in range(ideal.shape[0]):
        out[i, 0], out[i, 1] = to_image(ideal[i, 0], ideal[i, 1], K, D, lens)
    return out


@jit
def square_homographies(quads, n):  # type: ignore[no-untyped-def]
    """``(M, 3, 3)``: marker cells ``(u, v)`` in ``[0, n]^2`` to each quad's points."""
    out = np.zeros((quads.shape[0], 3, 3))
    for m in range(quads.shape[0]):
        square_homography(quads[m], n, out[m])
    return out


@jit
def square_homography(q, n, H):  # type: ignore[no-untyped-def]
    """``H``: cells ``(u, v)`` in ``[0, n]^2`` to the quad ``q`` (4, 2), corner 0 at the
    origin (the square-to-quadrilateral mapping in closed form)."""
    dx1, dy1 = q[1, 0] - q[2, 0], q[1, 1] - q[2, 1]
    dx2, dy2 = q[3, 0] - q[2, 0], q[3, 1] - q[2, 1]
    dx3 = q[0, 0] - q[1, 0] + q[2, 0] - q[3, 0]
    dy3 = q[0, 1] - q[1, 1] + q[2, 1] - q[3, 1]
    den = dx1 * dy2 - dx2 * dy1
    g = (dx3 * dy2 - dx2 * dy3) / den if den != 0.0 else 0.0
    h = (dx1 * dy3 - dx3 * dy1) / den if den != 0.0 else 0.0
    H[0, 0] = (q[1, 0] - q[0, 0] + g * q[1, 0]) / n
    H[0, 1] = (q[3, 0] - q[0, 0] + h * q[3, 0]) / n
    H[0, 2] = q[0, 0]
    H[1, 0] = (q[1, 1] - q[0, 1] + g * q[1, 1]) / n
    H[1, 1] = (q[3, 1] - q[0, 1] + h * q[3, 1]) / n
    H[1, 2] = q[0, 1]
    H[2, 0] = g / n
    H[2, 1] = h / n
    H[2, 2] = 1.0


@jit
def apply_homography(H, u, v):  # type: ignore[no-untyped-def]
    z = H[2, 0] * u + H[2, 1] * v + H[2, 2]
    return (H[0, 0] * u + H[0, 1] * v + H[0, 2]) / z, (H[1, 0] * u + H[1, 1] * v + H[1, 2]) / z


@jit
def quad_side(q):  # type: ignore[no-untyped-def]
    total = 0.0
    for i in range(4):
        j = (i + 1) % 4
        total += math.hypot(q[j, 0] - q[i, 0], q[j, 1] - q[i, 1])
    return 0.25 * total


@jit
def median_of(values, n):  # type: ignore[no-untyped-def]
    if n == 0:
        return 0.0
    ordered = np.sort(values[:n])
    return ordered[(n - 1) // 2]
