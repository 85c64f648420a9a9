"""Compiled loops of the edge-shift measurement on the markers' bit boundaries (edge_shift.py)."""

from __future__ import annotations

import math

import numpy as np

from .imaging_kernels import (
    apply_homography,
    bilinear,
    median_of,
    quad_side,
    square_homographies,
    to_image,
)
from .jit import jit


@jit
def measure_shrink(  # type: ignore[no-untyped-def]
    img,
    lut,
    full_scale,
    quads,
    n,
    marker,
    k,
    s,
    axis,
    across,
    K,
    D,
    lens,
    samples,
    min_boundaries,
    shrink_sigmas,
    max_modules,
    max_px,
):
    """The shift towards black measured on the markers' bit boundaries, px (edge_shift.py).

    ``quads`` ``(M, 4, 2)`` are the fitted corners in ideal pixels, ``n`` the cells
    across a marker, border included, and ``marker``,
    ``k``, ``s``, ``axis``, ``across`` the boundaries (see ``bit_boundary_offsets``).
    Each boundary is searched 0.4 cells either side, or 3 px on larger markers, so
    that samples stay within 0.4 px. 0 without evidence; clipped to ``max_modules``
    of the smallest marker's module and to ``max_px``.
    """
    m_count = quads.shape[0]
    H = square_homographies(quads, n)
    window = np.empty(m_count)
    smallest = math.inf
    for m in range(m_count):
        module = quad_side(quads[m]) / n
        smallest = min(smallest, module)
        window[m] = min(0.4, 3.0 / max(module, 1e-9))
    offsets = bit_boundary_offsets(
        img, lut, full_scale, H, window, marker, k, s, axis, across, K, D, lens, samples
    )
    shrink = black_shrink(offsets, k, s, n, min_boundaries, shrink_sigmas)
    if not math.isfinite(shrink):
        return 0.0
    limit = min(max_modules * smallest, max_px)
    return min(max(shrink, -limit), limit)


@jit
def bit_boundary_offsets(  # type: ignore[no-untyped-def]
    img, lut, full_scale, H, window, marker, k, s, axis, across, K, D, lens, samples
):
    """Where each bit boundary crosses halfway, in cells from its grid position (edge_shift.py).

    Args:
        H: ``(M, 3, 3)`` marker cells to ideal pixels.
        window: ``(M,)`` how far either side of its grid position a boundary is
            searched, in cells (a few pixels: finer sampling on larger markers).
        marker, k, s, axis, across: ``(T,)`` per boundary: its marker, its grid
            position, +1 where black lies on its low side (-1 on its high side),
            0 for a boundary between columns (searched along u) or 1 between rows
            (along v), and the row's or column's middle.
        samples: points per search profile.

    Returns:
        ``(T,)`` offsets in ideal pixels along the profile (NaN where none was read:
        too little contrast, a saturated white side, no crossing). The cells'
        levels are read 0.4-0.6 cells either side.
    """
    n = marker.shape[0]
    out = np.full(n, np.nan)
    vals = np.empty(samples)
    for i in range(n):
        h = H[marker[i]]
        w = window[marker[i]]
        low = high = 0.0
        for j in range(3):
            o = 0.4 + 0.1 * j
            if axis[i] == 0:
                low += _cell_pixel(h, k[i] - o, across[i], K, D, lens, img, lut)
                high += _cell_pixel(h, k[i] + o, across[i], K, D, lens, img, lut)
            else:
                low += _cell_pixel(h, across[i], k[i] - o, K, D, lens, img, lut)
                high += _cell_pixel(h, across[i], k[i] + o, K, D, lens, img, lut)
        low /= 3.0
        high /= 3.0
        black, white = (low, high) if s[i] > 0 else (high, low)
        if not (white - black) > 0.15 * max(abs(white), abs(black)):
            continue
        if white >= 0.99 * full_scale:
            continue
        step = 2.0 * w / (samples - 1)
        for j in range(samples):
            t = k[i] - w + j * step
            if axis[i] == 0:
                vals[j] = _cell_pixel(h, t, across[i], K, D, lens, img, lut)
            else:
                vals[j] = _cell_pixel(h, across[i], t, K, D, lens, img, lut)
        half = 0.5 * (low + high)
        best = math.inf
        for j in range(samples - 1):
            # Rising from black to white along the profile, whichever side black is on.
            lo = (vals[j] - half) * s[i]
            hi = (vals[j + 1] - half) * s[i]
            if lo <= 0 < hi:
                pos = -w + (j + lo / (lo - hi)) * step
                if abs(pos) < abs(best):
                    best = pos
        if best != math.inf:
            # In ideal pixels along the profile: under a tilt, cells along one axis are
            # shorter than along the other, and shorter at the far end.
            if axis[i] == 0:
                x0, y0 = apply_homography(h, k[i] - w, across[i])
                x1, y1 = apply_homography(h, k[i] + w, across[i])
            else:
                x0, y0 = apply_homography(h, across[i], k[i] - w)
                x1, y1 = apply_homography(h, across[i], k[i] + w)
            out[i] = best * math.hypot(x1 - x0, y1 - y0) / (2.0 * w)
    return out


@jit
def _cell_pixel(h, u, v, K, D, lens, img, lut):  # type: ignore[no-untyped-def]
    """The image level at marker cell coordinates ``(u, v)`` (``h``: cells to ideal pixels)."""
    x, y = apply_homography(h, u, v)
    ix, iy = to_image(x, y, K, D, lens)
    return bilinear(img, lut, ix, iy)


@jit
def black_shrink(  # type: ignore[no-untyped-def]
    offsets, k, s, n, min_boundaries, shrink_sigmas
):
    """The shrink of black, px, from the boundaries' offsets (edge_shift.py).

    Each boundary's offset (ideal px) is modelled as
    ``shrink * (2 k / n - 1 - s)``; least squares, then one trimmed refit that
    drops boundaries beyond 3 robust sigmas (at least 0.05 px). The estimate is
    then shrunk towards 0 by its standard error ``se``:
    ``d (1 - (shrink_sigmas se / d)^2)``, and 0 where ``|d| <= shrink_sigmas se``.
    NaN without ``min_boundaries`` offsets.
    """
    t = offsets.shape[0]
    resid = np.empty(t)
    g = np.empty(t)
    count = 0
    for i in range(t):
        if math.isfinite(offsets[i]):
            resid[count] = offsets[i]
            g[count] = 2.0 * k[i] / n - 1.0 - s[i]
            count += 1
    if count < min_boundaries:
        return math.nan
    sy = sgg = 0.0
    for i in range(count):
        sy += resid[i] * g[i]
        sgg += g[i] * g[i]
    shrink = sy / max(sgg, 1e-12)
    err = np.empty(count)
    for i in range(count):
        err[i] = abs(resid[i] - g[i] * shrink)
    limit = max(3.0 * 1.4826 * median_of(err, count), 0.05)
    sy = sgg = 0.0
    kept = 0
    for i in range(count):
        if err[i] <= limit:
            sy += resid[i] * g[i]
            sgg += g[i] * g[i]
            kept += 1
    use_all = kept < min_boundaries
    if not use_all:
        shrink = sy / max(sgg, 1e-12)
    # The slope's standard error, from the scatter about the fit it came from.
    ss = sgg = 0.0
    used = 0
    for i in range(count):
        if use_all or err[i] <= limit:
            r = resid[i] - g[i] * shrink
            ss += r * r
            sgg += g[i] * g[i]
            used += 1
    se = math.sqrt(ss / max(used - 1, 1) / max(sgg, 1e-12))
    # Positive-part James-Stein: towards 0 by the standard error, 0 within shrink_sigmas of it.
    if abs(shrink) <= shrink_sigmas * se:
        return 0.0
    return shrink * (1.0 - (shrink_sigmas * se / shrink) ** 2)
