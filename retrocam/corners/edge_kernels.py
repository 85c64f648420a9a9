"""Compiled loops of the edge fits: every marker's four edges, in rounds (refine.py).

``refine_all`` is ``refine_edges`` from image corners to image corners in one
call: corners to ideal pixels, the rounds of edge fits, the shift towards black
(shift_kernels.py) and back to the image.
"""

from __future__ import annotations

import math

import numpy as np

from .imaging_kernels import (
    apply_homography,
    bilinear,
    bilinear_unclipped,
    median_of,
    quad_side,
    square_homography,
    to_ideal,
    to_image,
)
from .jit import jit
from .shift_kernels import measure_shrink

#: Corner i of a marker in its cells, over its side (OpenCV's order), and the direction
#: into the marker across edge i (corner i to i + 1).
_CELL_CORNERS = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
_INWARD = np.array([[0.0, 1.0], [-1.0, 0.0], [0.0, -1.0], [1.0, 0.0]])


@jit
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
            ideal[m, i, 0], ideal[m, i, 1] = to_ideal(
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
        limit = 1.5 * quad_side(ideal[m]) / modules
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
            out[m, i, 0], out[m, i, 1] = to_image(corners[m, i, 0], corners[m, i, 1], K, D, lens)
    return out


@jit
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
        module_px = quad_side(corners[m]) / modules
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


@jit
def shifted_corners(p, d, shift):  # type: ignore[no-untyped-def]
    """Corners ``(M, 4, 2)`` of the lines ``(p, d)`` each moved ``shift`` px outwards."""
    out = np.empty_like(p)
    for m in range(p.shape[0]):
        _intersect(p[m], d[m], shift, out[m])
    return out


@jit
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


@jit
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
    square_homography(quad, float(modules), H)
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
            bx, by = apply_homography(H, cu, cv)
            mx0, my0 = apply_homography(H, cu - 0.5 * wu, cv - 0.5 * wv)
            mx1, my1 = apply_homography(H, cu + 0.5 * wu, cv + 0.5 * wv)
            module = math.hypot(mx1 - mx0, my1 - my0)
            reach = min(0.45 * module, reach_px)
            t_px[p] = (bx - sx) * ax + (by - sy) * ay
            ix, iy = to_image(bx, by, K, D, lens)
            jx, jy = to_image(bx + nx, by + ny, K, D, lens)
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
                lx, ly = apply_homography(H, cu - o * wu, cv - o * wv)
                lx, ly = to_image(lx, ly, K, D, lens)
                black += bilinear(img, lut, lx, ly)
                o = level_u[n_level + j]
                lx, ly = apply_homography(H, cu - o * wu, cv - o * wv)
                lx, ly = to_image(lx, ly, K, D, lens)
                white += bilinear(img, lut, lx, ly)
            black /= n_level
            white /= n_level
            for k in range(n_search):
                o = search_u[k] * reach
                profile[k] = bilinear(img, lut, ix + o * gx, iy + o * gy)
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
                    profile[k] = bilinear_unclipped(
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
        limit = max(3.0 * 1.4826 * median_of(resid, k), 0.1)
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


@jit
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


@jit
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


@jit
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
