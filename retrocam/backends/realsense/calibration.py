"""RealSense stream intrinsics and extrinsics as retrocam's ``CameraModel`` and ``Transform``.

librealsense names its distortion models differently from OpenCV, and two of
them are not OpenCV models at all. The mapping is exact where it can be:

======================  ==============================================================
rs2 model               CameraModel
======================  ==============================================================
none                    pinhole, zero distortion (Y8 infrared is rectified)
brown_conrady           plumb_bob with the same k1, k2, p1, p2, k3 (same formula)
kannala_brandt4         equidistant k1..k4 (same formula)
any, all coeffs zero    pinhole, zero distortion (most D435 colour streams)
modified_brown_conrady  plumb_bob *fitted* to the SDK's own projection
inverse_brown_conrady   plumb_bob *fitted* to the SDK's own deprojection
ftheta                  plumb_bob *fitted* as above
======================  ==============================================================

"Modified" Brown-Conrady applies the tangential terms to radially distorted
coordinates, and "inverse" Brown-Conrady maps distorted pixels to undistorted
rays, so neither has an OpenCV equivalent with the same numbers. For those the
SDK itself projects (or deprojects) a grid over the image and a plumb_bob model
is fitted to it by linear least squares; the fit's worst residual is logged,
so the approximation is never silent.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
import pyrealsense2 as rs

from ...camera_model import CameraModel
from ...geometry import Transform

log = logging.getLogger(__name__)

#: Worst fit residual (pixels) above which the fitted model is reported as a warning.
FIT_WARN_PX = 0.1
_GRID = (24, 18)


@dataclass(frozen=True)
class ModelConversion:
    """A converted model and how faithful it is.

    Attributes:
        model: the retrocam camera model.
        source_model: the SDK's distortion model name.
        exact: True when no fit was needed.
        max_residual_px: worst disagreement with the SDK's projection over the image (0 when exact).
    """

    model: CameraModel
    source_model: str
    exact: bool
    max_residual_px: float = 0.0


def _camera_matrix(intr: Any) -> np.ndarray:
    return np.array([[intr.fx, 0.0, intr.ppx], [0.0, intr.fy, intr.ppy], [0.0, 0.0, 1.0]])


def _pixel_grid(width: int, height: int) -> np.ndarray:
    u = np.linspace(0.0, width - 1.0, _GRID[0])
    v = np.linspace(0.0, height - 1.0, _GRID[1])
    uu, vv = np.meshgrid(u, v)
    return np.stack([uu.ravel(), vv.ravel()], axis=1)


def _sdk_correspondences(intr: Any) -> tuple[np.ndarray, np.ndarray]:
    """Undistorted normalised points and the distorted pixels the SDK pairs them with."""
    pixels = _pixel_grid(intr.width, intr.height)
    if intr.model == rs.distortion.modified_brown_conrady:
        # The SDK only projects forward with this model; start from rays through a pinhole grid.
        rays = np.column_stack(
            [(pixels[:, 0] - intr.ppx) / intr.fx, (pixels[:, 1] - intr.ppy) / intr.fy]
        )
        projected = np.array(
            [rs.rs2_project_point_to_pixel(intr, [float(x), float(y), 1.0]) for x, y in rays]
        )
        return rays, projected
    points = np.array(
        [rs.rs2_deproject_pixel_to_point(intr, [float(u), float(v)], 1.0) for u, v in pixels]
    )
    return points[:, :2] / points[:, 2:3], pixels


def _fit_plumb_bob(xy: np.ndarray, distorted_px: np.ndarray, intr: Any) -> np.ndarray:
    """k1, k2, p1, p2, k3 such that OpenCV's model maps ``xy`` onto ``distorted_px``."""
    x, y = xy[:, 0], xy[:, 1]
    xd = (distorted_px[:, 0] - intr.ppx) / intr.fx
    yd = (distorted_px[:, 1] - intr.ppy) / intr.fy
    r2 = x * x + y * y
    # Rows: the residual of x and of y, linear in (k1, k2, p1, p2, k3).
    ax = np.column_stack([x * r2, x * r2**2, 2 * x * y, r2 + 2 * x * x, x * r2**3])
    ay = np.column_stack([y * r2, y * r2**2, r2 + 2 * y * y, 2 * x * y, y * r2**3])
    A = np.vstack([ax, ay])
    b = np.concatenate([xd - x, yd - y])
    coeffs, *_ = np.linalg.lstsq(A, b, rcond=None)
    return coeffs


def camera_model(intr: Any) -> ModelConversion:
    """The ``CameraModel`` of an ``rs.intrinsics``; see the module docstring for the mapping."""
    K = _camera_matrix(intr)
    name = str(intr.model).rsplit(".", 1)[-1]
    coeffs = np.asarray(intr.coeffs, dtype=np.float64)
    if intr.model == rs.distortion.none or not np.any(coeffs):
        model = CameraModel(intr.width, intr.height, K, "plumb_bob", np.zeros(5))
        return ModelConversion(model, name, True)
    if intr.model == rs.distortion.brown_conrady:
        model = CameraModel(intr.width, intr.height, K, "plumb_bob", coeffs[:5])
        return ModelConversion(model, name, True)
    if intr.model == rs.distortion.kannala_brandt4:
        model = CameraModel(intr.width, intr.height, K, "equidistant", coeffs[:4])
        return ModelConversion(model, name, True)
    xy, distorted = _sdk_correspondences(intr)
    fitted = CameraModel(
        intr.width, intr.height, K, "plumb_bob", _fit_plumb_bob(xy, distorted, intr)
    )
    ours = fitted.project(np.column_stack([xy, np.ones(len(xy))]))
    residual = float(np.max(np.linalg.norm(ours - distorted, axis=1)))
    level = logging.WARNING if residual > FIT_WARN_PX else logging.INFO
    log.log(
        level,
        "%dx%d stream: %s distortion has no OpenCV equivalent; fitted plumb_bob, "
        "worst residual %.3f px",
        intr.width,
        intr.height,
        name,
        residual,
    )
    return ModelConversion(fitted, name, False, residual)


def transform(extrinsics: Any) -> Transform:
    """``rs.extrinsics`` (column-major rotation, metres) as ``Transform``: ``p_to = R p_from + t``."""
    R = np.asarray(extrinsics.rotation, dtype=np.float64).reshape(3, 3).T
    return Transform(R, np.asarray(extrinsics.translation, dtype=np.float64))


def rs_extrinsics(T: Transform) -> Any:
    """The inverse of ``transform``: a ``Transform`` as ``rs.extrinsics``."""
    ext = rs.extrinsics()
    ext.rotation = [float(v) for v in np.asarray(T.R).T.ravel()]
    ext.translation = [float(v) for v in T.t]
    return ext


def rs_intrinsics(model: CameraModel) -> Any:
    """A pinhole or plumb_bob ``CameraModel`` as ``rs.intrinsics`` (for software devices)."""
    intr = rs.intrinsics()
    intr.width, intr.height = model.width, model.height
    intr.fx, intr.fy = float(model.K[0, 0]), float(model.K[1, 1])
    intr.ppx, intr.ppy = float(model.K[0, 2]), float(model.K[1, 2])
    d = np.zeros(5)
    d[: min(5, len(model.D))] = model.D[:5]
    if model.distortion_model != "plumb_bob" and np.any(model.D):
        msg = f"only plumb_bob models map to rs.intrinsics, not {model.distortion_model}"
        raise ValueError(msg)
    intr.model = rs.distortion.brown_conrady if np.any(d) else rs.distortion.none
    intr.coeffs = [float(v) for v in d]
    return intr
