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
_LEVEL_U = np.concatenate(
    [-np.linspace(0.35, 0.65, LEVEL_SAMPLES), np.linspace(0.35, 0.65, LEVEL_SAMPLES)]
)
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
    lines = np.zeros((len(quads), 4, 3))
    for i in range(max(iterations, 1)):
        # The first round searches 4 px either side (OpenCV's corners err by about 1 px),
        # later rounds 2 px around the fitted edge, with the same number of samples.
        reach_px = 4.0 if i == 0 else 2.0
        fitted, good = _fit_edges(img, lut, current, modules, mapping, reach_px)
        new = _intersect(fitted)
        good &= np.all(np.isfinite(new), axis=(1, 2))
        ok &= good
        lines = np.where(ok[:, None, None], fitted, lines)
        current = np.where(ok[:, None, None], new, current)
    shift = edge_offset_px
    if bits is not None and np.any(ok):
        shift += measure_black_shrink_px(img, lut, current[ok], bits[ok], mapping)
    if shift != 0.0:
        lines[..., 2] += shift
        current = np.where(ok[:, None, None], _intersect(lines), current)
    module_px = _side_px(ideal) / modules
    moved = np.max(np.linalg.norm(current - ideal, axis=2), axis=1)
    ok &= moved < 1.5 * module_px
    out = mapping.to_image(current.reshape(-1, 2)).reshape(-1, 4, 2)
    return np.where(ok[:, None, None], out, quads)


@lru_cache(maxsize=8)
def _along(skip: float) -> FloatArray:
    """Where the profiles lie along an edge, 0..1, ``skip`` kept clear at either end."""
    return np.linspace(skip, 1.0 - skip, PROFILES_PER_EDGE)


def _side_px(quads: FloatArray) -> FloatArray:
    return np.mean(np.linalg.norm(quads - quads[:, _NEXT], axis=2), axis=1)


def _local_maps(mapping: LensMapping, base: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Image positions ``(..., 2)`` of ideal-pixel points and the Jacobians ``(..., 2, 2)`` there.

    Profiles span a few pixels, over which distortion is affine to far below
    0.01 px, so three projections per profile replace one per sample.
    """
    flat = base.reshape(-1, 2)
    if mapping.camera is None:
        eye = np.broadcast_to(np.eye(2), (*base.shape[:-1], 2, 2))
        return base, eye
    step = 1.0
    pts = np.concatenate([flat, flat + np.array([step, 0.0]), flat + np.array([0.0, step])])
    img = mapping.to_image(pts).reshape(3, -1, 2)
    jac = np.stack([(img[1] - img[0]) / step, (img[2] - img[0]) / step], axis=-1)
    return img[0].reshape(base.shape), jac.reshape(*base.shape, 2)


def _fit_edges(
    img: NDArray[np.generic],
    lut: FloatArray | None,
    quads: FloatArray,
    modules: int,
    mapping: LensMapping,
    reach_px: float,
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Lines ``(M, 4, 3)`` (``a x + b y = c``, unit normal pointing out) and which markers fitted."""
    start = quads
    end = quads[:, _NEXT]
    edge = end - start  # (M, 4, 2)
    length = np.linalg.norm(edge, axis=2, keepdims=True)
    along = edge / np.maximum(length, 1e-9)
    # OpenCV orders corners clockwise in the image (y down), so the outward normal of
    # each edge is its direction turned by -90 degrees: (dy, -dx).
    normal = np.stack([along[..., 1], -along[..., 0]], axis=-1)
    # The module size across an edge is that along its neighbours: under a steep tilt the
    # edge's own length says nothing about how far its border and margin reach.
    across = 0.5 * (length[:, _PREV, 0] + length[:, _NEXT, 0])
    module = across / modules  # (M, 4) px

    t = _along(min(max(0.75 / modules, 0.05), 0.3))
    base = start[:, :, None, :] + t[None, None, :, None] * edge[:, :, None, :]  # (M,4,P,2)

    # Crossing search window: half a module, at most ``reach_px``, either side of the edge.
    reach = np.minimum(0.45 * module, reach_px)  # (M, 4)
    u = _SEARCH_U
    # Levels across the middle of the border module (inside) and the margin (outside).
    # One sampling call reads both: offsets (M, 4, S + 2L) along the normal.
    offsets = np.concatenate([reach[..., None] * u, module[..., None] * _LEVEL_U], axis=-1)
    img_base, jac = _local_maps(mapping, base)  # (M,4,P,2), (M,4,P,2,2)
    img_normal = np.einsum("mepij,mej->mepi", jac, normal)  # the normal's image direction
    pts_img = img_base[:, :, :, None, :] + offsets[:, :, None, :, None] * img_normal[:, :, :, None]
    samples = sample(img, lut, pts_img)  # (M, 4, P, S + 2L)
    profile = samples[..., :SEARCH_SAMPLES]
    black = samples[..., SEARCH_SAMPLES : SEARCH_SAMPLES + LEVEL_SAMPLES].mean(axis=-1)
    white = samples[..., SEARCH_SAMPLES + LEVEL_SAMPLES :].mean(axis=-1)
    half = 0.5 * (black + white)  # (M, 4, P)
    # An edge with less contrast than this is not the marker's (or is lost in noise).
    contrast_ok = (white - black) > 0.15 * np.maximum(np.abs(white), np.abs(black))

    # Crossings of the halfway level between consecutive samples; keep the one nearest 0.
    d = profile - half[..., None]
    lo, hi = d[..., :-1], d[..., 1:]
    crosses = (lo <= 0) & (hi > 0)
    frac = np.where(crosses, -lo / np.where(crosses, hi - lo, 1.0), 0.0)
    pos_u = u[:-1] + frac * (u[1] - u[0])  # in units of reach
    dist = np.where(crosses, np.abs(pos_u), np.inf)
    k = np.argmin(dist, axis=-1)
    found = np.isfinite(np.take_along_axis(dist, k[..., None], axis=-1)[..., 0]) & contrast_ok
    cross_u = np.take_along_axis(pos_u, k[..., None], axis=-1)[..., 0]
    # Where the white margin saturates, its true level is unknown and the halfway level
    # too low; the steepest point of the profile is still the edge while the clip lies
    # above the halfway level (true white below twice the clip), so use that there.
    saturated = white >= 0.99 * full_scale(img, lut)
    if np.any(saturated):
        slope = np.diff(profile, axis=-1)
        j = np.clip(np.argmax(slope, axis=-1), 1, SEARCH_SAMPLES - 3)
        g0, g1, g2 = (
            np.take_along_axis(slope, (j + o)[..., None], axis=-1)[..., 0] for o in (-1, 0, 1)
        )
        curv = g0 - 2 * g1 + g2
        peak = np.where(curv < 0, 0.5 * (g0 - g2) / np.where(curv < 0, curv, -1.0), 0.0)
        steep_u = u[0] + (j + 0.5 + np.clip(peak, -0.5, 0.5)) * (u[1] - u[0])
        cross_u = np.where(saturated, steep_u, cross_u)
        found |= saturated & contrast_ok
    pts = base + (cross_u * reach[..., None])[..., None] * normal[:, :, None, :]  # (M,4,P,2)

    # Fit, drop crossings beyond 3 robust sigmas (at least 0.1 px), fit again.
    line = _weighted_line(pts, found.astype(np.float64), normal)
    resid = np.abs(np.einsum("mepk,mek->mep", pts, line[..., :2]) - line[..., 2:3])
    sigma = 1.4826 * _masked_median(resid, found)
    inliers = found & (resid <= np.maximum(3.0 * sigma, 0.1)[..., None])
    lines = _weighted_line(pts, inliers.astype(np.float64), normal)
    good = np.all(inliers.sum(axis=-1) >= MIN_CROSSINGS, axis=1)
    return lines, good


def _masked_median(values: FloatArray, mask: NDArray[np.bool_]) -> FloatArray:
    """Median over the last axis of the entries where ``mask`` holds (0 where none does)."""
    ordered = np.sort(np.where(mask, values, np.inf), axis=-1)
    n = mask.sum(axis=-1)
    mid = np.take_along_axis(ordered, np.maximum((n - 1) // 2, 0)[..., None], axis=-1)[..., 0]
    return np.where(n > 0, mid, 0.0)


def _weighted_line(pts: FloatArray, w: FloatArray, normal: FloatArray) -> FloatArray:
    """Total-least-squares lines ``(M, 4, 3)`` through weighted points, normals kept outward."""
    sw = np.maximum(w.sum(axis=-1), 1e-12)
    mean = np.einsum("mep,mepi->mei", w, pts) / sw[..., None]  # (M, 4, 2)
    c = pts - mean[:, :, None, :]
    sxx = np.einsum("mep,mep,mep->me", w, c[..., 0], c[..., 0])
    syy = np.einsum("mep,mep,mep->me", w, c[..., 1], c[..., 1])
    sxy = np.einsum("mep,mep,mep->me", w, c[..., 0], c[..., 1])
    # The direction of largest spread, in closed form; the normal is perpendicular to it.
    theta = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    n = np.stack([-np.sin(theta), np.cos(theta)], axis=-1)
    n = np.where((np.sum(n * normal, axis=-1) < 0)[..., None], -n, n)
    return np.concatenate([n, np.sum(n * mean, axis=-1, keepdims=True)], axis=-1)


def _intersect(lines: FloatArray) -> FloatArray:
    """Corner ``i`` is where edge ``i - 1`` (into it) meets edge ``i`` (out of it)."""
    a = lines[:, _PREV]
    b = lines
    det = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        x = (a[..., 2] * b[..., 1] - a[..., 1] * b[..., 2]) / det
        y = (a[..., 0] * b[..., 2] - a[..., 2] * b[..., 0]) / det
    return np.stack([x, y], axis=-1)
