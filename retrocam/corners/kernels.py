"""The inner loops of the ``edges`` refinement, compiled with numba.

What they compute is described in refine.py (fitting the edges) and
edge_shift.py (the shift towards black read off the bits); this module holds
only the loops. They run once per pair and stream, on a few hundred sample
points per marker, where numpy's per-call overhead (a few microseconds per
operation, a few hundred operations) would cost a millisecond or more per
marker; compiled, a lone marker takes tens of microseconds. The kernels
release the GIL, so the colour and IR halves of a pair refine in parallel.

Compiled code is cached next to this file (``cache=True``) when that directory
is writable, else numba compiles on first use in each process (a few seconds).

Images are read with bilinear interpolation at exact positions; ``lut`` (256
entries, or empty) maps uint8 values to linear light before interpolation.
Lens models (``lens``): 0 none (ideal pixels are image pixels), 1 Brown-Conrady
(plumb_bob and rational_polynomial, ``D`` padded to 8), 2 equidistant.
"""

from __future__ import annotations

import logging
import math
import os
import tempfile
import threading
import time
from pathlib import Path

import numba
import numpy as np

from .lens import LENS_EQUIDISTANT, LENS_NONE

log = logging.getLogger(__name__)


def _cache_dir() -> str | None:
    """Where numba keeps the compiled kernels when it cannot keep them beside this module.

    numba caches in ``__pycache__`` next to the source, or under the user's cache
    directory; an installation that is read-only to a service user without a home
    (``systemd/retrocam.service``) has neither, and numba would refuse to import
    the module at all. Then: ``$CACHE_DIRECTORY`` (systemd's ``CacheDirectory=``),
    ``$XDG_CACHE_HOME`` or ``~/.cache``, else the temporary directory.
    """
    if getattr(numba.config, "CACHE_DIR", "") or os.access(Path(__file__).parent, os.W_OK):
        return None
    candidates = [os.environ.get("CACHE_DIRECTORY", "").split(":")[0]]
    candidates.append(os.environ.get("XDG_CACHE_HOME", ""))
    candidates.append(str(Path.home() / ".cache") if Path.home().is_dir() else "")
    for base in filter(None, candidates):
        if os.access(base, os.W_OK):
            return str(Path(base) / "retrocam-numba")
    return str(Path(tempfile.gettempdir()) / f"retrocam-numba-{os.getuid()}")


_CACHE = _cache_dir()
if _CACHE is not None:
    # Read by numba when a cached function is first compiled or loaded (its config
    # attributes are made at run time, hence setattr).
    setattr(numba.config, "CACHE_DIR", _CACHE)  # noqa: B010

#: Corner i of a marker in its cells, over its side (OpenCV's order), and the direction
#: into the marker across edge i (corner i to i + 1).
_CELL_CORNERS = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
_INWARD = np.array([[0.0, 1.0], [-1.0, 0.0], [0.0, -1.0], [1.0, 0.0]])

_jit = numba.njit(cache=True, nogil=True, fastmath=False)


@_jit
def _bilinear(img, lut, x, y):  # type: ignore[no-untyped-def]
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


@_jit
def _bilinear_unclipped(img, lut, x, y, clip):  # type: ignore[no-untyped-def]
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
    return _bilinear(img, lut, x, y)


@_jit
def _to_image(u, v, K, D, lens):  # type: ignore[no-untyped-def]
    """An ideal pixel ``(u, v)`` to the image pixel the lens puts it at."""
    if lens == LENS_NONE:
        return u, v
    y = (v - K[1, 2]) / K[1, 1]
    x = (u - K[0, 2] - K[0, 1] * y) / K[0, 0]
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


@_jit
def _to_ideal(px, py, K, D, lens):  # type: ignore[no-untyped-def]
    """An image pixel to the ideal pixel whose image it is (``_to_image`` inverted).

    Brown-Conrady by OpenCV's fixed-point iteration (``cv2.undistortPoints``), the
    equidistant model by Newton's method on the angle; both to 1e-12.
    """
    if lens == LENS_NONE:
        return px, py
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
            x, y = x0 * scale, y0 * scale
        else:
            x, y = x0, y0
    else:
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
    return K[0, 0] * x + K[0, 1] * y + K[0, 2], K[1, 1] * y + K[1, 2]


@_jit
def to_ideal_points(px, K, D, lens):  # type: ignore[no-untyped-def]
    """Image pixels ``(N, 2)`` to ideal pixels."""
    out = np.empty_like(px)
    for i in range(px.shape[0]):
        out[i, 0], out[i, 1] = _to_ideal(px[i, 0], px[i, 1], K, D, lens)
    return out


@_jit
def to_image_points(ideal, K, D, lens):  # type: ignore[no-untyped-def]
    """Ideal pixels ``(N, 2)`` to image pixels."""
    out = np.empty_like(ideal)
    for i in range(ideal.shape[0]):
        out[i, 0], out[i, 1] = _to_image(ideal[i, 0], ideal[i, 1], K, D, lens)
    return out


@_jit
def _clipped_edge(profile, u, black, clip):  # type: ignore[no-untyped-def]
    """Where a step whose bright side is clipped at ``clip`` lies, in units of ``u``; NaN if
    the profile does not show it.

    The profile (NaN where a sample touched a clipped pixel) is modelled as
    ``black + A Phi((u - e) / s)``, a step blurred by a Gaussian in linear light,
    and ``e``, ``s`` and the true step ``A`` are fitted by damped Gauss-Newton. The
    steepest point, which stood in before, leans towards black by up to a pixel:
    the clip truncates the slope on the bright side.
    """
    n = u.shape[0]
    low = black + 0.03 * (clip - black)
    # Start from the steepest rise among the samples read.
    e = math.nan
    best = -math.inf
    used = 0
    for k in range(n - 1):
        if not (math.isfinite(profile[k]) and math.isfinite(profile[k + 1])):
            continue
        if profile[k + 1] > low:
            used += 1
        g = profile[k + 1] - profile[k]
        if g > best:
            best = g
            e = 0.5 * (u[k] + u[k + 1])
    if used < 3 or not math.isfinite(e):
        return math.nan
    step = u[1] - u[0]
    s = 2.0 * step
    a = 2.0 * (clip - black)
    lam = 1e-3
    for _ in range(30):
        jtj = np.zeros((3, 3))
        jtr = np.zeros(3)
        cost = 0.0
        for k in range(n):
            if not math.isfinite(profile[k]):
                continue
            z = (u[k] - e) / s
            cdf = 0.5 * math.erfc(-z / math.sqrt(2.0))
            pdf = math.exp(-0.5 * z * z) / math.sqrt(2.0 * math.pi)
            r = profile[k] - black - a * cdf
            j0 = -a * pdf / s
            j1 = -a * pdf * z / s
            j2 = cdf
            jac = (j0, j1, j2)
            for i in range(3):
                jtr[i] += jac[i] * r
                for j in range(3):
                    jtj[i, j] += jac[i] * jac[j]
            cost += r * r
        for i in range(3):
            jtj[i, i] *= 1.0 + lam
        d0, d1, d2 = _solve3(jtj, jtr)
        if not (math.isfinite(d0) and math.isfinite(d1) and math.isfinite(d2)):
            return math.nan
        e_new = e + d0
        s_new = min(max(s + d1, 0.05 * step), 20.0 * step)
        a_new = min(max(a + d2, clip - black), 50.0 * (clip - black))
        new_cost = 0.0
        for k in range(n):
            if not math.isfinite(profile[k]):
                continue
            z = (u[k] - e_new) / s_new
            r = profile[k] - black - a_new * 0.5 * math.erfc(-z / math.sqrt(2.0))
            new_cost += r * r
        if new_cost <= cost:
            converged = abs(d0) < 1e-4 * step
            e, s, a = e_new, s_new, a_new
            lam *= 0.3
            if converged:
                break
        else:
            lam *= 10.0
    if not (u[0] <= e <= u[n - 1]):
        return math.nan
    return e


@_jit
def _solve3(m, b):  # type: ignore[no-untyped-def]
    """``m x = b`` for a 3x3 ``m``, by Cramer's rule (NaN when singular)."""
    det = (
        m[0, 0] * (m[1, 1] * m[2, 2] - m[1, 2] * m[2, 1])
        - m[0, 1] * (m[1, 0] * m[2, 2] - m[1, 2] * m[2, 0])
        + m[0, 2] * (m[1, 0] * m[2, 1] - m[1, 1] * m[2, 0])
    )
    if det == 0.0 or not math.isfinite(det):
        return math.nan, math.nan, math.nan
    x0 = (
        b[0] * (m[1, 1] * m[2, 2] - m[1, 2] * m[2, 1])
        - m[0, 1] * (b[1] * m[2, 2] - m[1, 2] * b[2])
        + m[0, 2] * (b[1] * m[2, 1] - m[1, 1] * b[2])
    ) / det
    x1 = (
        m[0, 0] * (b[1] * m[2, 2] - m[1, 2] * b[2])
        - b[0] * (m[1, 0] * m[2, 2] - m[1, 2] * m[2, 0])
        + m[0, 2] * (m[1, 0] * b[2] - b[1] * m[2, 0])
    ) / det
    x2 = (
        m[0, 0] * (m[1, 1] * b[2] - b[1] * m[2, 1])
        - m[0, 1] * (m[1, 0] * b[2] - b[1] * m[2, 0])
        + b[0] * (m[1, 0] * m[2, 1] - m[1, 1] * m[2, 0])
    ) / det
    return x0, x1, x2


@_jit
def _median(values, n):  # type: ignore[no-untyped-def]
    if n == 0:
        return 0.0
    ordered = np.sort(values[:n])
    return ordered[(n - 1) // 2]


@_jit
def _regress(t, c, use, count):  # type: ignore[no-untyped-def]
    """Least squares ``c = a + b t`` over the entries where ``use`` holds."""
    sw = st = sc = stt = stc = 0.0
    for i in range(count):
        if use[i]:
            sw += 1.0
            st += t[i]
            sc += c[i]
            stt += t[i] * t[i]
            stc += t[i] * c[i]
    den = sw * stt - st * st
    if sw < 2 or den <= 0:
        return math.nan, math.nan
    b = (sw * stc - st * sc) / den
    return (sc - b * st) / sw, b


@_jit
def refine_quads(  # type: ignore[no-untyped-def]
    img,
    lut,
    full_scale,
    quads,
    modules,
    iterations,
    K,
    D,
    lens,
    along_t,
    search_u,
    level_u,
    min_crossings,
):
    """Every marker's edges fitted to their halfway crossings, in rounds (refine.py).

    Args:
        quads: ``(M, 4, 2)`` starting corners, ideal pixels, OpenCV's order.
        iterations: at most this many rounds; the first searches 4 px either side
            of the edge, later ones 2 px, and a marker gets another round only
            when its last moved a corner by a tenth of a module or more.
        along_t: ``(P,)`` where the profiles lie along an edge, 0..1.
        search_u: ``(S,)`` crossing search offsets, in units of the reach.
        level_u: ``(2L,)`` level offsets in modules, inside (negative) first.

    Returns:
        The corners ``(M, 4, 2)``, the last fitted lines' points and directions
        ``(M, 4, 2)`` each (line ``i`` fits edge ``i``, corner ``i`` to ``i + 1``),
        and which markers fitted ``(M,)``: ``min_crossings`` inliers on every
        edge in every round, and finite corners.
    """
    m_count = quads.shape[0]
    corners = quads.copy()
    p_out = np.zeros((m_count, 4, 2))
    d_out = np.zeros((m_count, 4, 2))
    ok = np.ones(m_count, dtype=np.bool_)
    new = np.empty((4, 2))
    n_prof = along_t.shape[0]
    t_px = np.empty(n_prof)
    cross = np.empty(n_prof)
    found = np.zeros(n_prof, dtype=np.bool_)
    resid = np.empty(n_prof)
    profile = np.empty(search_u.shape[0])
    for m in range(m_count):
        module_px = _side(corners[m]) / modules
        for r in range(max(iterations, 1)):
            reach_px = 4.0 if r == 0 else 2.0
            if not _fit_marker(
                img,
                lut,
                full_scale,
                corners[m],
                modules,
                reach_px,
                K,
                D,
                lens,
                along_t,
                search_u,
                level_u,
                min_crossings,
                p_out[m],
                d_out[m],
                t_px,
                cross,
                found,
                resid,
                profile,
            ):
                ok[m] = False
                break
            _intersect(p_out[m], d_out[m], 0.0, new)
            moved = 0.0
            for i in range(4):
                if not (math.isfinite(new[i, 0]) and math.isfinite(new[i, 1])):
                    ok[m] = False
                moved = max(
                    moved, math.hypot(new[i, 0] - corners[m, i, 0], new[i, 1] - corners[m, i, 1])
                )
            if not ok[m]:
                break
            corners[m] = new
            # Another round only where this one moved a corner by a tenth of a module or
            # more: its levels, read a third of a module from the edge, were that far off.
            if moved < 0.1 * module_px:
                break
    return corners, p_out, d_out, ok


@_jit
def refine_all(  # type: ignore[no-untyped-def]
    img,
    lut,
    full_scale,
    quads_px,
    modules,
    iterations,
    K,
    D,
    lens,
    along_t,
    search_u,
    level_u,
    min_crossings,
    edge_offset_px,
    marker,
    k,
    s,
    axis,
    across,
    samples,
    min_boundaries,
    shrink_sigmas,
    max_modules,
    max_px,
):
    """``refine_edges`` from image corners to image corners (refine.py), in one call.

    Corners to ideal pixels, the rounds of edge fits, the shift towards black measured
    on the boundaries given (``marker``, ``k``, ``s``, ``axis``, ``across``; empty for
    none) plus ``edge_offset_px``, and back to image pixels. A marker that does not fit
    (or whose corners move more than 1.5 modules) keeps the corners it came with.
    """
    m_count = quads_px.shape[0]
    ideal = np.empty((m_count, 4, 2))
    for m in range(m_count):
        for i in range(4):
            ideal[m, i, 0], ideal[m, i, 1] = _to_ideal(
                quads_px[m, i, 0], quads_px[m, i, 1], K, D, lens
            )
    corners, p, d, ok = refine_quads(
        img,
        lut,
        full_scale,
        ideal,
        modules,
        iterations,
        K,
        D,
        lens,
        along_t,
        search_u,
        level_u,
        min_crossings,
    )
    shift = edge_offset_px
    if marker.shape[0] > 0:
        # The boundaries of the markers that fitted, renumbered among them.
        index = np.full(m_count, -1, dtype=np.intp)
        fitted = 0
        for m in range(m_count):
            if ok[m]:
                index[m] = fitted
                fitted += 1
        if fitted > 0:
            quads_ok = np.empty((fitted, 4, 2))
            for m in range(m_count):
                if ok[m]:
                    quads_ok[index[m]] = corners[m]
            keep = np.zeros(marker.shape[0], dtype=np.bool_)
            for t in range(marker.shape[0]):
                keep[t] = ok[marker[t]]
            shift += measure_shrink(
                img,
                lut,
                full_scale,
                quads_ok,
                float(modules),
                index[marker[keep]],
                k[keep],
                s[keep],
                axis[keep],
                across[keep],
                K,
                D,
                lens,
                samples,
                min_boundaries,
                shrink_sigmas,
                max_modules,
                max_px,
            )
    if shift != 0.0:
        moved_lines = shifted_corners(p, d, shift)
        for m in range(m_count):
            if ok[m]:
                corners[m] = moved_lines[m]
    out = quads_px.copy()
    for m in range(m_count):
        if not ok[m]:
            continue
        limit = 1.5 * _side(ideal[m]) / modules
        far = False
        for i in range(4):
            if (
                not math.hypot(corners[m, i, 0] - ideal[m, i, 0], corners[m, i, 1] - ideal[m, i, 1])
                < limit
            ):
                far = True
        if far:
            continue
        for i in range(4):
            out[m, i, 0], out[m, i, 1] = _to_image(corners[m, i, 0], corners[m, i, 1], K, D, lens)
    return out


@_jit
def shifted_corners(p, d, shift):  # type: ignore[no-untyped-def]
    """Corners ``(M, 4, 2)`` of the lines ``(p, d)`` each moved ``shift`` px outwards."""
    out = np.empty_like(p)
    for m in range(p.shape[0]):
        _intersect(p[m], d[m], shift, out[m])
    return out


@_jit
def _side(q):  # type: ignore[no-untyped-def]
    total = 0.0
    for i in range(4):
        j = (i + 1) % 4
        total += math.hypot(q[j, 0] - q[i, 0], q[j, 1] - q[i, 1])
    return 0.25 * total


@_jit
def _intersect(p, d, shift, out):  # type: ignore[no-untyped-def]
    """Corner ``i`` where line ``i - 1`` meets line ``i``, each moved ``shift`` outwards."""
    for i in range(4):
        j = (i + 3) % 4
        # OpenCV orders corners clockwise in the image (y down): outwards is (dy, -dx).
        nj = math.hypot(d[j, 0], d[j, 1])
        ni = math.hypot(d[i, 0], d[i, 1])
        pjx = p[j, 0] + shift * d[j, 1] / nj
        pjy = p[j, 1] - shift * d[j, 0] / nj
        pix = p[i, 0] + shift * d[i, 1] / ni
        piy = p[i, 1] - shift * d[i, 0] / ni
        den = d[j, 0] * d[i, 1] - d[j, 1] * d[i, 0]
        if den == 0.0:
            out[i, 0] = out[i, 1] = math.nan
            continue
        lam = ((pix - pjx) * d[i, 1] - (piy - pjy) * d[i, 0]) / den
        out[i, 0] = pjx + lam * d[j, 0]
        out[i, 1] = pjy + lam * d[j, 1]


@_jit
def _fit_marker(  # type: ignore[no-untyped-def]
    img,
    lut,
    full_scale,
    quad,
    modules,
    reach_px,
    K,
    D,
    lens,
    along_t,
    search_u,
    level_u,
    min_crossings,
    p_out,
    d_out,
    t_px,
    cross,
    found,
    resid,
    profile,
):
    """One marker's four edges, fitted to their halfway crossings; False when one fails.

    ``p_out``, ``d_out`` (4, 2) receive the lines; the last five arguments are scratch.
    """
    n_prof = along_t.shape[0]
    n_search = search_u.shape[0]
    n_level = level_u.shape[0] // 2
    step_u = search_u[1] - search_u[0]
    fitted = True
    H = np.empty((3, 3))
    _square_homography(quad, float(modules), H)
    for e in range(4):
        f = (e + 1) % 4
        sx, sy = quad[e, 0], quad[e, 1]
        length = max(math.hypot(quad[f, 0] - sx, quad[f, 1] - sy), 1e-9)
        ax = (quad[f, 0] - sx) / length
        ay = (quad[f, 1] - sy) / length
        # OpenCV orders corners clockwise in the image (y down): outwards is (dy, -dx).
        nx, ny = ay, -ax
        # The edge in the marker's cells, and the direction into the marker there.
        c0u, c0v = _CELL_CORNERS[e, 0] * modules, _CELL_CORNERS[e, 1] * modules
        c1u, c1v = _CELL_CORNERS[f, 0] * modules, _CELL_CORNERS[f, 1] * modules
        wu, wv = _INWARD[e, 0], _INWARD[e, 1]
        for p in range(n_prof):
            # The profile's foot on the edge, through the quad's homography from the edge
            # in cells, and the module across the edge there: under a tilt it is not the
            # edge's own length over the modules, and under strong perspective it shrinks
            # towards the far end.
            cu = c0u + along_t[p] * (c1u - c0u)
            cv = c0v + along_t[p] * (c1v - c0v)
            bx, by = _apply(H, cu, cv)
            mx0, my0 = _apply(H, cu - 0.5 * wu, cv - 0.5 * wv)
            mx1, my1 = _apply(H, cu + 0.5 * wu, cv + 0.5 * wv)
            module = math.hypot(mx1 - mx0, my1 - my0)
            reach = min(0.45 * module, reach_px)
            t_px[p] = (bx - sx) * ax + (by - sy) * ay
            ix, iy = _to_image(bx, by, K, D, lens)
            jx, jy = _to_image(bx + nx, by + ny, K, D, lens)
            # Profiles span a few pixels, over which the lens is affine: one ideal pixel
            # along the normal moves (gx, gy) in the image.
            gx, gy = jx - ix, jy - iy
            # The levels in the middle of the border module (inside) and of the margin
            # (outside), placed in cells: along the edge's normal in pixels they would,
            # near an acute corner of a strongly converging marker, cross the next edge.
            black = 0.0
            white = 0.0
            for j in range(n_level):
                o = level_u[j]
                lx, ly = _apply(H, cu - o * wu, cv - o * wv)
                lx, ly = _to_image(lx, ly, K, D, lens)
                black += _bilinear(img, lut, lx, ly)
                o = level_u[n_level + j]
                lx, ly = _apply(H, cu - o * wu, cv - o * wv)
                lx, ly = _to_image(lx, ly, K, D, lens)
                white += _bilinear(img, lut, lx, ly)
            black /= n_level
            white /= n_level
            for k in range(n_search):
                o = search_u[k] * reach
                profile[k] = _bilinear(img, lut, ix + o * gx, iy + o * gy)
            found[p] = False
            # An edge with less contrast than this is not the marker's (or is lost in noise).
            if not (white - black) > 0.15 * max(abs(white), abs(black)):
                continue
            if white >= 0.99 * full_scale:
                # The margin saturates: its true level is unknown, and so is the halfway
                # level. The ramp below the clip still has the blurred step's shape: fit it.
                # Samples that touch a clipped pixel read low; leave them out.
                for k in range(n_search):
                    o = search_u[k] * reach
                    profile[k] = _bilinear_unclipped(
                        img, lut, ix + o * gx, iy + o * gy, 0.99 * full_scale
                    )
                pos = _clipped_edge(profile, search_u, black, full_scale)
                if math.isfinite(pos):
                    cross[p] = pos * reach
                    found[p] = True
                continue
            # The crossing of the halfway level nearest the current edge.
            half = 0.5 * (black + white)
            best = math.inf
            for k in range(n_search - 1):
                lo = profile[k] - half
                hi = profile[k + 1] - half
                if lo <= 0 < hi:
                    pos = search_u[k] + lo / (lo - hi) * step_u
                    if abs(pos) < abs(best):
                        best = pos
            if best != math.inf:
                cross[p] = best * reach
                found[p] = True
        # Each edge is a line c = a + b t in its own frame (t along the old edge, c along its
        # normal); the crossings err along the normal only, so plain least squares. Fit,
        # drop crossings beyond 3 robust sigmas (at least 0.1 px), fit again.
        a, b = _regress(t_px, cross, found, n_prof)
        k = 0
        for p in range(n_prof):
            if found[p]:
                resid[k] = abs(cross[p] - a - b * t_px[p])
                k += 1
        limit = max(3.0 * 1.4826 * _median(resid, k), 0.1)
        inliers = 0
        for p in range(n_prof):
            if found[p]:
                if abs(cross[p] - a - b * t_px[p]) <= limit:
                    inliers += 1
                else:
                    found[p] = False
        a, b = _regress(t_px, cross, found, n_prof)
        if inliers < min_crossings or not (math.isfinite(a) and math.isfinite(b)):
            fitted = False
        p_out[e, 0] = sx + a * nx
        p_out[e, 1] = sy + a * ny
        d_out[e, 0] = ax + b * nx
        d_out[e, 1] = ay + b * ny
    return fitted


@_jit
def _cell_pixel(h, u, v, K, D, lens, img, lut):  # type: ignore[no-untyped-def]
    """The image level at marker cell coordinates ``(u, v)`` (``h``: cells to ideal pixels)."""
    x, y = _apply(h, u, v)
    ix, iy = _to_image(x, y, K, D, lens)
    return _bilinear(img, lut, ix, iy)


@_jit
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
                x0, y0 = _apply(h, k[i] - w, across[i])
                x1, y1 = _apply(h, k[i] + w, across[i])
            else:
                x0, y0 = _apply(h, across[i], k[i] - w)
                x1, y1 = _apply(h, across[i], k[i] + w)
            out[i] = best * math.hypot(x1 - x0, y1 - y0) / (2.0 * w)
    return out


@_jit
def square_homographies(quads, n):  # type: ignore[no-untyped-def]
    """``(M, 3, 3)``: marker cells ``(u, v)`` in ``[0, n]^2`` to each quad's points."""
    out = np.zeros((quads.shape[0], 3, 3))
    for m in range(quads.shape[0]):
        _square_homography(quads[m], n, out[m])
    return out


@_jit
def _square_homography(q, n, H):  # type: ignore[no-untyped-def]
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


@_jit
def _apply(H, u, v):  # type: ignore[no-untyped-def]
    z = H[2, 0] * u + H[2, 1] * v + H[2, 2]
    return (H[0, 0] * u + H[0, 1] * v + H[0, 2]) / z, (H[1, 0] * u + H[1, 1] * v + H[1, 2]) / z


@_jit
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
        module = _side(quads[m]) / n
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


@_jit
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
    limit = max(3.0 * 1.4826 * _median(err, count), 0.05)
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


def warm_up() -> None:
    """Compile (or load from the cache) every kernel for the image types detection reads.

    Once per process; ``MarkerDetector`` calls it when it is built for the ``edges``
    refinement, so that the daemon does it before it reports ready and the first
    pair does not wait for the compiler (seconds on first use; about half a second
    from the cache).
    """
    global _warm  # noqa: PLW0603 - once per process
    with _WARM_LOCK:
        if _warm:
            return
        from .refine import refine_edges

        started = time.monotonic()
        quad = np.array([[[8.0, 8.0], [24.0, 8.0], [24.0, 24.0], [8.0, 24.0]]])
        cells = np.zeros((1, 6, 6), dtype=np.bool_)
        cells[0, 2:4, 2:4] = True
        K = np.array([[100.0, 0.0, 16.0], [0.0, 100.0, 16.0], [0.0, 0.0, 1.0]])
        for dtype in (np.uint8, np.uint16, np.float32):
            img = np.full((32, 32), 200, dtype=dtype)
            img[8:24, 8:24] = 20
            refine_edges(img, quad, 6, gamma=2.2, bits=cells)
        to_image_points(quad[0], K, np.zeros(8), LENS_EQUIDISTANT)
        _warm = True
        took = time.monotonic() - started
        if took > 2.0:
            log.info("corner refinement compiled in %.0f s (once; numba caches it)", took)


_warm = False
_WARM_LOCK = threading.Lock()
