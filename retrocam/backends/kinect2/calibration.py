"""Kinect V2 intrinsics and extrinsics, from files (OpenNI2 exposes no calibration).

Sources, first match wins, each stream on its own:

1. ``color_calibration`` / ``ir_calibration``: any camera YAML retrocam reads
   (OpenCV FileStorage, iai_kinect2's files, ROS camera_info YAML);
2. ``calibration``: an iai_kinect2 calibration directory, either the files
   themselves (``calib_color.yaml``, ``calib_ir.yaml``, ``calib_pose.yaml``) or
   kinect2_bridge's data directory with one sub-directory per serial;
3. ``TYPICAL``: typical values of a Kinect V2 (below). Poses are then
   approximate, and a warning says so.

``calib_pose.yaml``'s ``rotation`` and ``translation`` map IR points into the
colour frame (``T_color_ir``), as kinect2_bridge publishes them; the
``T_color_ir`` option overrides them.

The typical values are libfreenect2's defaults for the colour camera (one focal
length, 1081.37 px, principal point at the centre, no distortion) and the
averages that iai_kinect2 users report for the IR camera; a calibrated unit
differs from them by a few pixels, which is a few percent of distance in a pose.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ...camera_model import CameraModel
from ...errors import ConfigError
from ...geometry import Transform
from ..modes import StreamMode
from .options import Kinect2Options

log = logging.getLogger(__name__)

TYPICAL_COLOR = CameraModel.pinhole(1920, 1080, 1081.37, 1081.37, 959.5, 539.5)
TYPICAL_IR = CameraModel.from_coefficients(
    512,
    424,
    np.array([[365.46, 0.0, 257.0], [0.0, 365.46, 205.0], [0.0, 0.0, 1.0]]),
    [0.0905, -0.2693, 0.0, 0.0, 0.0949],
)
#: IR into colour: the colour camera sits about 5.2 cm from the IR camera.
TYPICAL_T_COLOR_IR = Transform(np.eye(3), np.array([-0.052, 0.0, 0.0]))

FILES = {"color": "calib_color.yaml", "ir": "calib_ir.yaml", "pose": "calib_pose.yaml"}


@dataclass(frozen=True)
class Kinect2Calibration:
    """What the camera uses, and where each part came from."""

    color: CameraModel
    ir: CameraModel
    T_color_ir: Transform
    sources: dict[str, str]

    @property
    def approximate(self) -> bool:
        """True when any part is a typical value rather than this unit's calibration."""
        return "typical" in self.sources.values()


def _iai_dir(root: Path, serial: str) -> Path:
    """The directory holding calib_*.yaml: ``root`` itself or ``root/<serial>``."""
    if (root / FILES["color"]).is_file() or (root / FILES["ir"]).is_file():
        return root
    if serial and (root / serial).is_dir():
        return root / serial
    subdirs = (
        sorted(p for p in root.iterdir() if p.is_dir() and (p / FILES["ir"]).is_file())
        if root.is_dir()
        else []
    )
    if not root.is_dir():
        msg = f"calibration: {root} is not a directory"
        raise ConfigError(msg)
    if len(subdirs) == 1 and not serial:
        return subdirs[0]
    have = ", ".join(p.name for p in subdirs) or "no calib_*.yaml files"
    msg = f"calibration: {root} has no calibration for serial {serial or '(unknown)'} (it has: {have})"
    raise ConfigError(msg)


def load_pose(path: Path) -> Transform:
    """``T_color_ir`` from an iai_kinect2 ``calib_pose.yaml``."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    if not fs.isOpened():
        msg = f"{path}: OpenCV cannot parse this FileStorage file"
        raise ConfigError(msg)
    try:
        R = fs.getNode("rotation").mat()
        t = fs.getNode("translation").mat()
    finally:
        fs.release()
    if R is None or t is None or R.shape != (3, 3) or t.size != 3:
        msg = f"{path}: expected a 3x3 rotation and a 3x1 translation"
        raise ConfigError(msg)
    try:
        return Transform(
            np.asarray(R, dtype=np.float64), np.asarray(t, dtype=np.float64).reshape(3)
        )
    except ValueError as exc:
        msg = f"{path}: {exc}"
        raise ConfigError(msg) from None


def fit_to(model: CameraModel, mode: StreamMode, what: str) -> CameraModel:
    """``model`` for the stream's image size: scaled when only the resolution differs.

    Raises:
        ConfigError: the aspect ratios differ (a calibration of another stream).
    """
    if model.size == (mode.width, mode.height):
        return model
    sx, sy = mode.width / model.width, mode.height / model.height
    if abs(sx - sy) > 1e-3:
        msg = (
            f"{what} calibration is {model.width}x{model.height} but the stream is "
            f"{mode.width}x{mode.height}, a different aspect ratio"
        )
        raise ConfigError(msg)
    K = model.K.copy()
    K[0] *= sx
    K[1] *= sy
    log.info(
        "%s calibration scaled from %dx%d to %dx%d", what, *model.size, mode.width, mode.height
    )
    return CameraModel(mode.width, mode.height, K, model.distortion_model, model.D)


def load(
    options: Kinect2Options, serial: str, color_mode: StreamMode, ir_mode: StreamMode, camera: str
) -> Kinect2Calibration:
    """The calibration for a Kinect with ``serial`` streaming the given modes."""
    iai = _iai_dir(Path(options.calibration), serial) if options.calibration else None
    sources: dict[str, str] = {}
    models: dict[str, CameraModel] = {}
    for stream, explicit, typical, mode in (
        ("color", options.color_calibration, TYPICAL_COLOR, color_mode),
        ("ir", options.ir_calibration, TYPICAL_IR, ir_mode),
    ):
        path = explicit or (
            iai / FILES[stream] if iai and (iai / FILES[stream]).is_file() else None
        )
        native = (typical.width, typical.height)
        model = CameraModel.load(path, size=native) if path else typical
        sources[stream] = str(path) if path else "typical"
        models[stream] = fit_to(model, mode, "colour" if stream == "color" else "IR")
    if options.T_color_ir is not None:
        T = options.T_color_ir.transform()
        sources["T_color_ir"] = "T_color_ir option"
    elif iai and (iai / FILES["pose"]).is_file():
        T = load_pose(iai / FILES["pose"])
        sources["T_color_ir"] = str(iai / FILES["pose"])
    else:
        T = TYPICAL_T_COLOR_IR
        sources["T_color_ir"] = "typical"
    cal = Kinect2Calibration(models["color"], models["ir"], T, sources)
    if cal.approximate:
        typical_parts = ", ".join(k for k, v in sources.items() if v == "typical")
        log.warning(
            "%s: no calibration for %s; using typical Kinect V2 values, so poses are approximate "
            "(give calibration: DIR with iai_kinect2's calib_*.yaml)",
            camera,
            typical_parts,
        )
    return cal
