"""Sensor presets: the geometry and image formats of the cameras retrocam supports.

The numbers are typical values of the devices (see shared hardware notes), not
any one unit's calibration:

- ``d435``: colour 1280x720 (fx 912 px, small Brown-Conrady distortion), left IR
  imager 848x480 Y8 (fx 424 px, rectified, so zero distortion), colour 15 mm
  beside the IR imager, both hardware-synchronised at 30 fps.
- ``kinect2``: colour 1920x1080 (fx 1060 px), time-of-flight IR 512x424 16-bit
  (fx 365.5 px with the typical radial distortion k1 0.09, k2 -0.27, k3 0.09),
  IR 52 mm beside the colour camera, free-running streams (3 ms skew here).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera_model import CameraModel
from ..geometry import Transform


@dataclass(frozen=True, eq=False)
class SensorPreset:
    """What a synthetic camera of one kind looks like.

    Attributes:
        name: preset name.
        model: device model string reported in ``DeviceInfo``.
        color: colour intrinsics.
        ir: IR intrinsics.
        T_color_ir: IR optical frame into the colour optical frame.
        ir_dtype: ``uint8`` or ``uint16``.
        fps: frame rate.
        skew_ns: IR timestamp minus colour timestamp.
        has_emitter: whether the device has a switchable IR projector.
    """

    name: str
    model: str
    color: CameraModel
    ir: CameraModel
    T_color_ir: Transform
    ir_dtype: type[np.uint8] | type[np.uint16]
    fps: float
    skew_ns: int
    has_emitter: bool


def _deg(angles: list[float]) -> tuple[float, float, float]:
    ax, ay, az = (float(np.radians(a)) for a in angles)
    return ax, ay, az


def _camera_matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def _d435() -> SensorPreset:
    color = CameraModel.from_coefficients(
        1280,
        720,
        _camera_matrix(912.4, 911.8, 645.1, 362.4),
        [0.02, -0.05, 0.0005, -0.0003, 0.01],
    )
    ir = CameraModel.pinhole(848, 480, 423.6, 423.6, 424.2, 239.8)
    T = Transform.from_euler_xyz(_deg([0.08, -0.12, 0.05]), [0.0148, 0.0001, 0.0004])
    return SensorPreset(
        "d435", "Intel RealSense D435 (synthetic)", color, ir, T, np.uint8, 30.0, 0, True
    )


def _kinect2() -> SensorPreset:
    color = CameraModel.from_coefficients(
        1920,
        1080,
        _camera_matrix(1060.7, 1060.2, 962.3, 541.8),
        [0.04, -0.05, 0.0, 0.0, 0.0],
    )
    ir = CameraModel.from_coefficients(
        512, 424, _camera_matrix(365.5, 365.5, 257.2, 208.9), [0.09, -0.27, 0.0, 0.0, 0.09]
    )
    T = Transform.from_euler_xyz(_deg([0.2, 0.1, -0.15]), [-0.0520, 0.0005, 0.0012])
    return SensorPreset(
        "kinect2",
        "Microsoft Kinect V2 (synthetic)",
        color,
        ir,
        T,
        np.uint16,
        30.0,
        3_000_000,
        False,
    )


PRESETS = {"d435": _d435, "kinect2": _kinect2}


def preset(name: str) -> SensorPreset:
    """The preset called ``name`` (``d435`` or ``kinect2``)."""
    try:
        return PRESETS[name]()
    except KeyError:
        msg = f"unknown sensor preset {name!r}; known: {', '.join(PRESETS)}"
        raise ValueError(msg) from None
