"""Camera intrinsics and lens distortion, and the calibration file formats they come in.

A ``CameraModel`` holds an image size, the 3x3 matrix ``K`` and a distortion
model with its coefficients. The model names are those of ROS
``sensor_msgs/CameraInfo``:

- ``plumb_bob``: OpenCV's k1, k2, p1, p2, k3 (fewer coefficients are zero-padded);
- ``rational_polynomial``: k1, k2, p1, p2, k3, k4, k5, k6;
- ``equidistant``: the fisheye model k1..k4 (``cv2.fisheye``);
- ``opencv``: OpenCV's 12- or 14-coefficient vector (thin prism, tilted sensor),
  which ROS has no name for.

A rectified stream (for example RealSense Y8 infrared) is ``plumb_bob`` with all
coefficients zero.

Loaders read OpenCV FileStorage YAML (``camera_matrix`` /
``distortion_coefficients`` as ``!!opencv-matrix``; iai_kinect2's
``cameraMatrix`` / ``distortionCoefficients`` spellings too), ROS camera_info
YAML (the camera_calibration_parsers layout) and ``sensor_msgs/CameraInfo``
messages of ROS 1 or ROS 2.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import ConfigError

FloatArray = NDArray[np.float64]

#: Coefficient counts each distortion model accepts.
DISTORTION_MODELS: dict[str, tuple[int, ...]] = {
    "plumb_bob": (5,),
    "rational_polynomial": (8,),
    "equidistant": (4,),
    "opencv": (12, 14),
}


def _model_for_count(n: int) -> str:
    if n <= 5:
        return "plumb_bob"
    if n == 8:
        return "rational_polynomial"
    if n in (12, 14):
        return "opencv"
    msg = f"{n} distortion coefficients fit no OpenCV distortion model (expected 0-5, 8, 12 or 14)"
    raise ValueError(msg)


#: Bounds of a plausible camera: the largest image side, and focal lengths in pixels
#: (a fisheye of a few hundred pixels is about 100 px; a long lens on a big sensor
#: reaches the tens of thousands).
MAX_SIDE_PX = 32768
MIN_FOCAL_PX = 1.0
MAX_FOCAL_PX = 1e6


@dataclass(frozen=True, eq=False)
class CameraModel:
    """Intrinsics of one camera stream.

    Attributes:
        width: image width in pixels.
        height: image height in pixels.
        K: 3x3 camera matrix (read-only).
        distortion_model: one of ``DISTORTION_MODELS``.
        D: distortion coefficients (read-only), padded to the model's length.
    """

    width: int
    height: int
    K: FloatArray
    distortion_model: str = "plumb_bob"
    D: FloatArray = field(default_factory=lambda: np.zeros(5))

    def __post_init__(self) -> None:
        if not (0 < self.width <= MAX_SIDE_PX and 0 < self.height <= MAX_SIDE_PX):
            msg = (
                f"image size must be 1..{MAX_SIDE_PX} pixels a side, got {self.width}x{self.height}"
            )
            raise ValueError(msg)
        K = np.array(self.K, dtype=np.float64, order="C").reshape(3, 3)
        if not np.all(np.isfinite(K)):
            msg = "the camera matrix holds NaN or infinite values"
            raise ValueError(msg)
        if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]) or K[1, 0] != 0:
            msg = f"not a camera matrix: {K.tolist()}"
            raise ValueError(msg)
        if not (
            MIN_FOCAL_PX <= K[0, 0] <= MAX_FOCAL_PX and MIN_FOCAL_PX <= K[1, 1] <= MAX_FOCAL_PX
        ):
            # A focal length far outside any lens (1e-300 px) validates as a number but
            # turns every projection into infinity.
            msg = (
                f"focal lengths must be {MIN_FOCAL_PX:g}..{MAX_FOCAL_PX:g} px, "
                f"got fx={K[0, 0]:g}, fy={K[1, 1]:g}"
            )
            raise ValueError(msg)
        model = self.distortion_model
        if model not in DISTORTION_MODELS:
            msg = f"unknown distortion model {model!r}; known: {', '.join(DISTORTION_MODELS)}"
            raise ValueError(msg)
        D = np.array(self.D, dtype=np.float64, order="C").reshape(-1)
        want = DISTORTION_MODELS[model]
        if model == "plumb_bob" and len(D) < 5:
            D = np.concatenate([D, np.zeros(5 - len(D))])
        if len(D) not in want:
            msg = f"{model} takes {' or '.join(map(str, want))} coefficients, got {len(D)}"
            raise ValueError(msg)
        if not (np.all(np.isfinite(K)) and np.all(np.isfinite(D))):
            msg = "camera matrix or distortion holds NaN or infinite values"
            raise ValueError(msg)
        K.setflags(write=False)
        D.setflags(write=False)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "D", D)

    # -- construction -------------------------------------------------------------------------

    @classmethod
    def pinhole(
        cls,
        width: int,
        height: int,
        fx: float,
        fy: float | None = None,
        cx: float | None = None,
        cy: float | None = None,
    ) -> CameraModel:
        """A distortion-free model; the principal point defaults to the image centre."""
        fy = fx if fy is None else fy
        cx = (width - 1) / 2.0 if cx is None else cx
        cy = (height - 1) / 2.0 if cy is None else cy
        return cls(width, height, np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=np.float64))

    @classmethod
    def from_coefficients(
        cls, width: int, height: int, K: ArrayLike, D: ArrayLike, model: str | None = None
    ) -> CameraModel:
        """From a camera matrix and coefficients, choosing the model by coefficient count."""
        d = np.asarray(D, dtype=np.float64).reshape(-1)
        return cls(
            width, height, np.asarray(K, dtype=np.float64), model or _model_for_count(len(d)), d
        )

    @classmethod
    def from_camera_info(cls, msg: Any) -> CameraModel:
        """From a ``sensor_msgs/CameraInfo`` message (ROS 2 ``k``/``d`` or ROS 1 ``K``/``D`` fields)."""
        k = getattr(msg, "k", None)
        if k is None:
            k = msg.K
        d = getattr(msg, "d", None)
        if d is None:
            d = msg.D
        d = np.asarray(d, dtype=np.float64).reshape(-1)
        model = str(msg.distortion_model) or _model_for_count(len(d))
        if model == "plumb_bob" and len(d) == 0:
            d = np.zeros(5)
        return cls(
            int(msg.width), int(msg.height), np.asarray(k, dtype=np.float64).reshape(3, 3), model, d
        )

    # -- properties ---------------------------------------------------------------------------

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` in pixels."""
        return (self.width, self.height)

    @property
    def fx(self) -> float:
        """Focal length along x in pixels."""
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        """Focal length along y in pixels."""
        return float(self.K[1, 1])

    @cached_property
    def is_rectified(self) -> bool:
        """True when the lens is a pinhole: every coefficient zero (read once: ``D`` is
        read-only) of a polynomial model. An equidistant lens with zero coefficients is
        the ideal fisheye (``theta_d = theta``), not a pinhole: ``project`` maps it so, and
        so must ``normalize`` and the compiled kernels."""
        return self.distortion_model != "equidistant" and bool(np.all(self.D == 0))

    def projection_matrix(self) -> FloatArray:
        """The 3x4 ``P = [K | 0]`` used for an unrectified monocular camera_info."""
        P = np.zeros((3, 4))
        P[:, :3] = self.K
        return P

    # -- geometry -----------------------------------------------------------------------------

    def project(self, points: ArrayLike) -> FloatArray:
        """Pixel coordinates ``(N, 2)`` of camera-frame points ``(N, 3)`` with z > 0."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 1, 3)
        zero = np.zeros(3)
        if self.distortion_model == "equidistant":
            px, _ = cv2.fisheye.projectPoints(pts, zero, zero, self.K, self.D)
        else:
            px, _ = cv2.projectPoints(pts, zero, zero, self.K, self.D)
        return np.asarray(px, dtype=np.float64).reshape(-1, 2)

    def normalize(self, pixels: ArrayLike) -> FloatArray:
        """Undistorted normalised image coordinates ``(N, 2)`` (``x/z, y/z``) of pixels ``(N, 2)``."""
        px = np.asarray(pixels, dtype=np.float64).reshape(-1, 1, 2)
        if self.is_rectified:
            xy = (px.reshape(-1, 2) - self.K[:2, 2]) / [self.fx, self.fy]
            skew = self.K[0, 1]
            if skew:
                xy[:, 0] -= skew * xy[:, 1] / self.fx
            return xy
        if self.distortion_model == "equidistant":
            out = cv2.fisheye.undistortPoints(px, self.K, self.D)
        else:
            criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
            out = cv2.undistortPoints(px, self.K, self.D, None, None, None, criteria)
        return np.asarray(out, dtype=np.float64).reshape(-1, 2)

    # -- files --------------------------------------------------------------------------------

    @classmethod
    def load(cls, path: str | Path, size: tuple[int, int] | None = None) -> CameraModel:
        """Load a calibration file, telling OpenCV FileStorage YAML from ROS camera_info YAML.

        Args:
            path: the file.
            size: ``(width, height)`` for files that do not store it (iai_kinect2's do not).

        Raises:
            ConfigError: unreadable file, or one that holds no camera calibration.
        """
        import yaml  # here, not at the top: a start that loads no calibration file saves 29 ms

        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8", errors="replace")
        except OSError as exc:
            msg = f"{p}: cannot read calibration file: {exc.strerror or exc}"
            raise ConfigError(msg) from None
        try:
            if text.lstrip().startswith("%YAML:1.") or "!!opencv-matrix" in text:
                return cls._load_opencv(p, size)
            return cls._load_ros(p, text, size)
        except ConfigError:
            raise
        except (
            ValueError,
            KeyError,
            TypeError,
            OverflowError,  # an image_width of .inf
            SystemError,  # OpenCV's FileStorage on a syntax error
            yaml.YAMLError,
            cv2.error,
        ) as exc:
            msg = f"{p}: not a camera calibration file: {str(exc).splitlines()[0]}"
            raise ConfigError(msg) from None

    @classmethod
    def _load_opencv(cls, path: Path, size: tuple[int, int] | None) -> CameraModel:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        if not fs.isOpened():
            msg = f"{path}: OpenCV cannot parse this FileStorage file"
            raise ConfigError(msg)
        try:
            K = _first_mat(fs, "camera_matrix", "cameraMatrix", "K")
            D = _first_mat(fs, "distortion_coefficients", "distortionCoefficients", "D")
            if K is None:
                msg = f"{path}: no camera_matrix (or cameraMatrix) in this file"
                raise ConfigError(msg)
            d = np.zeros(5) if D is None else D.reshape(-1)
            width = _first_int(fs, "image_width", "width")
            height = _first_int(fs, "image_height", "height")
            model_node = fs.getNode("distortion_model")
            model = model_node.string() if not model_node.empty() else None
        finally:
            fs.release()
        width, height = _size_or_error(path, width, height, size)
        if model == "fisheye":
            model = "equidistant"
        return cls.from_coefficients(width, height, K.reshape(3, 3), d, model or None)

    @classmethod
    def _load_ros(cls, path: Path, text: str, size: tuple[int, int] | None) -> CameraModel:
        import yaml

        data = yaml.safe_load(text)
        if not isinstance(data, dict) or "camera_matrix" not in data:
            msg = f"{path}: neither OpenCV FileStorage nor ROS camera_info YAML (no camera_matrix)"
            raise ConfigError(msg)
        K = np.asarray(data["camera_matrix"]["data"], dtype=np.float64).reshape(3, 3)
        dist = data.get("distortion_coefficients") or {"data": []}
        d = np.asarray(dist["data"], dtype=np.float64).reshape(-1)
        width, height = _size_or_error(
            path, data.get("image_width"), data.get("image_height"), size
        )
        model = data.get("distortion_model") or None
        if model == "plumb_bob" and len(d) == 0:
            d = np.zeros(5)
        return cls.from_coefficients(int(width), int(height), K, d, model)

    def to_ros_yaml(self, camera_name: str = "camera") -> str:
        """This model as ROS camera_info YAML (camera_calibration_parsers layout)."""
        import yaml

        def mat(rows: int, cols: int, values: ArrayLike) -> dict[str, Any]:
            return {"rows": rows, "cols": cols, "data": [float(v) for v in np.ravel(values)]}

        data = {
            "image_width": self.width,
            "image_height": self.height,
            "camera_name": camera_name,
            "camera_matrix": mat(3, 3, self.K),
            "distortion_model": self.distortion_model,
            "distortion_coefficients": mat(1, len(self.D), self.D),
            "rectification_matrix": mat(3, 3, np.eye(3)),
            "projection_matrix": mat(3, 4, self.projection_matrix()),
        }
        return yaml.safe_dump(data, sort_keys=False)

    def save_opencv_yaml(self, path: str | Path) -> None:
        """Write this model as OpenCV FileStorage YAML."""
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
        try:
            fs.write("image_width", self.width)
            fs.write("image_height", self.height)
            fs.write("camera_matrix", np.asarray(self.K))
            fs.write("distortion_model", self.distortion_model)
            fs.write("distortion_coefficients", np.asarray(self.D).reshape(1, -1))
        finally:
            fs.release()

    def almost_equal(self, other: CameraModel, atol: float = 1e-9) -> bool:
        """Same size and model, and K and D equal within ``atol``."""
        return (
            self.size == other.size
            and self.distortion_model == other.distortion_model
            and bool(np.allclose(self.K, other.K, atol=atol, rtol=0))
            and self.D.shape == other.D.shape
            and bool(np.allclose(self.D, other.D, atol=atol, rtol=0))
        )

    def __repr__(self) -> str:
        return (
            f"CameraModel({self.width}x{self.height}, fx={self.fx:.2f}, fy={self.fy:.2f}, "
            f"cx={self.K[0, 2]:.2f}, cy={self.K[1, 2]:.2f}, {self.distortion_model})"
        )


def _first_mat(fs: cv2.FileStorage, *names: str) -> FloatArray | None:
    for name in names:
        node = fs.getNode(name)
        if not node.empty():
            mat = node.mat()
            if mat is None:
                msg = f"{name} is not an !!opencv-matrix"
                raise ValueError(msg)
            return np.asarray(mat, dtype=np.float64)
    return None


def _first_int(fs: cv2.FileStorage, *names: str) -> int | None:
    for name in names:
        node = fs.getNode(name)
        if not node.empty():
            return int(node.real())
    return None


def _size_or_error(
    path: Path, width: Any, height: Any, size: tuple[int, int] | None
) -> tuple[int, int]:
    if width is not None and height is not None:
        return int(width), int(height)
    if size is not None:
        return size
    msg = f"{path}: the file stores no image size; give it (width and height) with the file"
    raise ConfigError(msg)
