"""Marker corners from the four edges of the black square, without the inward bias of a blurred image.

Why: a lens blurs the step from the black border to the white margin, and
OpenCV's refinements place corners where that blur pulls them, which is
inwards: on real photos SUBPIX markers measure 2.5-2.8% small, so distances
read that much long. An edge position taken where the intensity crosses
halfway between the black level just inside the edge and the white level just
outside it does not move under a symmetric blur, whatever its width.

How (``refine_edges``), for every marker at once, starting from OpenCV's corners:

1. Work in undistorted pixels (the camera matrix applied to normalised
   coordinates), where the edges are straight; every sample point is mapped
   back through the camera model to read the image (bilinear, by hand).
2. Along each edge, skipping the ends near the corners, lay profiles across
   it. Each profile measures its black level in the middle of the border
   module and its white level in the middle of the margin module outside (not
   inside the marker, whose white bits may bloom), then finds the crossing of
   the halfway level nearest the current edge, to a fraction of a sample.
   Module sizes across an edge come from its neighbouring edges (a steep tilt
   foreshortens one direction only). Levels are compared in linear light
   (``gamma``); where the margin saturates, its true level is unknown, and the
   steepest point of the profile stands in for the crossing.
3. Fit a line to the crossings of each edge (total least squares), drop
   crossings further than 3 robust sigmas from it, and fit again.
4. Intersect adjacent lines, and repeat once from the new corners.
5. With the markers' bits, measure how far the image moves edges towards
   black, beyond what a symmetric blur does, on the boundaries between the
   bits (edge_shift.py), move every line outwards by that, intersect again and
   map the corners back to distorted pixels.

A marker whose refinement fails anywhere (an edge with too few crossings, a
corner that moves more than 1.5 modules) keeps the corners it came with.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from .camera_model import CameraModel
from .edge_shift import measure_black_shrink_px
from .geometry import FloatArray
from .image_sampling import LensMapping, full_scale, linear_lut, sample

#: Profiles laid across each edge.
PROFILES_PER_EDGE = 12
#: Crossing-search samples per profile.
SEARCH_SAMPLES = 21
#: Level samples on each side of an edge, across the middle of a module.
LEVEL_SAMPLES = 4
#: Fewest crossings an edge needs for a line fit.
MIN_CROSSINGS = 6
# Edge i runs from corner i to corner i + 1; these index the next and previous edge.
_NEXT = np.array([1, 2, 3, 0])
_PREV = np.array([3, 0, 1, 2])
_SEARCH_U = np.linspace(-1.0, 1.0, SEARCH_SAMPLES)
_SEARCH_STEP = float(_SEARCH_U[1] - _SEARCH_U[0])
_LEVEL_U = np.concatenate(
    [-np.linspace(0.35, 0.65, LEVEL_SAMPLES), np.linspace(0.35, 0.65, LEVEL_SAMPLES)]
)
#: Turns a direction (dx, dy), reversed to (dy, dx), into its outward normal (dy, -dx).
_OUT = np.array([1.0, -1.0])
#: The encoding of colour cameras' 8-bit output (sRGB is about 2.2); IR is linear.
COLOR_GAMMA = 2.2


def refine_edges(
    image: NDArray[np.generic],
    corners_px: FloatArray,
    modules: int,
    camera: CameraModel | None = None,
    iterations: int = 2,
    gamma: float = 1.0,
    edge_offset_px: float = 0.0,
    bits: NDArray[np.bool_] | None = None,
) -> FloatArray:
    """Corners ``(M, 4, 2)`` refined from the edges of ``M`` markers in a grey image.

    Args:
        image: single-channel image (uint8, uint16 or float); black bits
            dark, white bits bright. uint8 values are decoded with ``gamma``,
            others must be linear in light.
        corners_px: ``(M, 4, 2)`` starting corners in OpenCV's order
            (clockwise in the image, black square inside).
        modules: the marker's side in modules, border included
            (``dictionary.markerSize + 2``).
        camera: the stream's model; with distortion, lines are fitted in
            undistorted pixels. None treats the image as distortion-free.
        iterations: fit rounds, each starting from the previous corners. The
            second matters on small markers: the first reads its levels a
            module's fraction from OpenCV's corners, which sit inside the edge
            (on 32 px renders one round leaves markers 0.6 % small, two 0.2 %).
        gamma: the encoding of uint8 values; levels are compared in linear
            light ``(v / 255) ** gamma``. Colour cameras encode about 2.2 (sRGB),
            under which halfway between encoded levels lies inside the edge.
        edge_offset_px: moves every fitted edge outwards by this much, on top
            of what ``bits`` measure: for a chain that shifts edges in a way the
            bits do not show. ``bench/corner_accuracy.py`` measures the shift on
            the squares of a chessboard, whose corners are unbiased.
        bits: ``(M, modules, modules)`` each marker's cells, True where white,
            in its own orientation. With them, how far the image moves edges
            towards black is measured on the markers' bit boundaries and undone
            (edge_shift.py); None trusts the halfway crossing.
    """
    quads = np.asarray(corners_px, dtype=np.float64).reshape(-1, 4, 2)
    if len(quads) == 0:
        return quads.copy()
    img = np.asarray(image)
    lut = linear_lut(gamma) if img.dtype == np.uint8 else None
    mapping = LensMapping(camera)
    ideal = mapping.to_ideal(quads.reshape(-1, 2)).reshape(-1, 4, 2)
    current = ideal.copy()
    ok = np.ones(len(quads), dtype=bool)
    module_px = _side_px(ideal) / modules
    todo = np.arange(len(quads))
    lines = _Lines(np.zeros_like(ideal), np.zeros_like(ideal), ok)
    for i in range(max(iterations, 1)):
        # The first round searches 4 px either side (OpenCV's corners err by about 1 px),
        # later rounds 2 px around the fitted edge, with the same number of samples.
        fitted = _fit_edges(img, lut, current[todo], modules, mapping, 4.0 if i == 0 else 2.0)
        new = fitted.corners()
        good = fitted.good & np.isfinite(new).all(axis=(1, 2))
        ok[todo] &= good
        moved = np.linalg.norm(new - current[todo], axis=2).max(axis=1)
        lines.p[todo], lines.d[todo] = fitted.p, fitted.d
        current[todo] = np.where(good[:, None, None], new, current[todo])
        # Another round only where this one moved a corner by a tenth of a module or more:
        # its levels, read a third of a module from the edge, were read that far off.
        todo = todo[good & (moved >= 0.1 * module_px[todo])]
        if len(todo) == 0:
            break
    shift = edge_offset_px
    if bits is not None and ok.any():
        shift += measure_black_shrink_px(img, lut, current[ok], bits[ok], mapping)
    if shift != 0.0:
        current = np.where(ok[:, None, None], lines.moved_out(shift).corners(), current)
    moved = np.max(np.linalg.norm(current - ideal, axis=2), axis=1)
    ok &= moved < 1.5 * module_px
    out = mapping.to_image(current.reshape(-1, 2)).reshape(-1, 4, 2)
    return np.where(ok[:, None, None], out, quads)


@lru_cache(maxsize=8)
def _along(skip: float) -> FloatArray:
    """Where the profiles lie along an edge, 0..1, ``skip`` kept clear at either end."""
    return np.linspace(skip, 1.0 - skip, PROFILES_PER_EDGE)


def _side_px(quads: FloatArray) -> FloatArray:
    d = quads - quads[:, _NEXT]
    return np.add.reduce(np.sqrt(np.add.reduce(d * d, axis=-1)), axis=-1) * 0.25


class _Lines:
    """Four fitted lines per marker: a point ``p`` and a direction ``d``, ``(M, 4, 2)`` each.

    Line ``i`` is the fit of edge ``i`` (corner ``i`` to corner ``i + 1``), and ``good``
    ``(M,)`` says which markers had enough crossings on every edge.
    """

    def __init__(self, p: FloatArray, d: FloatArray, good: NDArray[np.bool_]) -> None:
        self.p, self.d, self.good = p, d, good

    def corners(self) -> FloatArray:
        """Corner ``i`` is where line ``i - 1`` (into it) meets line ``i`` (out of it)."""
        p0, d0 = self.p[:, _PREV], self.d[:, _PREV]
        dp = self.p - p0
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = (dp[..., 0] * self.d[..., 1] - dp[..., 1] * self.d[..., 0]) / (
                d0[..., 0] * self.d[..., 1] - d0[..., 1] * self.d[..., 0]
            )
        return p0 + lam[..., None] * d0

    def moved_out(self, px: float) -> _Lines:
        """The lines moved ``px`` outwards along their own normals."""
        norm = np.sqrt(np.add.reduce(self.d * self.d, axis=-1))[..., None]
        # OpenCV orders corners clockwise in the image (y down): outwards is (dy, -dx).
        out = self.d[..., ::-1] * _OUT / norm
        return _Lines(self.p + px * out, self.d, self.good)


def _local_maps(
    mapping: LensMapping, base: FloatArray, normal: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Image positions ``(M, 4, P, 2)`` of ideal-pixel points, and the image step of one
    ideal pixel along each edge's normal there.

    Profiles span a few pixels, over which distortion is affine to far below
    0.01 px, so two projections per profile replace one per sample.
    """
    if mapping.camera is None:
        return base, np.broadcast_to(normal[:, :, None, :], base.shape)
    flat = base.reshape(-1, 2)
    step = (base + normal[:, :, None, :]).reshape(-1, 2)
    img = mapping.to_image(np.concatenate([flat, step])).reshape(2, *base.shape)
    return img[0], img[1] - img[0]


def _fit_edges(
    img: NDArray[np.generic],
    lut: FloatArray | None,
    quads: FloatArray,
    modules: int,
    mapping: LensMapping,
    reach_px: float,
) -> _Lines:
    """The four edges of every marker, fitted to their halfway crossings."""
    start = quads
    edge = quads[:, _NEXT] - start  # (M, 4, 2)
    length = np.sqrt(np.add.reduce(edge * edge, axis=-1))  # (M, 4)
    along = edge / np.maximum(length, 1e-9)[..., None]
    # OpenCV orders corners clockwise in the image (y down), so the outward normal of
    # each edge is its direction turned by -90 degrees: (dy, -dx).
    normal = along[..., ::-1] * _OUT
    # The module size across an edge is that along its neighbours: under a steep tilt the
    # edge's own length says nothing about how far its border and margin reach.
    module = (length[:, _PREV] + length[:, _NEXT]) * (0.5 / modules)  # (M, 4) px

    # Profiles across the edge at ``t_px`` along it, the ends near the corners skipped.
    t_px = _along(min(max(0.75 / modules, 0.05), 0.3)) * length[..., None]  # (M, 4, P)
    base = start[:, :, None, :] + t_px[..., None] * along[:, :, None, :]  # (M, 4, P, 2)
    img_base, img_normal = _local_maps(mapping, base, normal)

    # Crossing search window: half a module, at most ``reach_px``, either side of the edge;
    # then the levels across the middle of the border module (inside) and of the margin
    # (outside). One sampling call reads them all: offsets (M, 4, S + 2L) along the normal.
    reach = np.minimum(0.45 * module, reach_px)  # (M, 4)
    offsets = np.concatenate([reach[..., None] * _SEARCH_U, module[..., None] * _LEVEL_U], -1)
    pts = img_base[:, :, :, None, :] + offsets[:, :, None, :, None] * img_normal[:, :, :, None, :]
    samples = sample(img, lut, pts)  # (M, 4, P, S + 2L)
    profile = samples[..., :SEARCH_SAMPLES]
    black = np.add.reduce(samples[..., SEARCH_SAMPLES : SEARCH_SAMPLES + LEVEL_SAMPLES], -1)
    white = np.add.reduce(samples[..., SEARCH_SAMPLES + LEVEL_SAMPLES :], -1)
    black *= 1.0 / LEVEL_SAMPLES
    white *= 1.0 / LEVEL_SAMPLES
    # An edge with less contrast than this is not the marker's (or is lost in noise).
    contrast_ok = (white - black) > 0.15 * np.maximum(np.abs(white), np.abs(black))

    # Crossings of the halfway level between consecutive samples; keep the one nearest 0.
    d = profile - (0.5 * (black + white))[..., None]
    lo, hi = d[..., :-1], d[..., 1:]
    crosses = (lo <= 0) & (hi > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        pos_u = _SEARCH_U[:-1] + (lo / (lo - hi)) * _SEARCH_STEP  # in units of reach
    dist = np.where(crosses, np.abs(pos_u), np.inf)
    k = dist.argmin(axis=-1)[..., None]
    found = contrast_ok & (np.take_along_axis(dist, k, -1)[..., 0] < np.inf)
    cross_u = np.take_along_axis(pos_u, k, -1)[..., 0]
    # Where the white margin saturates, its true level is unknown and the halfway level
    # too low; the steepest point of the profile is still the edge while the clip lies
    # above the halfway level (true white below twice the clip), so use that there.
    saturated = white >= 0.99 * full_scale(img, lut)
    if saturated.any():
        slope = np.diff(profile, axis=-1)
        j = np.clip(np.argmax(slope, axis=-1), 1, SEARCH_SAMPLES - 3)
        g0, g1, g2 = (
            np.take_along_axis(slope, (j + o)[..., None], axis=-1)[..., 0] for o in (-1, 0, 1)
        )
        curv = g0 - 2 * g1 + g2
        peak = np.where(curv < 0, 0.5 * (g0 - g2) / np.where(curv < 0, curv, -1.0), 0.0)
        steep_u = _SEARCH_U[0] + (j + 0.5 + np.clip(peak, -0.5, 0.5)) * _SEARCH_STEP
        cross_u = np.where(saturated, steep_u, cross_u)
        found |= saturated & contrast_ok
    cross_px = np.where(found, cross_u * reach[..., None], 0.0)  # (M, 4, P), outwards

    # Each edge is a line c = a + b t in its own frame (t along the old edge, c along its
    # normal): the crossings err along the normal only, so this is plain least squares.
    # Fit, drop crossings beyond 3 robust sigmas (at least 0.1 px), fit again.
    a, b = _regress(t_px, cross_px, found)
    resid = np.abs(cross_px - a[..., None] - b[..., None] * t_px)
    sigma = 1.4826 * _masked_median(resid, found)
    inliers = found & (resid <= np.maximum(3.0 * sigma, 0.1)[..., None])
    a, b = _regress(t_px, cross_px, inliers)
    good = (np.add.reduce(inliers, -1) >= MIN_CROSSINGS).all(axis=1)
    return _Lines(start + a[..., None] * normal, along + b[..., None] * normal, good)


def _regress(t: FloatArray, c: FloatArray, w: NDArray[np.bool_]) -> tuple[FloatArray, FloatArray]:
    """Least-squares ``c = a + b t`` over the last axis, where ``w`` holds: ``a``, ``b`` (M, 4)."""
    wt = np.where(w, t, 0.0)
    wc = np.where(w, c, 0.0)
    sw = np.add.reduce(w, -1).astype(np.float64)
    st = np.add.reduce(wt, -1)
    sc = np.add.reduce(wc, -1)
    stt = np.add.reduce(wt * t, -1)
    stc = np.add.reduce(wt * c, -1)
    with np.errstate(divide="ignore", invalid="ignore"):
        b = (sw * stc - st * sc) / (sw * stt - st * st)
        a = (sc - b * st) / sw
    return a, b


def _masked_median(values: FloatArray, mask: NDArray[np.bool_]) -> FloatArray:
    """Median over the last axis of the entries where ``mask`` holds (0 where none does)."""
    ordered = np.sort(np.where(mask, values, np.inf), axis=-1)
    n = np.add.reduce(mask, -1)
    mid = np.take_along_axis(ordered, np.maximum((n - 1) // 2, 0)[..., None], axis=-1)[..., 0]
    return np.where(n > 0, mid, 0.0)
