"""How far the imaging chain moves a marker's edges towards black, measured on its own bit grid.

The halfway crossing that ``refine_edges`` reads an edge at does not move under
a symmetric blur in linear light. Real imaging chains do more than blur: tone
curves that are no pure power law, sharpening applied to the encoded values,
flare, toner that spreads or recedes. On the three real photos
(tests/data/charuco_real) every black region comes out smaller than it is: the
edges of the chessboard's squares sit 0.11 px towards black, the markers'
outer edges 0.12 px and the boundaries between their bits 0.10 px (against the
reference the chessboard's saddle points give). Such an effect moves every
boundary between black and white by about the same distance towards one side,
and the marker's own bits show how far: they lie on a grid of whole modules.

The model, along a line across the marker in module units (the marker spans
``[0, n]``, border included): black shrinks by ``d`` on every side. The fitted
outer edges sit at ``d`` and ``n - d``, and the grid they span is
``x' = (x - d) n / (n - 2 d)``. A boundary at ``k`` with black on its low side
(``s = +1``) sits at ``k - d``, with black on its high side (``s = -1``) at
``k + d``; in the grid, to first order,

    x'_k - k = d (2 k / n - 1 - s)

Least squares over the boundaries of every marker in the image gives ``d``, in
pixels (the chain's effect does not depend on a marker's size); ``refine_edges``
moves each edge outwards by it.

Which boundaries count: those between interior bits and between the border and
a bit two or more modules in (``2 <= k <= n - 2``), on lines through the middle
of the interior rows and columns. The boundary between the border and the
first bit is left out: it is where a print most often differs from the design
(on the photos' raster-printed board it sits 0.28 px towards black where every
other boundary sits 0.10-0.12 px, a border module printed narrower), and the
outer corners and the other boundaries fix ``d`` without it. Boundaries whose
white side saturates (blooming IR) say nothing and are skipped.

On renders, whose blur is symmetric in linear light, ``d`` comes out within
+-0.04 px of zero per marker.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from .geometry import FloatArray
from .image_sampling import LensMapping, full_scale, sample

#: Fewest boundaries, over all markers of an image, for a measurement.
MIN_BOUNDARIES = 8
#: The largest shift believed, in modules; beyond it the bits are not what they seem.
MAX_SHIFT_MODULES = 0.2
#: Where a boundary is searched, in modules either side of the grid position.
_PROFILE_T = np.linspace(-0.4, 0.4, 17)
#: Where the two cells' levels are read, in modules from the boundary.
_LEVEL_T = np.array([-0.6, -0.5, -0.4, 0.4, 0.5, 0.6])
#: Edge i runs from corner i to corner i + 1.
_NEXT = np.array([1, 2, 3, 0])


def measure_black_shrink_px(
    img: NDArray[Any],
    lut: FloatArray | None,
    ideal_quads: FloatArray,
    bits: NDArray[np.bool_],
    mapping: LensMapping,
) -> float:
    """How far black regions shrink on every side, px (negative: they grow); 0 without evidence.

    Args:
        img: the image ``refine_edges`` read (grey, linear after ``lut``).
        lut: uint8 to linear light, or None.
        ideal_quads: ``(M, 4, 2)`` fitted corners in ideal pixels.
        bits: ``(M, n, n)`` each marker's cells, border included, True where
            white, in the marker's own orientation (corner 0 at cell (0, 0)).
        mapping: the stream's lens mapping.
    """
    n = bits.shape[1]
    if len(bits) == 0 or n < 5:
        return 0.0
    found = [_boundaries(b.tobytes(), n) for b in bits]
    m = np.concatenate([np.full(len(f[0]), i, dtype=np.intp) for i, f in enumerate(found)])
    if len(m) < MIN_BOUNDARIES:
        return 0.0
    k = np.concatenate([f[0] for f in found])
    s = np.concatenate([f[1] for f in found])
    uv1 = np.concatenate([f[2] for f in found])  # (T, S + 6, 3), homogeneous
    H = np.stack([_homography(q, n) for q in ideal_quads])  # (M, 3, 3)
    pts = np.matmul(uv1, np.transpose(H, (0, 2, 1))[m])
    ideal = pts[..., :2] / pts[..., 2:]
    values = sample(img, lut, mapping.to_image(ideal.reshape(-1, 2)).reshape(ideal.shape))
    profile, levels = values[:, : len(_PROFILE_T)], values[:, len(_PROFILE_T) :]
    low, high = levels[:, :3].mean(axis=1), levels[:, 3:].mean(axis=1)
    black, white = np.where(s > 0, low, high), np.where(s > 0, high, low)
    ok = (white - black) > 0.15 * np.maximum(np.abs(white), np.abs(black))
    ok &= white < 0.99 * full_scale(img, lut)
    # Rising from black to white along the profile, whichever side black is on.
    d = (profile - 0.5 * (low + high)[:, None]) * s[:, None]
    lo, hi = d[:, :-1], d[:, 1:]
    crosses = (lo <= 0) & (hi > 0)
    frac = np.where(crosses, -lo / np.where(crosses, hi - lo, 1.0), 0.0)
    pos = _PROFILE_T[:-1] + frac * (_PROFILE_T[1] - _PROFILE_T[0])
    dist = np.where(crosses, np.abs(pos), np.inf)
    rows = np.arange(len(m))
    j = np.argmin(dist, axis=1)
    ok &= np.isfinite(dist[rows, j])
    if np.count_nonzero(ok) < MIN_BOUNDARIES:
        return 0.0
    sides = np.linalg.norm(ideal_quads - ideal_quads[:, _NEXT], axis=2)
    module_px = sides.mean(axis=1) / n
    resid = pos[rows, j][ok] * module_px[m][ok]  # px
    g = (2.0 * k / n - 1.0 - s)[ok]
    shrink = _slope(resid, g)
    # One trimmed refit: a boundary read off a neighbouring edge, or a dirty bit, stays out.
    err = np.abs(resid - g * shrink)
    keep = err <= max(3.0 * 1.4826 * _median(err), 0.05)
    if np.count_nonzero(keep) >= MIN_BOUNDARIES:
        shrink = _slope(resid[keep], g[keep])
    limit = MAX_SHIFT_MODULES * float(module_px.min())
    return min(max(shrink, -limit), limit)


def _median(x: FloatArray) -> float:
    half = len(x) // 2
    return float(np.partition(x, half)[half])


def _slope(y: FloatArray, g: FloatArray) -> float:
    return float(np.sum(y * g) / max(float(np.sum(g * g)), 1e-12))


@lru_cache(maxsize=1024)
def _boundaries(cells: bytes, n: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    """One marker's boundaries: grid position ``k``, side ``s`` and sample points ``(T, S + 6, 3)``.

    ``cells`` is the marker's ``(n, n)`` bool cells as bytes (cached per pattern: a
    dictionary has few). Points are homogeneous marker cells ``(u, v, 1)``.
    """
    bits = np.frombuffer(cells, dtype=np.bool_).reshape(n, n)
    # Along rows (axis 0: boundary between columns k - 1 and k) and along columns (axis 1),
    # on the interior rows 1 .. n - 2, for k = 2 .. n - 2.
    rows = slice(1, n - 1)
    left = np.stack([bits[rows, 1 : n - 2], bits[1 : n - 2, rows].T])
    right = np.stack([bits[rows, 2 : n - 1], bits[2 : n - 1, rows].T])
    axis, ri, ki = np.nonzero(left != right)
    k = (ki + 2).astype(np.float64)
    s = np.where(left[axis, ri, ki], -1.0, 1.0)  # +1: black on the low side
    t = np.concatenate([_PROFILE_T, _LEVEL_T])
    along = k[:, None] + t[None, :]
    across = np.broadcast_to((ri + 1.5)[:, None], along.shape)
    by_row = (axis == 0)[:, None]
    uv1 = np.stack([np.where(by_row, along, across), np.where(by_row, across, along)], axis=-1)
    uv1 = np.concatenate([uv1, np.ones((*along.shape, 1))], axis=-1)
    for a in (k, s, uv1):
        a.flags.writeable = False
    return k, s, uv1


def _homography(quad: FloatArray, n: int) -> FloatArray:
    """Marker cells ``(u, v)`` in ``[0, n]^2`` to ideal pixels, corner 0 at the origin."""
    square = np.array([[0, 0], [n, 0], [n, n], [0, n]], dtype=np.float32)
    return np.asarray(cv2.getPerspectiveTransform(square, quad.astype(np.float32)), np.float64)
