"""A detection's pose solutions with their covariances: IPPE, then one compiled call.

``solve`` is what detection runs for every marker it finds (``MarkerDetector.finish``):
one compiled call (``retrocam/corners/pose_kernels.py``) undistorts the corners,
solves IPPE for the square's two poses as OpenCV's ``SOLVEPNP_IPPE_SQUARE`` does,
drops those behind the camera, reprojects them, measures the corner-noise prior
and computes each one's covariance. It gives what
``detect.estimate_poses`` followed by ``pose_covariance.with_covariances``
give (the numpy forms, which document the method and which the tests hold it
to), at a tenth of their CPU.

A lens with distortion coefficients beyond the eight the kernels model (a thin
prism or a tilted sensor, 12 or 14 coefficients) takes the numpy forms.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .camera_model import CameraModel
from .corners.aot import pose_kernel, read_only
from .corners.lens import Lens
from .corners.pose_layout import (
    COV_OK,
    N_PARAMS,
    NONFINITE,
    P_CLIPPED,
    POSE_OK,
    UNDISTORT_FAILED,
)
from .geometry import FloatArray, Transform
from .pose_covariance import _STEEPEST, _WIDTHS, CornerNoiseModel

#: A pose solution: the pose, its RMS reprojection error (px), its covariance or None.
Solution = tuple[Transform, float, FloatArray | None]

_STEEPEST_RO = np.ascontiguousarray(_STEEPEST, dtype=np.float64)
_WIDTHS_RO = np.ascontiguousarray(_WIDTHS, dtype=np.float64)
_STEEPEST_RO.setflags(write=False)
_WIDTHS_RO.setflags(write=False)


@lru_cache(maxsize=16)
def _params(model: CornerNoiseModel, clipped: bool) -> NDArray[np.float64]:
    """``model`` as the kernel's ``params`` (read-only; cached: a stream has one model)."""
    p = np.array(
        [
            float(model.edge_samples or 0),
            model.edge_px_error_px,
            model.random_floor_px,
            model.prior_dof,
            model.common_per_blur,
            model.common_floor_px,
            model.min_noise_dn,
            model.min_blur_px,
            model.common_per_random,
            model.clipped_px,
            0.0,
        ]
    )
    if p.shape != (N_PARAMS,):  # pose_kernels.py's P_* list and this one disagree
        raise RuntimeError("pose kernel parameters out of step")
    p[P_CLIPPED] = 1.0 if clipped else 0.0
    p.setflags(write=False)
    return p


def beyond_kernels(camera: CameraModel) -> bool:
    """Whether ``camera``'s lens has coefficients the kernels do not model (beyond 8)."""
    return len(camera.D) > 8 and bool(np.any(camera.D[8:]))


def solve(
    corners_px: FloatArray,
    object_points: ArrayLike,
    camera: CameraModel,
    gray: NDArray[np.uint8],
    model: CornerNoiseModel,
    clipped: bool = False,
) -> list[Solution]:
    """Both IPPE solutions of one detection's corners (4, 2), best first, each with its
    covariance (None where degenerate); solutions behind the camera are left out.

    ``gray``: the 8-bit image detection ran on (the corner-noise prior reads it);
    ``clipped``: the sensor's image clips next to the corners (``clipped_near``).

    Raises:
        ValueError: a corner or IPPE's translation is NaN or infinite; ``gray`` is not
            an 8-bit image.
    """
    # The compiled module takes exactly these types (aot.py); anything else would be
    # read as them, not converted.
    if gray.dtype != np.uint8 or gray.ndim != 2:
        msg = f"the pose step reads an 8-bit grey image, got {gray.dtype} {gray.shape}"
        raise ValueError(msg)
    obj = read_only(np.reshape(object_points, (4, 3)), np.float64)
    corners = read_only(np.reshape(corners_px, (4, 2)), np.float64)
    lens = Lens.of(camera)
    R = np.empty((2, 3, 3))
    t = np.empty((2, 3))
    reproj = np.empty(2)
    cov = np.empty((2, 6, 6))
    norm = np.empty((4, 2))
    inputs = (
        read_only(gray, np.uint8),
        corners,
        obj,
        lens.K,
        lens.D,
        lens.code,
        _params(model, clipped),
    )
    kernel = pose_kernel()
    flags = kernel(*inputs, _STEEPEST_RO, _WIDTHS_RO, norm, 0, R, t, reproj, cov)
    if flags & UNDISTORT_FAILED:
        # Far outside the image (or beyond a fisheye's 90 degrees): OpenCV's undistortion,
        # which its EPS criterion iterates to the end, is the one to take.
        norm[:] = camera.normalize(corners)
        flags = kernel(*inputs, _STEEPEST_RO, _WIDTHS_RO, norm, 1, R, t, reproj, cov)
    if flags & NONFINITE:
        msg = "the corners or IPPE's translation hold NaN or infinite values"
        raise ValueError(msg)
    t.setflags(write=False)
    out: list[Solution] = []
    for s in range(2):
        if flags & (POSE_OK << (2 * s)):
            c = cov[s] if flags & (COV_OK << (2 * s)) else None
            out.append((Transform._trusted(R[s], t[s]), float(reproj[s]), c))
    out.sort(key=lambda sol: sol[1])
    return out
