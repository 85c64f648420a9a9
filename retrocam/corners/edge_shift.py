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

How far to trust it: the fit's standard error ``se`` comes from the scatter of
the boundaries about it, and the estimate is shrunk towards 0 by it
(``SHRINK_SIGMAS``): a dozen boundaries of one small marker, each read to about
+-0.04 px, cannot tell 0.02 px from 0, while the photos' 500 boundaries measure
0.11-0.13 px at 8-11 standard errors. On renders, whose blur is symmetric in
linear light, the raw ``d`` comes out within +-0.04 px of zero per marker, and
the shrunk one mostly 0.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..geometry import FloatArray
from .lens import Lens, full_scale

#: Fewest boundaries, over all markers of an image, for a measurement.
MIN_BOUNDARIES = 8
#: The largest shift believed, in modules and in pixels; beyond it the bits are not what
#: they seem (the photos' chain shifts 0.11-0.14 px).
MAX_SHIFT_MODULES = 0.2
MAX_SHIFT_PX = 0.5
#: An estimate ``d`` is shrunk towards 0 by its standard error ``se``: to
#: ``d (1 - (SHRINK_SIGMAS se / d)^2)``, and to 0 where ``|d| <= SHRINK_SIGMAS se``
#: (positive-part James-Stein). A lone 4x4 marker has a dozen boundaries, each read
#: to about +-0.04 px (noise, and the pixel phase of bilinear reading), so its ``d``
#: errs by about 0.02 px, which applied as it stands moves a distant marker's
#: distance more than it corrects: on the paper grid's renders (true shift 0) it
#: raised the Kinect colour RMS from 0.9 to 1.5 mm. On the photos' 500 boundaries
#: ``d / se`` is 8-11 and the shift is kept nearly whole.
SHRINK_SIGMAS = 2.0
#: Samples across a boundary, over 0.4 cells (at most 3 px) either side of it.
PROFILE_SAMPLES = 17
#: Edge i runs from corner i to corner i + 1.
_NEXT = np.array([1, 2, 3, 0])


def measure_black_shrink_px(
    img: NDArray[Any],
    lut: FloatArray,
    ideal_quads: FloatArray,
    bits: NDArray[np.bool_],
    lens: Lens,
) -> float:
    """How far black regions shrink on every side, px (negative: they grow); 0 without evidence.

    Args:
        img: the image ``refine_edges`` read (grey, uint8, uint16 or float32, linear
            after ``lut``).
        lut: uint8 to linear light (256 entries), or empty.
        ideal_quads: ``(M, 4, 2)`` fitted corners in ideal pixels.
        bits: ``(M, n, n)`` each marker's cells, border included, True where
            white, in the marker's own orientation (corner 0 at cell (0, 0)).
        lens: the stream's lens.
    """
    n = bits.shape[1]
    if len(bits) == 0 or n < 5:
        return 0.0
    m, k, s, axis, across = boundaries_of(bits)
    if len(m) < MIN_BOUNDARIES:
        return 0.0
    # Imported here: detection reaches this kernel inlined in refine_all, possibly
    # built ahead of time (aot.py), and must not import numba for it.
    from .shift_kernels import measure_shrink

    return float(
        measure_shrink(
            img,
            lut,
            full_scale(img, lut if lut.size else None),
            np.ascontiguousarray(ideal_quads, dtype=np.float64),
            float(n),
            m,
            k,
            s,
            axis,
            across,
            lens.K,
            lens.D,
            lens.code,
            PROFILE_SAMPLES,
            MIN_BOUNDARIES,
            SHRINK_SIGMAS,
            MAX_SHIFT_MODULES,
            MAX_SHIFT_PX,
        )
    )


def boundaries_of(
    bits: NDArray[np.bool_],
) -> tuple[NDArray[np.intp], FloatArray, FloatArray, FloatArray, FloatArray]:
    """The bit boundaries of markers ``(M, n, n)``: marker, ``k``, ``s``, ``axis``, ``across``."""
    n = bits.shape[1]
    if len(bits) == 0 or n < 5:
        return np.zeros(0, dtype=np.intp), *(np.zeros(0) for _ in range(4))  # type: ignore[return-value]
    found = [_boundaries(b.tobytes(), n) for b in bits]
    if len(found) == 1:
        return (np.zeros(len(found[0][0]), dtype=np.intp), *found[0])
    k, s, axis, across = (np.concatenate([f[i] for f in found]) for i in range(4))
    m = np.repeat(np.arange(len(found)), [len(f[0]) for f in found])
    return m, k, s, axis, across


@lru_cache(maxsize=1024)
def _boundaries(cells: bytes, n: int) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """One marker's boundaries: grid position ``k``, side ``s``, ``axis`` and ``across``.

    ``cells`` is the marker's ``(n, n)`` bool cells as bytes (cached per pattern: a
    dictionary has few). ``axis`` is 0 for a boundary between columns ``k - 1`` and
    ``k`` on the row whose middle is at ``v = across``, 1 for one between rows on a
    column (see ``shift_kernels.bit_boundary_offsets``).
    """
    bits = np.frombuffer(cells, dtype=np.bool_).reshape(n, n)
    # Along the interior rows 1 .. n - 2 and columns likewise, for k = 2 .. n - 2.
    rows = slice(1, n - 1)
    left = np.stack([bits[rows, 1 : n - 2], bits[1 : n - 2, rows].T])
    right = np.stack([bits[rows, 2 : n - 1], bits[2 : n - 1, rows].T])
    axis, ri, ki = np.nonzero(left != right)
    k = (ki + 2).astype(np.float64)
    s = np.where(left[axis, ri, ki], -1.0, 1.0).astype(np.float64)  # +1: black on the low side
    # Left writable although shared through the cache (the kernel only reads them): a
    # read-only array is another type to numba, and would compile the kernel again.
    return k, s, axis.astype(np.float64), (ri + 1.5).astype(np.float64)
