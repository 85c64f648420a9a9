"""``RealSenseCamera``: colour + infrared pairs from a D4xx device or an SDK recording.

The sensors are opened one by one and started into one ``rs.syncer``, as
realsense-ros does, so the same code serves a live camera, a playback device
made from a ``.bag``/``.db3`` file and an ``rs.software_device`` in the tests.
The syncer matches colour and infrared by timestamp; a frameset that holds
only one of them is counted as unpaired.
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections import deque
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyrealsense2 as rs
from numpy.typing import NDArray

from ...corners.aot import luma_kernel, read_only
from ...errors import (
    CameraError,
    DeviceLostError,
    EndOfStreamError,
    RecordingError,
    UnsupportedError,
)
from ...frame_ids import optical_frame
from ...frames import Frame, FramePair, Stream
from ...geometry import Transform
from ..base import Camera, DeviceInfo
from ..liveness import StreamLiveness
from ..pairing import FramePairer
from . import calibration
from .device import DeviceWatch, describe, find_device, hardware_reset, info, load_recording
from .emitter import EmitterJudge, RealSenseEmitter, metadata_emitter_on
from .options import RealSenseOptions
from .profiles import choose

log = logging.getLogger(__name__)

#: YUYV's luma is BT.601's studio range, 16 (black) to 235 (white), as librealsense
#: takes it when it makes BGR: stretched to 0-255, it is the grey of that BGR (within a
#: level or two), whose levels the ``edges`` refinement decodes as sRGB.
_STRETCH = 255.0 / 219.0


def _studio_table() -> NDArray[np.uint8]:
    """Each luma byte stretched, as OpenCV's saturating subtract of 16 and scale by
    ``_STRETCH`` (rounded to nearest) make it: footroom below 16 is black, headroom
    above 235 white."""
    levels = np.arange(256, dtype=np.uint8).reshape(1, 256)
    # (OpenCV takes the scalar; its stubs know arrays only.)
    footless = cv2.subtract(levels, 16)  # type: ignore[call-overload]
    table = np.ascontiguousarray(cv2.convertScaleAbs(footless, alpha=_STRETCH).reshape(256))
    table.setflags(write=False)
    return table


#: The stretch of every luma byte, which ``studio_luma`` (corners/tone_kernels.py) reads
#: each pixel through: the luma out of YUYV and its stretch in one pass, 0.38 ms for
#: 1280x720, where OpenCV's three calls took 0.69 ms.
_STUDIO_TABLE = _studio_table()

#: Single frames in a row, with no frameset of both streams, before the camera pairs
#: colour and IR itself (three of each stream: more than start-up ever gives).
_SINGLES_BEFORE_PAIRING = 6

#: Framesets the syncer may hold before it drops the oldest (realsense-ros uses a few).
SYNCER_QUEUE = 4
_POLL_S = 0.1

_META = rs.frame_metadata_value
_COMMON_METADATA = (("exposure_us", _META.actual_exposure), ("gain", _META.gain_level))
_IR_METADATA = (("laser_power_mw", _META.frame_laser_power), ("sequence_id", _META.sequence_id))


def _metadata(frame: Any, keys: tuple[tuple[str, Any], ...]) -> dict[str, Any]:
    out: dict[str, Any] = {
        "frame_number": int(frame.get_frame_number()),
        "timestamp_domain": str(frame.get_frame_timestamp_domain()).rsplit(".", 1)[-1],
    }
    for name, key in keys:
        if frame.supports_frame_metadata(key):
            out[name] = int(frame.get_frame_metadata(key))
    return out


class RealSenseCamera(Camera):
    """An Intel RealSense D4xx camera (or a recording of one) through pyrealsense2.

    Besides the options, ``device`` may hand over an ``rs.device`` to use instead
    of searching the USB bus: an ``rs.software_device`` in tests, or a device an
    application already holds.
    """

    Options = RealSenseOptions
    url_target = "serial"
    options: RealSenseOptions

    def __init__(self, *args: Any, device: Any = None, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._given_device = device
        self._ctx: Any = None
        self._device: Any = None
        self._recorder: Any = None
        self._playback: Any = None
        self._watch: DeviceWatch | None = None
        self._sensors: list[Any] = []
        self._syncer: Any = None
        self._emitter: RealSenseEmitter | None = None
        self._judge = EmitterJudge(self.options.emitter_image_check)
        self._models: dict[str, Any] = {}
        self._grey = False
        self._T_color_ir = Transform()
        self._info = DeviceInfo("realsense", "Intel RealSense")
        self._last_frame_number: dict[str, int] = {}
        self._pairer = FramePairer(FramePairer.half_period_ns(30.0))
        self._pairing = "syncer"
        self._held: list[tuple[Stream, Frame]] = []
        self._ready: deque[FramePair] = deque()
        self._unpaired_before = (0, 0)
        # One stream: any frameset from the syncer shows the device is alive.
        self._liveness = StreamLiveness(self.name, {"frames": ""}, self.options.lost_after_s)

    # -- description --------------------------------------------------------------------------

    @property
    def can_wait(self) -> bool:
        """Only a recording read as fast as it is consumed (``speed: 0``) can wait."""
        return self.options.file is not None and self.options.speed == 0

    @property
    def info(self) -> DeviceInfo:
        """Model, serial, firmware and link of the open device."""
        return self._info

    @property
    def emitter_disagreements(self) -> int:
        """IR frames whose emitter metadata the image contradicted."""
        return self._judge.disagreements

    @property
    def device_watch(self) -> DeviceWatch | None:
        """Connection tracking of the open device (None for a recording)."""
        return self._watch

    def _capabilities(self) -> tuple[object, ...]:
        return (self._emitter,) if self._emitter is not None else ()

    # -- opening ------------------------------------------------------------------------------

    def _find(self) -> Any:
        opts = self.options
        self._ctx = ctx = rs.context()
        if opts.file is not None:
            device = load_recording(ctx, Path(opts.file), real_time=opts.speed > 0)
            self._playback = device.as_playback()
            return device
        self._watch = DeviceWatch(ctx)
        if self._given_device is not None:
            device = self._given_device
        elif opts.initial_reset:
            device = hardware_reset(ctx, opts.serial)
        else:
            device = find_device(ctx, opts.serial)
        self._watch.watch(device)
        return device

    def _open(self) -> None:
        self._judge = EmitterJudge(self.options.emitter_image_check)
        self._last_frame_number = {}
        try:
            self._open_device()
        except BaseException:
            self._close()
            raise

    def _open_device(self) -> None:
        opts = self.options
        device = self._find()
        if opts.record_to is not None:
            if self._playback is not None:
                msg = f"{self.name}: record_to: a recording cannot be re-recorded through the SDK"
                raise UnsupportedError(msg)
            try:
                device = self._recorder = rs.recorder(str(opts.record_to), device)
            except RuntimeError as exc:
                msg = f"{opts.record_to}: librealsense cannot record there: {exc}"
                raise RecordingError(msg) from None
        self._device = device
        # Colour as grey (YUYV's luma) when only detection reads it; the daemon says
        # whether any output takes colour images before it opens the camera.
        self._grey = self.grey_color(opts.color_format)
        profiles = choose(device, opts, self._grey)
        self._models = {}
        for stream, profile in (("color", profiles.color), ("ir", profiles.ir)):
            try:
                intr = profile.as_video_stream_profile().get_intrinsics()
            except RuntimeError as exc:
                msg = f"{self.name}: the {stream} stream reports no intrinsics: {exc}"
                raise CameraError(msg) from None
            self._models[stream] = calibration.camera_model(intr).model
        try:
            self._T_color_ir = calibration.transform(profiles.ir.get_extrinsics_to(profiles.color))
        except RuntimeError as exc:
            msg = f"{self.name}: no extrinsics between infrared and colour: {exc}"
            raise CameraError(msg) from None
        name = info(device, rs.camera_info.name, "Intel RealSense")
        firmware = info(device, rs.camera_info.firmware_version)
        usb = info(device, rs.camera_info.usb_type_descriptor)
        self._info = DeviceInfo(
            "realsense",
            name,
            info(device, rs.camera_info.serial_number),
            firmware,
            "file" if self._playback is not None else (f"USB {usb}" if usb else ""),
        )
        if profiles.ir_sensor.supports(rs.option.emitter_enabled):
            self._emitter = RealSenseEmitter(
                profiles.ir_sensor, name, firmware, read_only=self._playback is not None
            )
        if self._playback is None:
            self._configure(profiles)
        # The SDK's syncer pairs colour and IR when their stamps share a clock it can
        # match; when it hands out single frames instead, they are paired here.
        self._pairer = FramePairer(FramePairer.half_period_ns(profiles.color.fps()))
        self._pairing = "syncer"
        self._held = []
        self._ready.clear()
        self._unpaired_before = (0, 0)
        self._start(profiles)
        log.info(
            "%s: %s streaming colour %dx%d and infrared %dx%d",
            self.name,
            describe(device) if self._playback is None else f"recording {opts.file}",
            *self._models["color"].size,
            *self._models["ir"].size,
        )

    def _configure(self, profiles: Any) -> None:
        opts = self.options
        cs = profiles.color_sensor
        if cs.supports(rs.option.auto_exposure_priority):
            cs.set_option(rs.option.auto_exposure_priority, 1 if opts.auto_exposure_priority else 0)
        if self._emitter is not None:
            self._emitter.set_emitter(opts.emitter, opts.laser_power_mw)
        elif opts.emitter != "off":
            msg = f"{self.name}: emitter {opts.emitter!r}: this device has no IR projector"
            raise UnsupportedError(msg)

    def _start(self, profiles: Any) -> None:
        self._syncer = rs.syncer(SYNCER_QUEUE)
        by_sensor: dict[int, tuple[Any, list[Any]]] = {}
        for sensor, profile in (
            (profiles.color_sensor, profiles.color),
            (profiles.ir_sensor, profiles.ir),
        ):
            by_sensor.setdefault(id(sensor), (sensor, []))[1].append(profile)
        try:
            for sensor, plist in by_sensor.values():
                sensor.open(plist if len(plist) > 1 else plist[0])
                self._sensors.append(sensor)
            for sensor in self._sensors:
                sensor.start(self._syncer)
        except RuntimeError as exc:
            msg = f"{self.name}: could not start streaming: {exc}"
            raise CameraError(msg) from None
        self._liveness.start()

    def _close(self) -> None:
        for sensor in self._sensors:
            for step in (sensor.stop, sensor.close):
                with contextlib.suppress(RuntimeError):
                    step()
        self._sensors = []
        # Dropping the last reference to a recorder is what finishes its file.
        self._syncer = self._emitter = self._recorder = self._device = self._playback = None
        if self._ctx is not None:
            self._ctx = None
        self._watch = None

    # -- reading ------------------------------------------------------------------------------

    def _read_pair(self, timeout: float | None) -> FramePair | None:
        if self._ready:
            return self._ready.popleft()
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            if self._watch is not None and self._watch.removed:
                msg = f"{self.name}: the RealSense device was disconnected"
                raise DeviceLostError(msg)
            wait_s = (
                _POLL_S if deadline is None else max(0.0, min(_POLL_S, deadline - time.monotonic()))
            )
            try:
                ok, frames = self._syncer.try_wait_for_frames(max(1, int(wait_s * 1000)))
            except RuntimeError as exc:
                msg = f"{self.name}: lost the RealSense stream: {exc}"
                raise DeviceLostError(msg) from None
            now = time.monotonic()
            if ok:
                self._liveness.frame("frames")
                pair = self._pair(frames)
                if pair is not None:
                    return pair
                continue
            if self._playback is not None:
                if self._playback.current_status() == rs.playback_status.stopped:
                    self._end_of_file()
            else:
                self._liveness.check("the RealSense device")
            if deadline is not None and now >= deadline:
                return None

    def _end_of_file(self) -> None:
        if not self.options.loop:
            msg = f"{self.name}: end of {self.options.file}"
            raise EndOfStreamError(msg)
        # Only closing and reopening the sensors plays a file again (seek and restart do not).
        profiles = [(sensor, sensor.get_active_streams()) for sensor in self._sensors]
        for sensor, _ in profiles:
            sensor.stop()
            sensor.close()
        for sensor, active in profiles:
            sensor.open(active if len(active) > 1 else active[0])
        for sensor, _ in profiles:
            sensor.start(self._syncer)
        self._last_frame_number = {}

    def _count_drops(self, stream: str, frame_number: int) -> None:
        last = self._last_frame_number.get(stream)
        if last is not None and frame_number > last + 1:
            self.stats.dropped_frames += frame_number - last - 1
        self._last_frame_number[stream] = frame_number

    def _pair(self, frames: Any) -> FramePair | None:
        color = ir = None
        for f in frames:
            kind = f.get_profile().stream_type()
            if kind == rs.stream.color:
                color = f
            elif kind == rs.stream.infrared:
                ir = f
        for stream, f in (("color", color), ("ir", ir)):
            if f is not None:
                self._count_drops(stream, int(f.get_frame_number()))
        if color is None or ir is None:
            return self._pair_single(color, ir)
        self._syncer_paired()
        host = self.now_ns()
        return FramePair(
            self._color_frame(color, host), self._ir_frame(ir, host), self._T_color_ir, self.name
        )

    def _pair_single(self, color: Any, ir: Any) -> FramePair | None:
        """A frameset with one stream only.

        librealsense's syncer matches colour and IR only when their stamps lie on a
        clock it can compare, such as ``global_time``. A D435 with ``global_time_enabled``
        off stamps ``hardware_clock`` from its power-up, and a recording of it plays
        back the same way: the syncer then hands out every frame alone. After
        ``_SINGLES_BEFORE_PAIRING`` single frames in a row (and no frameset with both)
        the camera pairs colour and IR itself, nearest stamp within half a colour frame
        period, live and from files alike, starting with the singles it held; the log
        says so once. Until then a single frame is a frame the syncer could not pair
        (a start-up frame, a frame whose partner was dropped) and is counted unpaired
        once it is clear that it stays alone.
        """
        if color is None and ir is None:
            return None
        host = self.now_ns()
        stream: Stream = "color" if color is not None else "ir"
        frame = self._color_frame(color, host) if color is not None else self._ir_frame(ir, host)
        if self._pairing == "syncer":
            self._held.append((stream, frame))
            if len(self._held) < _SINGLES_BEFORE_PAIRING:
                return None
            self._pairing = "timestamps"
            log.info(
                "%s: the SDK's syncer hands out single frames (timestamp domain %s); "
                "pairing colour and IR by their timestamps instead",
                self.name,
                frame.metadata.get("timestamp_domain", "unknown"),
            )
            held, self._held = self._held, []
        else:
            held = [(stream, frame)]
        for s, f in held:
            got = self._pairer.push(s, f)
            if got is not None:
                self._ready.append(FramePair(got[0], got[1], self._T_color_ir, self.name))
        self.stats.unpaired_color = self._unpaired_before[0] + self._pairer.stats.unpaired_color
        self.stats.unpaired_ir = self._unpaired_before[1] + self._pairer.stats.unpaired_ir
        return self._ready.popleft() if self._ready else None

    def _syncer_paired(self) -> None:
        """A frameset with both streams: the singles held stay alone, and are counted."""
        for stream, _ in self._held:
            if stream == "color":
                self.stats.unpaired_color += 1
            else:
                self.stats.unpaired_ir += 1
        self._held = []
        self._unpaired_before = (self.stats.unpaired_color, self.stats.unpaired_ir)

    @property
    def pairing(self) -> str:
        """How pairs are formed: ``syncer`` (librealsense's) or ``timestamps`` (here)."""
        return self._pairing

    def _color_frame(self, f: Any, host_ns: int) -> Frame:
        image = np.asanyarray(f.get_data())
        fmt = f.get_profile().format()
        if fmt == rs.format.yuyv:
            # Y0 U Y1 V, two bytes a pixel (pyrealsense2 hands them out as uint16): the
            # luma alone for detection, else BGR.
            vf = f.as_video_frame()
            yuyv = np.ascontiguousarray(image).view(np.uint8)
            yuyv = yuyv.reshape(vf.get_height(), vf.get_width(), 2)
            if self._grey:
                luma = np.empty(yuyv.shape[:2], np.uint8)
                luma_kernel()(read_only(yuyv, np.uint8), _STUDIO_TABLE, luma)
                image = luma
            else:
                image = np.asarray(cv2.cvtColor(yuyv, cv2.COLOR_YUV2BGR_YUY2))
        elif fmt == rs.format.rgb8:
            image = np.asarray(cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        else:
            image = image.copy()
        meta = _metadata(f, _COMMON_METADATA)
        if image.ndim == 2:
            meta["decoded_grey"] = True
        return Frame(
            image,
            round(f.get_timestamp() * 1e6),
            host_ns,
            int(f.get_frame_number()),
            self._models["color"],
            optical_frame(self.name, "color"),
            meta,
        )

    def _ir_frame(self, f: Any, host_ns: int) -> Frame:
        image = np.asanyarray(f.get_data()).copy()
        meta = _metadata(f, _COMMON_METADATA + _IR_METADATA)
        mode = self._emitter.state.mode if self._emitter is not None else None
        verdict = self._judge.judge(metadata_emitter_on(f), image, mode)
        if verdict.on is not None:
            meta["emitter_on"] = verdict.on
            meta["emitter_source"] = verdict.source
        if mode is not None:
            meta["emitter_mode"] = mode
        return Frame(
            image,
            round(f.get_timestamp() * 1e6),
            host_ns,
            int(f.get_frame_number()),
            self._models["ir"],
            optical_frame(self.name, "ir"),
            meta,
        )
