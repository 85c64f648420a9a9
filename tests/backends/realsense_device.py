"""A D435 built from ``rs.software_device``: the one place where tests stand in for hardware.

Everything above this boundary is the real pyrealsense2 SDK: sensors, stream
profiles, intrinsics, registered extrinsics, options, per-frame metadata, the
syncer, the recorder and playback. What the SDK cannot supply without a camera
is the firmware, so this helper plays that part: it renders frames of
retrocam's synthetic D435 scene, lights the IR frames with the projector's dot
pattern exactly when the device's own options say the projector is on
(``emitter_enabled``, and every other frame with ``emitter_on_off``), and
stamps per-frame metadata the way the firmware would, or falsely (``metadata=
"inverted"``) or not at all (``metadata="none"``), as some kernels do.

Frames carry timestamps on the host clock in milliseconds (the D435's
``global_time`` domain). librealsense's syncer only matches framesets whose
timestamps lie near the host's clock, so stamps counted from zero would not pair.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterable
from typing import Literal

import cv2
import numpy as np
import pyrealsense2 as rs

from retrocam.backends.base import Camera
from retrocam.backends.capabilities import EmitterControl
from retrocam.backends.realsense.calibration import rs_extrinsics, rs_intrinsics
from retrocam.backends.synthetic import SyntheticCamera
from retrocam.camera_model import CameraModel
from retrocam.errors import FrameTimeoutError
from retrocam.frames import FramePair, MarkerTruth
from tests.backends.scene_cycle import scene_of

Metadata = Literal["truthful", "inverted", "none"]

COLOR_MODES = ((1280, 720, 30), (1920, 1080, 30), (640, 480, 30))
IR_MODES = ((848, 480, 30), (1280, 720, 30), (640, 480, 30))
USB2_COLOR_MODES = ((640, 480, 30), (640, 480, 15))
USB2_IR_MODES = ((640, 480, 30), (480, 270, 30))


def option_range(lo: float, hi: float, step: float, default: float) -> rs.option_range:
    """An ``rs.option_range`` with these values.

    pyrealsense2 2.59's constructor stores its third argument as the default and
    its fourth as the step, whatever its signature says; build it, check, and
    swap if needed, so this keeps working if the binding is fixed.
    """
    r = rs.option_range(lo, hi, step, default)
    if r.step != step:
        r = rs.option_range(lo, hi, default, step)
    assert (r.min, r.max, r.step, r.default) == (lo, hi, step, default)
    return r


def scaled(model: CameraModel, width: int, height: int) -> CameraModel:
    """``model`` for another image size (same field of view)."""
    sx, sy = width / model.width, height / model.height
    K = model.K.copy()
    K[0] *= sx
    K[1] *= sy
    return CameraModel(width, height, K, model.distortion_model, model.D)


class _Renders:
    """Rendered synthetic D435 pairs, cached by (frame index, lit)."""

    def __init__(self, cycle: int, back_and_forth: bool = False) -> None:
        self.cycle = cycle
        self.back_and_forth = back_and_forth
        self._cache: dict[tuple[int, bool], FramePair] = {}
        self._cam = SyntheticCamera("sw", preset="d435", speed=0)
        self.preset = self._cam.preset

    def get(self, n: int, lit: bool) -> FramePair:
        key = (scene_of(n, self.cycle, self.back_and_forth), lit)
        if key not in self._cache:
            with self._cam:
                control = self._cam.capability(EmitterControl)
                assert control is not None
                control.set_emitter("on" if lit else "off")
                self._cache[key] = self._cam.render(key[0])
        return self._cache[key]


_RENDERS: dict[tuple[int, bool], _Renders] = {}


def renders(cycle: int = 4, back_and_forth: bool = False) -> _Renders:
    """The shared render cache (rendering costs about 0.13 s a pair); ``scene_of`` says
    which of the ``cycle`` renders a frame shows."""
    key = (cycle, back_and_forth)
    if key not in _RENDERS:
        _RENDERS[key] = _Renders(cycle, back_and_forth)
    return _RENDERS[key]


class SoftwareD435:
    """A software D435; see the module docstring.

    Args:
        serial, firmware, usb: what ``camera_info`` reports.
        interleave: offer ``emitter_on_off`` (firmware 5.11.3+ on real units).
        projector: offer ``emitter_enabled`` / ``laser_power`` at all (a D415-like unit
            without them when False).
        metadata: per-frame emitter metadata ``truthful``, ``inverted`` or ``none``.
        usb2: offer only the modes a D435 offers on a USB 2 link.
        cycle: distinct rendered scenes before frames repeat.
        back_and_forth: play them back and forth rather than in a loop (``scene_of``).
        clock: ``global`` (host time, the SDK's default) or ``hardware`` (the unit's own
            clock from power-up, with ``global_time_enabled`` off).
    """

    def __init__(
        self,
        *,
        serial: str = "841612070001",
        firmware: str = "5.13.0.50",
        usb: str | None = None,
        interleave: bool = True,
        projector: bool = True,
        metadata: Metadata = "truthful",
        usb2: bool = False,
        cycle: int = 4,
        clock: Literal["global", "hardware"] = "global",
        yuyv: bool = True,
        back_and_forth: bool = False,
    ) -> None:
        self.renders = renders(cycle, back_and_forth)
        p = self.renders.preset
        self.metadata = metadata
        self.frame_number = 0
        self.clock = clock
        # global_time: host milliseconds; hardware_clock: counted from the unit's power-up,
        # as a D435 with global_time_enabled off stamps them (librealsense's syncer then
        # finds no partners and hands out single frames).
        self.t0_ms = time.time() * 1000.0 if clock == "global" else 1000.0
        dev = self.device = rs.software_device()
        dev.register_info(rs.camera_info.name, "Intel RealSense D435")
        dev.register_info(rs.camera_info.serial_number, serial)
        dev.register_info(rs.camera_info.firmware_version, firmware)
        dev.register_info(rs.camera_info.product_line, "D400")
        dev.register_info(rs.camera_info.usb_type_descriptor, usb or ("2.1" if usb2 else "3.2"))
        self.stereo = dev.add_sensor("Stereo Module")
        self.color = dev.add_sensor("RGB Camera")
        uid = iter(range(100))
        self.ir_profiles: dict[tuple[int, int, int], rs.video_stream_profile] = {}
        self.color_profiles: dict[tuple[int, int, int], rs.video_stream_profile] = {}
        self.yuyv_profiles: dict[tuple[int, int, int], rs.video_stream_profile] = {}
        for w, h, fps in USB2_IR_MODES if usb2 else IR_MODES:
            self.ir_profiles[(w, h, fps)] = self._add(
                self.stereo,
                rs.stream.infrared,
                1,
                next(uid),
                (w, h, fps),
                rs.format.y8,
                1,
                scaled(p.ir, w, h),
            )
        for w, h, fps in USB2_COLOR_MODES if usb2 else COLOR_MODES:
            self.color_profiles[(w, h, fps)] = self._add(
                self.color,
                rs.stream.color,
                0,
                next(uid),
                (w, h, fps),
                rs.format.bgr8,
                3,
                scaled(p.color, w, h),
            )
            if yuyv:  # the colour sensor's own format, of which librealsense makes BGR8
                self.yuyv_profiles[(w, h, fps)] = self._add(
                    self.color,
                    rs.stream.color,
                    0,
                    next(uid),
                    (w, h, fps),
                    rs.format.yuyv,
                    2,
                    scaled(p.color, w, h),
                )
        ext = rs_extrinsics(p.T_color_ir)
        for irp in self.ir_profiles.values():
            for cp in (*self.color_profiles.values(), *self.yuyv_profiles.values()):
                irp.register_extrinsics_to(cp, ext)
        self._yuyv: dict[int, np.ndarray] = {}
        if projector:
            self.stereo.add_option(rs.option.emitter_enabled, option_range(0, 2, 1, 1), True)
            self.stereo.add_option(rs.option.laser_power, option_range(0, 360, 30, 150), True)
            if interleave:
                self.stereo.add_option(rs.option.emitter_on_off, option_range(0, 1, 1, 0), True)
        self.color.add_option(rs.option.auto_exposure_priority, option_range(0, 1, 1, 1), True)
        dev.create_matcher(rs.matchers.default)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    @staticmethod
    def _add(sensor, kind, index, uid, mode, fmt, bpp, model):  # type: ignore[no-untyped-def]
        vs = rs.video_stream()
        vs.type, vs.index, vs.uid = kind, index, uid
        vs.width, vs.height, vs.fps = mode
        vs.bpp, vs.fmt = bpp, fmt
        vs.intrinsics = rs_intrinsics(model)
        return rs.video_stream_profile(sensor.add_video_stream(vs))

    # -- the firmware's part ----------------------------------------------------------------

    def option(self, opt: rs.option) -> float:
        return self.stereo.get_option(opt) if self.stereo.supports(opt) else 0.0

    def lit(self, frame_number: int) -> bool:
        """Whether the projector lights frame ``frame_number`` under the current options."""
        if not self.option(rs.option.emitter_enabled):
            return False
        return not self.option(rs.option.emitter_on_off) or frame_number % 2 == 0

    def truth(self, frame_number: int) -> tuple[MarkerTruth, ...]:
        """Ground truth of the frame with that number."""
        return self.renders.get(frame_number, False).truth

    @staticmethod
    def _active(
        profiles: Iterable[rs.video_stream_profile], sensor: rs.sensor
    ) -> rs.video_stream_profile | None:
        active = sensor.get_active_streams()
        if not active:
            return None
        uid = active[0].unique_id()
        return next((p for p in profiles if p.unique_id() == uid), None)

    def feed(self, count: int = 1, *, color: bool = True, ir: bool = True) -> None:
        """Deliver the next ``count`` frame pairs (or only one stream of them)."""
        irp = self._active(self.ir_profiles.values(), self.stereo)
        cp = self._active((*self.color_profiles.values(), *self.yuyv_profiles.values()), self.color)
        as_yuyv = cp is not None and cp.format() == rs.format.yuyv
        for _ in range(count):
            n = self.frame_number
            self.frame_number += 1
            lit = self.lit(n)
            pair = self.renders.get(n, lit)
            ts = self.t0_ms + n * 1000.0 / 30.0
            if ir and irp is not None:
                self._meta(lit, n)
                self._send(self.stereo, irp, pair.ir.image, 1, ts, n)
            if color and cp is not None:
                self.color.set_metadata(rs.frame_metadata_value.actual_exposure, 16000)
                if as_yuyv:
                    self._send(self.color, cp, self.yuyv(pair.color.image, cp), 2, ts + 0.2, n)
                else:
                    self._send(self.color, cp, pair.color.image, 3, ts + 0.2, n)

    def yuyv(self, bgr: np.ndarray, profile: rs.video_stream_profile) -> np.ndarray:
        """``bgr`` at ``profile``'s size as the colour sensor sends it, YUYV (H, W, 2),
        converted once per rendered image (OpenCV's BT.601 conversion)."""
        key = id(bgr)
        out = self._yuyv.get(key)
        if out is None or out.shape[:2] != (profile.height(), profile.width()):
            w, h = profile.width(), profile.height()
            if (bgr.shape[1], bgr.shape[0]) != (w, h):
                bgr = cv2.resize(bgr, (w, h), interpolation=cv2.INTER_AREA)
            out = self._yuyv[key] = np.asarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2YUV_YUY2))
        return out

    def _meta(self, lit: bool, n: int) -> None:
        if self.metadata == "none":
            return
        reported = lit if self.metadata == "truthful" else not lit
        s = self.stereo
        s.set_metadata(rs.frame_metadata_value.frame_emitter_mode, int(reported))
        s.set_metadata(
            rs.frame_metadata_value.frame_laser_power,
            int(self.option(rs.option.laser_power)) if reported else 0,
        )
        s.set_metadata(rs.frame_metadata_value.actual_exposure, 8500)
        if self.option(rs.option.emitter_on_off):
            s.set_metadata(rs.frame_metadata_value.sequence_id, n % 2)

    def _send(
        self,
        sensor: rs.sensor,
        profile: rs.video_stream_profile,
        image: np.ndarray,
        bpp: int,
        ts: float,
        n: int,
    ) -> None:
        w, h = profile.width(), profile.height()
        if (image.shape[1], image.shape[0]) != (w, h):
            image = cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA)
        frame = rs.software_video_frame()
        frame.pixels = np.ascontiguousarray(image)
        frame.stride = w * bpp
        frame.bpp = bpp
        frame.timestamp = ts
        frame.domain = (
            rs.timestamp_domain.global_time
            if self.clock == "global"
            else rs.timestamp_domain.hardware_clock
        )
        frame.frame_number = n
        frame.profile = profile
        sensor.on_video_frame(frame)

    # -- streaming in the background --------------------------------------------------------

    def start(self, fps: float = 30.0) -> SoftwareD435:
        """Feed frames from a thread at ``fps`` until ``stop``."""
        self._stop.clear()

        def run() -> None:
            period = 1.0 / fps
            next_t = time.monotonic()
            while not self._stop.is_set():
                self.feed()
                next_t += period
                self._stop.wait(max(0.0, next_t - time.monotonic()))

        self._thread = threading.Thread(target=run, name="software-d435", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop feeding (like a camera whose cable was pulled)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None


def read_pairs(camera: Camera, count: int, device: SoftwareD435) -> list[FramePair]:
    """Feed and read until ``count`` pairs came out (the syncer never pairs the first frameset)."""
    pairs: list[FramePair] = []
    for _ in range(count * 3 + 4):
        device.feed()
        while len(pairs) < count:
            try:
                pairs.append(camera.read(timeout=0.05))
            except FrameTimeoutError:
                break
        if len(pairs) >= count:
            return pairs
    raise AssertionError(f"only {len(pairs)} of {count} pairs came out")
