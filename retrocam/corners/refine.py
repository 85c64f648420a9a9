"""Marker corners from the four edges of the black square, without the inward bias of a blurred image.

Why: a lens blurs the step from the black border to the white margin, and
OpenCV's refinements place corners where that blur pulls them, which is
inwards: on real photos SUBPIX markers measure 2.5-2.8% small, so distances
read that much long. An edge position taken where the intensity crosses
halfway between the black level just inside the edge and the white level just
outside it does not move under a symmetric blur, whatever its width.

How (``refine_edges``; its loops are compiled, in edge_kernels.py), starting
from OpenCV's corners:

1. Work in undistorted pixels (the camera matrix applied to normalised
   coordinates), where the edges are straight; every sample point is mapped
   back through the camera model to read the image (bilinear interpolation at
   the exact position: ``cv2.remap`` would round to 1/32 px and to whole grey
   levels).
2. Along each edge, skipping the ends near the corners, lay profiles across
   it. Each profile measures its black level in the middle of the border
   module and its white level in the middle of the margin module outside (not
   inside the marker, whose white bits may bloom), then finds the crossing of
   the halfway level nearest the current edge, to a fraction of a sample.
   The module across the edge, and where the levels are read, come from the
   quad's homography at each profile (a tilt foreshortens one direction only,
   and perspective shrinks the far end). Levels are compared in linear light
   (``gamma``); where the margin clips, its true level is unknown, and the
   ramp below the clip is fitted as a blurred step instead (edge_kernels.py).
3. Fit a line to the crossings of each edge (least squares across the old
   edge, along which the crossings err), drop crossings further than 3 robust
   sigmas from it, and fit again.
4. Intersect adjacent lines, and repeat once from the new corners where a
   corner moved by a tenth of a module or more.
5. With the markers' bits, measure how far the image moves edges towards
   black, beyond what a symmetric blur does, on the boundaries between the
   bits (edge_shift.py), move every line outwards by that, intersect again and
   map the corners back to distorted pixels.

A marker whose refinement fails anywhere (an edge with too few crossings, a
corner that moves more than 1.5 modules) keeps the corners it came with.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..camera_model import CameraModel
from ..geometry import FloatArray
from .aot import refine_all_for
from .edge_shift import (
    MAX_SHIFT_MODULES,
    MAX_SHIFT_PX,
    MIN_BOUNDARIES,
    PROFILE_SAMPLES,
    SHRINK_SIGMAS,
    boundaries_of,
)
from .lens import Lens, full_scale, linear_lut

_NO_LUT = np.zeros(0)
_NO_BOUNDARIES = (np.zeros(0, dtype=np.intp), *(np.zeros(0) for _ in range(4)))


def _kernel_image(image: NDArray[Any]) -> NDArray[Any]:
    """The image as the kernels read it: uint8, uint16 or float32, C-contiguous, one channel.

    Always a read-only view (no copy): an image wrapped from a message's bytes is
    read-only and a decoded one is not, and numba would otherwise keep and load
    one compiled version of the kernel for each (warm_up.py).
    """
    img = np.asarray(image)
    if img.dtype not in (np.uint8, np.uint16, np.float32):
        img = img.astype(np.float32)
    view = np.ascontiguousarray(img).view()
    view.flags.writeable = False
    return view


#: Profiles laid across each edge.
PROFILES_PER_EDGE = 12
#: Crossing-search samples per profile.
SEARCH_SAMPLES = 21
#: Level samples on each side of an edge, across the middle of a module.
LEVEL_SAMPLES = 4
#: Fewest crossings an edge needs for a line fit.
MIN_CROSSINGS = 6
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
    quads = np.ascontiguousarray(np.asarray(corners_px, dtype=np.float64).reshape(-1, 4, 2))
    if len(quads) == 0:
        return quads.copy()
    img = _kernel_image(image)
    lut = linear_lut(gamma) if img.dtype == np.uint8 else _NO_LUT
    lens = Lens.of(camera)
    m, k, s, axis, across = boundaries_of(bits) if bits is not None else _NO_BOUNDARIES
    return np.asarray(
        refine_all_for(img.dtype)(
            img,
            lut,
            full_scale(img, lut if lut.size else None),
            quads,
            modules,
            iterations,
            lens.K,
            lens.D,
            lens.code,
            _along(min(max(0.75 / modules, 0.05), 0.3)),
            _SEARCH_U,
            _LEVEL_U,
            MIN_CROSSINGS,
            float(edge_offset_px),
            m,
            k,
            s,
            axis,
            across,
            PROFILE_SAMPLES,
            MIN_BOUNDARIES,
            SHRINK_SIGMAS,
            MAX_SHIFT_MODULES,
            MAX_SHIFT_PX,
        )
    )


@lru_cache(maxsize=8)
def _along(skip: float) -> FloatArray:
    """Where the profiles lie along an edge, 0..1, ``skip`` kept clear at either end."""
    return np.linspace(skip, 1.0 - skip, PROFILES_PER_EDGE)
