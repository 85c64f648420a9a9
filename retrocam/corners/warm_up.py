"""Loading the corner refinement's compiled kernel before the first pair needs it.

Kept apart from ``jit.py`` so that the kernel modules import ``jit`` and this
module imports them: ``jit.py`` stays a leaf and the package has no import
circle.

What it loads: detection calls one compiled entry point, ``refine_all``
(edge_kernels.py; every other kernel is inlined into it by numba), once per
image type. numba keeps one cached machine-code object per *signature*, and a
signature includes each array's read-only flag: a decoded JPEG is writable, an
image wrapped from a message's bytes is read-only, a camera model's matrix is
read-only and the identity used without a model is not. ``refine_edges`` hands
the kernel read-only views of the image and ``Lens`` holds its arrays read-only,
so whatever the source, one signature per image type is used, and the one
loaded here is the one the pairs call (before, the warm-up loaded a signature
with a writable matrix that no pair with a camera model used, and the first
pair loaded one more: 0.06 s of CPU each).

With the kernel built ahead of time (aot.py, ``retrocam kernels build``) there
is nothing to compile or load: the warm-up's calls then only import that
module and numba is never imported.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .aot import pose_kernel
from .lens import LENS_NONE
from .pose_layout import N_PARAMS, P_PRIOR_DOF
from .refine import refine_edges

log = logging.getLogger(__name__)

#: The image types frames hold: uint8 (colour's grey, D435 IR) and uint16 (Kinect
#: IR). float32, reached only by a caller passing float images, is loaded or
#: compiled on its first call.
WARM_DTYPES = (np.uint8, np.uint16)


def warm_up(refinement: bool = True) -> None:
    """Compile (or load from numba's cache) the kernels detection calls: the pose kernel
    (every detection) and, with ``refinement``, the corner refinement's for the image
    types detection reads.

    Once per process and part; ``MarkerDetector`` calls it when it is built (with
    ``refinement`` for the ``edges`` refinement), so that the daemon does it before it
    reports ready and the first pair does not wait for the compiler (seconds on a
    fresh installation; from the cache about 0.5 s of CPU, most of it numba setting up
    its compiler once, whatever is loaded, and 0.06 s for each image type).
    """
    global _warm, _warm_pose  # noqa: PLW0603 - once per process
    with _WARM_LOCK:
        if _warm or (_warm_pose and not refinement):
            return
        started = time.monotonic()
        if not _warm_pose:
            _warm_pose_kernel()
            _warm_pose = True
        if refinement:
            quad = np.array([[[8.0, 8.0], [24.0, 8.0], [24.0, 24.0], [8.0, 24.0]]])
            cells = np.zeros((1, 6, 6), dtype=np.bool_)
            cells[0, 2:4, 2:4] = True
            for dtype in WARM_DTYPES:
                img = np.full((32, 32), 200, dtype=dtype)
                img[8:24, 8:24] = 20
                refine_edges(img, quad, 6, gamma=2.2, bits=cells)
            _warm = True
        took = time.monotonic() - started
        if took > 2.0:
            log.info("detection kernels compiled in %.0f s (once; numba caches them)", took)


def _warm_pose_kernel() -> None:
    """Load the pose kernel (pose_kernels.py) with the types ``pose_solutions.solve``
    passes: every input read-only, 8-bit image, one solution of a 10 cm marker."""

    def ro(a: NDArray[np.float64] | NDArray[np.uint8]) -> Any:
        a.setflags(write=False)
        return a

    img = np.full((64, 64), 200, np.uint8)
    img[16:48, 16:48] = 20
    h = 0.05
    obj = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
    params = np.zeros(N_PARAMS)
    params[P_PRIOR_DOF] = 4.0
    pose_kernel()(
        ro(img),
        ro(np.array([[16.0, 16.0], [48.0, 16.0], [48.0, 48.0], [16.0, 48.0]])),
        ro(np.zeros((1, 3))),
        ro(np.array([[0.0, 0.0, 1.0]])),
        ro(obj),
        ro(np.array([[320.0, 0.0, 32.0], [0.0, 320.0, 32.0], [0.0, 0.0, 1.0]])),
        ro(np.zeros(8)),
        LENS_NONE,
        ro(params),
        ro(np.linspace(0.0, 0.5, 8)),
        ro(np.linspace(8.0, 0.2, 8)),
        np.empty((1, 3, 3)),
        np.empty(1),
        np.empty((1, 6, 6)),
    )


_warm = False
_warm_pose = False
_WARM_LOCK = threading.Lock()
