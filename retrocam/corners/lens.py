"""Image levels in linear light, and the lens mapping between image and ideal pixels.

The ``edges`` corner refinement (refine.py) and the edge-shift measurement
(edge_shift.py) fit straight lines in *ideal* pixels (the camera matrix applied
to undistorted normalised coordinates, where a marker's edges are straight)
and read the image at points mapped back through the lens (imaging_kernels.py).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..camera_model import CameraModel
from ..geometry import FloatArray

#: Lens codes of the compiled kernels (imaging_kernels.py).
LENS_NONE = 0
LENS_BROWN_CONRADY = 1
LENS_EQUIDISTANT = 2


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


@dataclass(frozen=True)
class Lens:
    """A camera model as the compiled kernels take it (imaging_kernels.py).

    Attributes:
        K: the 3x3 camera matrix.
        D: distortion coefficients padded to 8 (Brown-Conrady: k1 k2 p1 p2 k3
            k4 k5 k6; equidistant: k1..k4).
        code: ``LENS_NONE``, ``LENS_BROWN_CONRADY`` or ``LENS_EQUIDISTANT``.
        camera: the model itself (None for ``LENS_NONE``).
    """

    K: FloatArray
    D: FloatArray
    code: int
    camera: CameraModel | None = None

    @classmethod
    def of(cls, camera: CameraModel | None) -> Lens:
        """The lens of ``camera``; None (or no distortion) maps ideal pixels to themselves.

        Cached per model object (a stream keeps its model), most recent 16.
        """
        if camera is None:
            return _NO_LENS
        with _LENSES_LOCK:
            found = _LENSES.get(id(camera))
        if found is not None and found[0] is camera:
            return found[1]
        D = np.zeros(8)
        D[: min(len(camera.D), 8)] = camera.D[:8]
        K = _read_only(np.array(camera.K, dtype=np.float64, order="C"))
        D = _read_only(D)
        if camera.is_rectified:
            lens = cls(K, D, LENS_NONE)
        elif camera.distortion_model == "equidistant":
            lens = cls(K, D, LENS_EQUIDISTANT, camera)
        else:
            lens = cls(K, D, LENS_BROWN_CONRADY, camera)
        with _LENSES_LOCK:
            if len(_LENSES) >= 16:
                del _LENSES[next(iter(_LENSES))]
            _LENSES[id(camera)] = (camera, lens)
        return lens

    def to_ideal(self, px: FloatArray) -> FloatArray:
        """Image pixels ``(N, 2)`` to ideal pixels."""
        if self.camera is None:
            return np.asarray(px, dtype=np.float64)
        xy = self.camera.normalize(px)
        return xy @ self.K[:2, :2].T + self.K[:2, 2]


def _read_only(a: NDArray[Any]) -> NDArray[Any]:
    """``a``, made read-only: the compiled kernels see every lens the same type.

    numba compiles (and caches) one version of a kernel per signature, and an
    array's read-only flag is part of its type; a camera model's matrix is
    read-only, a fresh array is not (warm_up.py).
    """
    a.flags.writeable = False
    return a


_NO_LENS = Lens(_read_only(np.eye(3)), _read_only(np.zeros(8)), LENS_NONE)
#: id(model) to (model, lens): the model is held so that its id is not reused.
_LENSES: dict[int, tuple[CameraModel, Lens]] = {}
_LENSES_LOCK = threading.Lock()
