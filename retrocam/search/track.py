"""Tracked markers found in place: the predicted quad refined and its cells read, no search.

A marker whose corners are predicted to a fraction of a module needs no
contour search to be found again. OpenCV's detector in a crop thresholds it
at three window sizes, traces every contour, and warps and reads each
candidate quad; all that only to hand the ``edges`` refinement corners that
the prediction already gives as well. So ``track`` starts the refinement
from the predicted corners and checks what it found:

1. **Gate.** Only a marker predicted tightly enough: three standard deviations
   of its worst corner within ``MAX_SIGMA_MODULES`` of a module (the
   refinement looks for each edge's crossing within a module of the current
   edge and takes the nearest, so a start half a module off could lock on to
   the boundary between the border and a white bit), by the prediction's
   covariance or by its ``motion_cov``, the one of the motion the marker has
   shown lately (``predict.py``; the prior's acceleration alone puts three
   sigmas of a 10 cm marker at half a module at 30 fps, at any distance, still
   or not); its modules at least
   ``MIN_MODULE_PX`` across (below that OpenCV's own path is the safer); and
   the quad with a module's margin wholly inside the image (the refinement
   reads the white margin outside the border).
2. **Refinement**, as for a marker OpenCV found (``MarkerDetector.refine``). A
   marker whose refinement fails keeps its corners exactly, and is not taken;
   nor is one whose corners moved further than ``MAX_MOVE_MODULES``. One whose
   corners moved more than ``SETTLE_PX`` is refined once more and taken only
   if it then settles (no corner moves by more than ``SETTLED_PX`` and a
   little more on large modules): under a strong blur (2-2.5 px sigma) one
   refinement from a start 0.5-0.7 px off stopped 0.1-0.17 px short of where a
   second one went, and from a start half a module off up to 0.45 px short. The
   trigger is in pixels because that shortfall follows the start's error in
   pixels, whatever the module.
3. **Verification.** The cells are read at the refined corners (the mean of
   nine points in the middle half of each cell, bilinear, on the prepared grey
   image that OpenCV would decode) and classified at the midpoint of the
   expected white and black cells' means. Every cell, border included, must
   read as the marker's id has it, in the predicted orientation, and the white
   cells must be at least ``MIN_CONTRAST`` grey levels brighter on average.
   This is OpenCV's decoding without its error correction: a marker with a
   bit hidden or a glare on it fails, and is searched for by OpenCV as before.

A marker that fails any step is left to the search in its region
(``roi.detect_in``): tracking is to change the cost of finding a marker, not
whether it is found (on the simulated sequences, sharp, blurred and with the
projector's dots, the same markers are found with and without it). Under a
strong blur it can change both a little, towards the truth: a still 6 cm
marker at 0.7-0.9 m blurred by 2-2.5 px (sigma) was tracked with corners up
to 0.34 px from those the search led to, most often nearer the true ones, and
in two pairs tracked where OpenCV found nothing in the blurred crop. A marker
is the same one as another when it has the same id and every corner within
half its side (``same_place``): two predicted copies of an id in one image
are two markers, each tracked or searched for on its own (``Predictor``
keeps a history per copy; under ``guide: ir_first`` each of IR's
detections is a prediction too). What tracking changes in the
corners is only where the refinement starts, from OpenCV's corners (inside
the edge by the blur) or from the prediction (measured in docs/detection.md).

Only under the ``edges`` refinement (the default; under the others OpenCV's
corners are the result), and not in a stream configured to find inverted
markers (``inverted: true``), whose cells could read either way.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from ..camera_model import CameraModel
from ..corners.aot import cell_kernel, cells_match_kernel, kernel_input, read_only
from ..detect import MarkerDetector
from ..geometry import FloatArray
from ..small_arrays import rows
from .roi import Projected

#: A marker is tracked only if three sigmas of its predicted corners lie within this
#: fraction of a module (see the module docstring).
MAX_SIGMA_MODULES = 0.6
#: ... and its modules are at least this many pixels across.
MIN_MODULE_PX = 4.0
#: A refined corner further than this fraction of a module from the predicted one
#: means the refinement locked on to something else.
MAX_MOVE_MODULES = 0.5
#: A marker whose refinement moved a corner by more than this many pixels is refined
#: once more, and taken only if no corner then moves by more than ``SETTLED_PX`` plus
#: ``SETTLED_PER_MODULE`` of a module (the refinement's own noise grows with the module,
#: as its samples are laid in modules).
SETTLE_PX = 0.25
SETTLED_PX = 0.05
SETTLED_PER_MODULE = 0.002
#: The verified cells' white minus black mean, in grey levels of the prepared image.
MIN_CONTRAST = 16.0


def can_track(detector: MarkerDetector) -> bool:
    """Whether ``detector``'s configuration allows tracking in place."""
    return detector.cfg.refinement == "edges" and not detector.cfg.inverted


def _sigma(p: Projected) -> float:
    """The tighter of a prediction's two standard deviations (pixels): its own, or that
    of the motion the marker has shown (NaN when its own is)."""
    return math.nan if math.isnan(p.sigma_px) else min(p.sigma_px, p.motion_sigma_px)


def _gated(p: Projected, modules: int, size: tuple[int, int]) -> bool:
    module = p.side_px / modules
    if not (module >= MIN_MODULE_PX and 3.0 * _sigma(p) <= MAX_SIGMA_MODULES * module):
        return False
    w, h = size
    xs, ys = p.corners[:, 0], p.corners[:, 1]
    return bool(
        xs.min() >= module
        and ys.min() >= module
        and xs.max() < w - module
        and ys.max() < h - module
    )


def read_cells(gray: NDArray[np.uint8], quad: FloatArray, modules: int) -> FloatArray | None:
    """Each cell's mean grey level ``(modules, modules)`` (row 0 along corners 0-1), read
    through the homography of ``quad``; None when a sample point falls off the image.

    One compiled call (``corners/cell_kernels.py``: nine bilinear samples in the middle
    half of each cell), which keeps the interpreter lock: 13 us, where OpenCV's four
    calls took 57 us and gave the lock up four times."""
    if gray.ndim != 2 or gray.dtype != np.uint8:
        msg = f"cells are read from a 2-D uint8 image, got {gray.dtype} of shape {gray.shape}"
        raise ValueError(msg)
    out = np.empty((modules, modules))
    if not cell_kernel()(read_only(gray, np.uint8), kernel_input(quad, (4, 2)), modules, out):
        return None
    return out


def verified(cells: FloatArray, expected: NDArray[np.bool_]) -> bool:
    """True when every cell reads as ``expected`` (True: white) at the midpoint of the
    white and black cells' means, and they differ by ``MIN_CONTRAST`` or more (compiled:
    ``corners/cell_kernels.cells_match``)."""
    if cells.ndim != 2 or cells.shape != expected.shape:
        return False
    means, bits = read_only(cells, np.float64), read_only(expected, np.bool_)
    return bool(cells_match_kernel()(means, bits, MIN_CONTRAST))


def same_place(quad: FloatArray, other: FloatArray) -> bool:
    """Whether two quads of one id are the same marker: every corner within half the
    marker's side of the other's (two copies of a marker cannot overlap that much)."""
    # On plain floats: called for every pair of predictions, detections and tracked
    # markers of one id, where numpy's per-call cost was most of it.
    a, b = np.asarray(quad, dtype=np.float64).reshape(8).tolist(), other.reshape(8).tolist()
    side = (math.hypot(b[2] - b[0], b[3] - b[1]) + math.hypot(b[4] - b[2], b[5] - b[3])) / 2.0
    limit = 0.5 * side
    return all(abs(x - y) <= limit for x, y in zip(a, b, strict=True))  # NaN: False


def track(
    detector: MarkerDetector,
    image: NDArray[np.generic],
    gray: NDArray[np.uint8],
    camera: CameraModel,
    projected: Sequence[Projected],
) -> tuple[FloatArray, NDArray[np.int64]]:
    """Refined corners ``(N, 4, 2)`` and ids ``(N,)`` of the predicted markers found in
    place (see the module docstring), each marker once; the others are the caller's to
    search for."""
    modules = detector.modules
    tries = [p for p in projected if _gated(p, modules, camera.size)]
    if not tries:
        return np.empty((0, 4, 2)), np.empty(0, np.int64)
    start = np.stack([p.corners for p in tries])
    ids = np.array([p.id for p in tries], dtype=np.int64)
    quads = detector.refine(image, gray, start, ids, camera)
    moved = np.abs(quads - start).max(axis=(1, 2))
    module = np.array([p.side_px / modules for p in tries])
    ok = (moved > 0.0) & (moved <= MAX_MOVE_MODULES * module)  # 0: the refinement failed
    # A start far enough off leaves the refinement short of the edges (under blur by
    # tenths of a pixel): refined again, such a marker is taken only if it then settles.
    # Rows by number, not ``quads[again]``: see ``small_arrays``.
    again = np.flatnonzero(ok & (moved > SETTLE_PX)).tolist()
    if again:
        first = rows(quads, again)
        more = detector.refine(image, gray, first, ids[again], camera, iterations=1)
        step = np.abs(more - first).max(axis=(1, 2))
        ok[again] = (step > 0.0) & (step <= SETTLED_PX + SETTLED_PER_MODULE * module[again])
        for j, k in enumerate(again):
            quads[k] = more[j]
    keep: list[int] = []
    # The tighter prediction first; a marker predicted twice (``guide: ir_first`` predicts
    # each of an IR detection's pose candidates) is taken once, a second copy of its id
    # elsewhere in the image is a marker of its own.
    for k in sorted(np.flatnonzero(ok).tolist(), key=lambda k: _sigma(tries[k])):
        if any(ids[j] == ids[k] and same_place(quads[k], quads[j]) for j in keep):
            continue
        cells = read_cells(gray, quads[k], modules)
        if cells is not None and verified(cells, detector.cells(tries[k].id)):
            keep.append(k)
    return rows(quads, keep), ids[keep]
