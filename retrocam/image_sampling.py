"""Reading an image at sub-pixel points, and the lens mapping between image and ideal pixels.

The ``edges`` corner refinement (corners.py) and the edge-shift measurement
(edge_shift.py) fit straight lines in *ideal* pixels (the camera matrix applied
to undistorted normalised coordinates, where a marker's edges are straight)
and read the image at points mapped back through the lens.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .camera_model import CameraModel
from .geometry import FloatArray


@lru_cache(maxsize=4)
def linear_lut(gamma: float) -> FloatArray:
    """uint8 value to linear light, 0..255, for an encoding ``(v / 255) ** gamma``."""
    return 255.0 * (np.arange(256) / 255.0) ** gamma


def full_scale(img: NDArray[Any], lut: FloatArray | None) -> float:
    """The value a saturated pixel reads, in the units levels are measured in."""
    if lut is not None:
        return float(lut[255])
    if img.dtype == np.uint16:
        return 65535.0
    return float("inf")


class LensMapping:
    """Image pixels to undistorted ("ideal") pixels and back, for one camera model."""

    def __init__(self, camera: CameraModel | None) -> None:
        self.camera = None if camera is None or camera.is_rectified else camera

    def to_ideal(self, px: FloatArray) -> FloatArray:
        if self.camera is None:
            return px
        xy = self.camera.normalize(px)
        return xy @ self.camera.K[:2, :2].T + self.camera.K[:2, 2]

    def to_image(self, ideal: FloatArray) -> FloatArray:
        """Ideal pixels ``(N, 2)`` to image pixels."""
        if self.camera is None:
            return ideal
        K = self.camera.K
        y = (ideal[:, 1] - K[1, 2]) / K[1, 1]
        x = (ideal[:, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
        D = self.camera.D
        if self.camera.distortion_model not in ("plumb_bob", "rational_polynomial"):
            return self.camera.project(np.stack([x, y, np.ones_like(x)], axis=1))
        # OpenCV's Brown-Conrady model, written out: cv2.projectPoints costs ten times more.
        k1, k2, p1, p2, k3 = D[:5]
        k4, k5, k6 = D[5:8] if len(D) >= 8 else (0.0, 0.0, 0.0)
        r2 = x * x + y * y
        radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return np.stack([K[0, 0] * xd + K[0, 1] * yd + K[0, 2], K[1, 1] * yd + K[1, 2]], axis=1)


def sample(img: NDArray[Any], lut: FloatArray | None, px: FloatArray) -> FloatArray:
    """Bilinear samples of ``img`` at image points of any shape ``(..., 2)``.

    Done by hand rather than with ``cv2.remap``: remap rounds its result to the
    image's type (whole grey levels for uint8) and quantises positions to 1/32
    px. ``lut`` (for uint8 images) makes pixel values linear before they are
    interpolated.
    """
    shape = px.shape[:-1]
    px = px.reshape(-1, 2)
    h, w = img.shape[:2]
    x = np.clip(px[:, 0], 0.0, w - 1.001)
    y = np.clip(px[:, 1], 0.0, h - 1.001)
    x0 = x.astype(np.intp)
    y0 = y.astype(np.intp)
    fx = x - x0
    fy = y - y0
    a, b = img[y0, x0], img[y0, x0 + 1]
    c, d = img[y0 + 1, x0], img[y0 + 1, x0 + 1]
    if lut is not None:
        a, b, c, d = lut[a], lut[b], lut[c], lut[d]
    top = a * (1 - fx) + b * fx
    bottom = c * (1 - fx) + d * fx
    return np.asarray(top * (1 - fy) + bottom * fy, dtype=np.float64).reshape(shape)
