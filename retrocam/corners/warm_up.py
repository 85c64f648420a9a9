"""Loading the compiled kernels before the first pair needs them.

Kept apart from ``jit.py`` so that the kernel modules import ``jit`` and this
module imports them: ``jit.py`` stays a leaf and the package has no import
circle.

What it loads: each compiled entry point by the call the pipeline makes to it
(the corner refinement's ``refine_all``, once per image type, the pose step,
the predictions' projection, the fusion of two poses, the tracker filter's
steps, the 16-bit IR tone map, tracking's cell reading and check, and the
search predictor's extrapolation and miss; the helpers
they call are inlined into them by numba).

numba keeps one cached machine-code object per *signature*, and a signature
includes each array's read-only flag: a decoded JPEG is writable, an
image wrapped from a message's bytes is read-only, a camera model's matrix is
read-only and the identity used without a model is not. ``refine_edges`` hands
the kernel read-only views of the image and ``Lens`` holds its arrays read-only,
so whatever the source, one signature per image type is used, and the one
loaded here is the one the pairs call (before, the warm-up loaded a signature
with a writable matrix that no pair with a camera model used, and the first
pair loaded one more: 0.06 s of CPU each).

With the kernels built ahead of time (aot.py, ``retrocam kernels build``) there
is nothing to compile or load: the warm-up's calls then only import that
module and numba is never imported.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import numpy as np

from .refine import refine_edges

log = logging.getLogger(__name__)

#: The image types frames hold: uint8 (colour's grey, D435 IR) and uint16 (Kinect
#: IR). float32, reached only by a caller passing float images, is loaded or
#: compiled on its first call.
WARM_DTYPES = (np.uint8, np.uint16)


def warm_up(refinement: bool = True) -> None:
    """Compile (or load from numba's cache) the kernels detection calls: the pose kernel
    (every detection), the predicted markers' projection (every pair of the search in
    regions of interest), the fusion of a marker's two poses, the tracker's filter and,
    with ``refinement``, the corner refinement's for the image types detection reads.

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
            _warm_projection_kernel()
            _warm_fusion_kernels()
            _warm_tracker_kernels()
            _warm_tone_kernel()
            _warm_luma_kernel()
            _warm_clipped_kernels()
            _warm_cell_kernel()
            _warm_predictor_kernels()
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
    """Load the pose kernel (pose_kernels.py) by the call detection makes: ``solve`` on
    one 10 cm marker seen head-on by a pinhole, so the signature loaded is the one every
    detection uses (imported here, not at the top: ``retrocam.pose_solutions`` sits above
    this package)."""
    from ..pose_covariance import model_for
    from ..pose_solutions import solve

    img = np.full((64, 64), 200, np.uint8)
    img[16:48, 16:48] = 20
    h = 0.05
    obj = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
    camera = _pinhole()
    corners = np.array([[16.0, 16.0], [48.0, 16.0], [48.0, 48.0], [16.0, 48.0]])
    solve(corners, obj, camera, img, model_for("edges"))


def _warm_projection_kernel() -> None:
    """Load the projection kernel (projection_kernels.py) by the call the search makes:
    ``projected_corners`` of one predicted marker (imported here: ``retrocam.search``
    sits above this package)."""
    from ..geometry import Transform
    from ..search.predict import Prediction
    from ..search.roi import projected_corners

    camera = _pinhole()
    ahead = Transform.from_euler_xyz((np.pi, 0.0, 0.0), (0.0, 0.0, 1.0))
    pred = Prediction(0, 0.1, ahead, np.eye(6) * 1e-6, 0.0, motion_cov=np.eye(6) * 1e-6)
    projected_corners([pred], Transform(), camera)


def _warm_fusion_kernels() -> None:
    """Load the fusion kernels (fusion_kernels.py) by the calls ``fuse.py`` makes
    (imported here: ``retrocam.pose_fusion`` sits above this package)."""
    from ..geometry import Transform
    from ..pose_fusion import fuse_two, mahalanobis2_two

    near = Transform.from_euler_xyz((0.01, 0.0, 0.0), (0.001, 0.0, 1.0))
    cov = np.eye(6) * 1e-6
    mahalanobis2_two(Transform(), cov, near, cov)
    fuse_two(Transform(), cov, near, cov)


def _warm_tracker_kernels() -> None:
    """Load the tracker filter's steps (tracker_kernels.py) by the calls the ``tracker``
    stage makes (imported here: ``retrocam.stages`` sits above this package)."""
    from ..stages.se3_filter import ImmPoseFilter

    cov = np.eye(6) * 1e-6
    f = ImmPoseFilter(np.eye(3), np.zeros(3), cov, 0, (1e-4, 1e-4), (1.0, 1.0), 2.0, 1.0, 1.0)
    f.predict(33_000_000, 0.5)
    f.update(cov, f.innovation(np.eye(3), np.zeros(3), cov))


def _warm_tone_kernel() -> None:
    """Load the 16-bit tone map (tone_kernels.py) by the call ``tone_map`` makes for a
    Kinect V2 IR frame (imported here: ``retrocam.ir_preprocess`` sits above this
    package)."""
    from ..ir_preprocess import tone_map

    tone_map(np.arange(64 * 64, dtype=np.uint16).reshape(64, 64))


def _warm_clipped_kernels() -> None:
    """Load the check of a detection's corners against the sensor's clip (pose_kernels.py)
    for the image types frames hold, by the call ``MarkerDetector`` makes (imported here:
    ``retrocam.pose_covariance`` sits above this package)."""
    from ..pose_covariance import clipped_near

    quad = np.array([[8.0, 8.0], [24.0, 8.0], [24.0, 24.0], [8.0, 24.0]])
    for dtype in WARM_DTYPES:
        clipped_near(np.zeros((32, 32), dtype=dtype), quad)


def _warm_luma_kernel() -> None:
    """Load the D435's YUYV luma (tone_kernels.py) by the call the realsense backend makes
    (on the arrays it passes: YUYV and table read-only, the grey fresh)."""
    from .aot import luma_kernel, read_only

    yuyv = read_only(np.zeros((4, 4, 2), np.uint8), np.uint8)
    luma_kernel()(
        yuyv, read_only(np.arange(256, dtype=np.uint8), np.uint8), np.empty((4, 4), np.uint8)
    )


def _warm_cell_kernel() -> None:
    """Load the cell reading and checking of tracking in place (cell_kernels.py) by the
    calls ``read_cells`` and ``verified`` make (imported here: ``retrocam.search`` sits
    above this package)."""
    from ..search.track import read_cells, verified

    gray = np.full((32, 32), 128, dtype=np.uint8)
    cells = read_cells(gray, np.array([[8.0, 8.0], [24.0, 8.0], [24.0, 24.0], [8.0, 24.0]]), 6)
    if cells is not None:
        verified(cells, np.eye(6, dtype=np.bool_))


def _warm_predictor_kernels() -> None:
    """Load the search predictor's extrapolation and miss (predictor_kernels.py) by the
    calls ``Predictor`` makes: three observations of a marker, each after the first two
    measured against them, and a prediction from the last two (imported here:
    ``retrocam.search`` sits above this package)."""
    from ..geometry import Transform
    from ..search.predict import Predictor

    predictor = Predictor()
    for k in range(3):
        at = Transform.from_euler_xyz((0.0, 0.01 * k, 0.0), (0.001 * k, 0.0, 1.0))
        predictor.observe("warm-up", k * 33_000_000, [(0, 0.1, at, np.eye(6) * 1e-6)])
    predictor.predict("warm-up", 100_000_000)


def _pinhole() -> Any:
    """A 64x64 pinhole camera (imported here, as above)."""
    from ..camera_model import CameraModel

    return CameraModel(64, 64, np.array([[320.0, 0.0, 32.0], [0.0, 320.0, 32.0], [0, 0, 1]]))


_warm = False
_warm_pose = False
_WARM_LOCK = threading.Lock()
