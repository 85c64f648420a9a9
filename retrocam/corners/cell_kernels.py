"""A tracked marker's cells read and checked, compiled: ``search/track.read_cells``
and ``verified``.

Tracking in place confirms a marker by the grey level of each of its cells at
the refined corners. Through OpenCV that was four calls (the homography, the
sample points, a bilinear remap and the means), 57 us a marker on one thread,
and each call gives up Python's interpreter lock and must take it back, which
costs more the busier the pipeline's other threads are (a lone
``getPerspectiveTransform`` took 5.5 us, and 100-170 us of CPU with one or two
threads busy in Python beside it). Here it is one call, 13 us a marker, which
keeps the lock in the module built ahead of time (numba's own compilation, the
fallback without a build, lets it go as every kernel of this package does).

The arithmetic is plain double precision:

- the square ``(0, 0)``, ``(n, 0)``, ``(n, n)``, ``(0, n)`` of an ``n``-module
  marker maps to the quad by the homography of the unit square to a
  quadrilateral in closed form (Heckbert's), which is exact where OpenCV's
  8x8 solve is exact to rounding;
- each cell is sampled at nine points, ``(-0.25, 0, 0.25)`` of a module from its
  centre along each axis, bilinearly between the four pixels around each
  point. OpenCV's ``remap`` places a point to 1/32 of a pixel and rounds each
  sample to a whole grey level, so the two differ by up to half a level in a
  flat cell and by a few levels where a point falls on an edge; the means
  here are the closer to the image;
- a cell's value is the mean of its nine samples.

``False`` (nothing read) when a sample point falls outside the pixel centres
``0 .. w - 1``, ``0 .. h - 1`` or the quad is degenerate (its homography has
no inverse, or maps a sample point to infinity).

``cells_match`` is the check of the means against the marker's cells: 6 us a
marker, where numpy's two masked means and comparison took 26 us.
"""

from __future__ import annotations

import math

from .jit import jit

#: Where a cell is read, in modules from its centre along each axis (3 x 3 points).
_OFFSET = 0.25


@jit
def cell_means(gray, quad, modules, out):  # type: ignore[no-untyped-def]
    """``out[r, c]`` (``modules`` x ``modules``): the mean grey level of cell ``(r, c)`` of
    the marker at ``quad`` (4 x 2, corners in the marker's order, row 0 along corners
    0-1); True when every sample point lies on the image."""
    h, w = gray.shape
    x0, y0 = quad[0, 0], quad[0, 1]
    x1, y1 = quad[1, 0], quad[1, 1]
    x2, y2 = quad[2, 0], quad[2, 1]
    x3, y3 = quad[3, 0], quad[3, 1]
    sx = x0 - x1 + x2 - x3
    sy = y0 - y1 + y2 - y3
    dx1, dx2 = x1 - x2, x3 - x2
    dy1, dy2 = y1 - y2, y3 - y2
    den = dx1 * dy2 - dx2 * dy1
    if den == 0.0 or not math.isfinite(den):
        return False
    g = (sx * dy2 - dx2 * sy) / den
    k = (dx1 * sy - sx * dy1) / den
    a, b, c = x1 - x0 + g * x1, x3 - x0 + k * x3, x0
    d, e, f = y1 - y0 + g * y1, y3 - y0 + k * y3, y0
    n = float(modules)
    top_x, top_y = w - 1.0, h - 1.0
    for r in range(modules):
        for col in range(modules):
            total = 0.0
            for i in range(3):
                v = (r + 0.5 + (i - 1) * _OFFSET) / n
                for j in range(3):
                    u = (col + 0.5 + (j - 1) * _OFFSET) / n
                    z = g * u + k * v + 1.0
                    if z == 0.0:
                        return False
                    px = (a * u + b * v + c) / z
                    py = (d * u + e * v + f) / z
                    if not (px >= 0.0 and py >= 0.0 and px <= top_x and py <= top_y):
                        return False  # also NaN
                    ix, iy = int(px), int(py)
                    fx, fy = px - ix, py - iy
                    jx, jy = min(ix + 1, w - 1), min(iy + 1, h - 1)
                    upper = (1.0 - fx) * gray[iy, ix] + fx * gray[iy, jx]
                    lower = (1.0 - fx) * gray[jy, ix] + fx * gray[jy, jx]
                    total += (1.0 - fy) * upper + fy * lower
            out[r, col] = total / 9.0
    return True


@jit
def cells_match(cells, expected, min_contrast):  # type: ignore[no-untyped-def]
    """Whether ``cells`` (the means) read as ``expected`` (True: white): the white cells'
    mean at least ``min_contrast`` above the black cells', and every cell on its side of
    the midpoint between the two means; False when ``expected`` is all one colour.

    The means are summed in order (numpy's ``mean`` sums in blocks of eight), so they can
    differ from numpy's in the last bit; only a cell within that of the midpoint, or a
    contrast of exactly ``min_contrast``, could read otherwise."""
    rows, cols = cells.shape
    white = black = 0.0
    n_white = n_black = 0
    for r in range(rows):
        for c in range(cols):
            if expected[r, c]:
                white += cells[r, c]
                n_white += 1
            else:
                black += cells[r, c]
                n_black += 1
    if n_white == 0 or n_black == 0:
        return False
    white /= n_white
    black /= n_black
    if not white - black >= min_contrast:  # also NaN
        return False
    mid = 0.5 * (white + black)
    for r in range(rows):
        for c in range(cols):
            if (cells[r, c] > mid) != expected[r, c]:
                return False
    return True
