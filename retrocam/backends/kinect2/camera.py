"""``Kinect2Camera``: IR + colour pairs from a Kinect V2 through OpenNI2 and libfreenect2's driver.

The driver's colour and IR streams are not frame-synchronised and its
timestamps are synthetic (frame index x 33369 us), so the two streams are read
on their own threads and paired by ``FramePairer`` within
``pair_tolerance_ms``; every pair reports its skew. Device timestamps are put
on the host clock by one offset fixed at the first frame, so stamps stay
monotonic and spaced by the device while reading as wall-clock time; their
drift (33369 us a frame is about 1000 ppm off a sensor at exactly 30 fps) is left to
``host_time.py``, which maps them to each pair's host stamp.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal
from urllib.parse import parse_qs, urlparse

from ...errors import (
    BackendUnavailableError,
    CameraError,
    DeviceLostError,
    DeviceNotFoundError,
    EndOfStreamError,
    RecordingError,
    UnsupportedError,
)
from ...frame_ids import optical_frame
from ...frames import Frame, FramePair
from ..base import Camera, DeviceInfo
from ..liveness import StreamLiveness
from ..modes import StreamMode
from ..pairing import FramePairer
from . import calibration, runtime
from .options import Kinect2Options
from .streams import FrameMerger, RawFrame, StreamReader

log = logging.getLogger(__name__)

_PIXEL_FORMATS = {"color": "ONI_PIXEL_FORMAT_RGB888", "ir": "ONI_PIXEL_FORMAT_GRAY16"}


def _sensor(stream: Literal["color", "ir"]) -> Any:
    from openni import openni2

    return openni2.SENSOR_COLOR if stream == "color" else openni2.SENSOR_IR


def _format_name(video_mode: Any) -> str:
    return str(getattr(video_mode.pixelFormat, "name", video_mode.pixelFormat)).rsplit(".", 1)[-1]


def _mode_of(video_mode: Any) -> StreamMode:
    return StreamMode(int(video_mode.resolutionX), int(video_mode.resolutionY), int(video_mode.fps))


def _serial_of(uri: str) -> str:
    return parse_qs(urlparse(uri).query).get("serial", [""])[0]


class Kinect2Camera(Camera):
    """A Kinect V2 (or an ``.oni`` recording) through OpenNI2.

    ``streams`` may map ``color`` / ``ir`` to objects shaped like an OpenNI2
    ``VideoStream`` to use instead of creating them from the device: the tests
    use it to supply the IR stream that OpenNI2's Dummy device lacks.
    """

    Options = Kinect2Options
    url_target = "uri"
    options: Kinect2Options

    def __init__(self, *args: Any, streams: dict[str, Any] | None = None, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._given_streams = dict(streams or {})
        self._owned_streams: list[Any] = []
        self._device: Any = None
        self._readers: dict[str, StreamReader] = {}
        self._merger = FrameMerger(("color", "ir"))
        self._pairer = FramePairer(round(self.options.pair_tolerance_ms * 1e6))
        self._cal: calibration.Kinect2Calibration | None = None
        self._info = DeviceInfo("kinect2", "Kinect V2")
        self._offset_ns: int | None = None
        self._liveness = StreamLiveness(
            self.name, {"color": "colour", "ir": "IR"}, self.options.lost_after_s
        )
        self._flip: dict[str, bool] = {}

    @classmethod
    def unavailable_reason(cls) -> str | None:
        """Why a Kinect cannot be used here (what ``retrocam backends`` shows), None when it can.

        Only looks at files: OpenNI2 is not started for this.
        """
        library = runtime.find_library(runtime.search_dirs())
        if library is None:
            return f"OpenNI2 not found: {runtime.INSTALL_OPENNI2}"
        drivers_dir, drivers = runtime.drivers_of(library)
        if not runtime.has_freenect2(drivers):
            hint = runtime.INSTALL_FREENECT2.format(drivers=drivers_dir)
            return f"OpenNI2 at {library} has no libfreenect2 driver, so no Kinect can be opened: {hint}"
        return None

    # -- description --------------------------------------------------------------------------

    @property
    def can_wait(self) -> bool:
        """Only a recording read as fast as it is consumed (``speed: 0``) can wait."""
        return self.options.file is not None and self.options.speed == 0

    @property
    def info(self) -> DeviceInfo:
        """What was opened."""
        return self._info

    @property
    def calibration(self) -> calibration.Kinect2Calibration | None:
        """The calibration in use (and where each part came from), once open."""
        return self._cal

    @property
    def mirrored(self) -> dict[str, bool]:
        """Per stream, whether images are flipped back because the driver mirrors them."""
        return dict(self._flip)

    # -- opening ------------------------------------------------------------------------------

    def _open(self) -> None:
        try:
            self._open_device()
        except BaseException:
            self._close()
            raise

    def _find_uri(self, rt: runtime.OpenNI2Runtime) -> str:
        opts = self.options
        if opts.uri:
            return opts.uri
        uris = runtime.enumerate_uris()
        kinects = [u for u in uris if u.startswith("freenect2://")]
        if opts.serial:
            kinects = [u for u in kinects if _serial_of(u) == opts.serial]
        if kinects:
            return kinects[0]
        if not rt.has_freenect2:
            msg = (
                f"no Kinect V2: OpenNI2 {rt.version} at {rt.library.parent} has no libfreenect2 "
                f"driver ({rt.freenect2_hint()})"
            )
            raise BackendUnavailableError(msg)
        wanted = f" with serial {opts.serial}" if opts.serial else ""
        msg = f"no Kinect V2{wanted} found; OpenNI2 enumerates: {', '.join(uris) or 'nothing'}"
        msg += self._usb_hint()
        raise DeviceNotFoundError(msg)

    @staticmethod
    def _usb_hint() -> str:
        from ...usb_probe import kinect_problems

        problems = kinect_problems()
        return f" (likely cause: {'; '.join(problems)})" if problems else ""

    def _open_device(self) -> None:
        opts = self.options
        rt = runtime.start(opts.openni2_path)
        is_file = opts.file is not None
        if is_file:
            path = Path(opts.file or "")
            if not path.is_file():
                msg = f"{path}: no such recording"
                raise RecordingError(msg)
            try:
                self._device = runtime.open_file(path)
            except Exception as exc:  # openni's OpenNIError
                msg = f"{path}: OpenNI2 cannot play this file: {exc}"
                raise RecordingError(msg) from None
            uri = str(path)
            self._configure_playback()
        else:
            uri = self._find_uri(rt)
            try:
                self._device = runtime.open_device(uri)
            except Exception as exc:
                msg = f"{self.name}: OpenNI2 could not open {uri}: {exc}{self._usb_hint()}"
                raise CameraError(msg) from None
        dev_info = self._device.get_device_info()
        serial = opts.serial or _serial_of(uri)
        name = (dev_info.name or b"").decode(errors="replace") or "Kinect V2"
        vendor = (dev_info.vendor or b"").decode(errors="replace")
        self._info = DeviceInfo(
            "kinect2", f"{vendor} {name}".strip(), serial, "", "file" if is_file else uri
        )
        names: tuple[Literal["color", "ir"], ...] = ("color", "ir")
        streams: dict[str, Any] = {s: self._stream(s, is_file) for s in names}
        modes = {s: _mode_of(streams[s].get_video_mode()) for s in streams}
        self._cal = calibration.load(opts, serial, modes["color"], modes["ir"], self.name)
        self._flip = {s: self._mirroring(s, streams[s]) for s in streams}
        limits = self._frame_limits(streams) if is_file else {}
        self._merger = FrameMerger(("color", "ir"), lossless=self.can_wait)
        self._pairer = FramePairer(round(opts.pair_tolerance_ms * 1e6))
        self._offset_ns = None
        self._readers = {
            s: StreamReader(
                s,
                streams[s],
                self._merger,
                self._flip[s],
                limits.get(s),
                runtime.wait_ready if streams[s] in self._owned_streams else None,
                clock=self.now_ns,
                grey=s == "color" and self._color_as_grey(),
            )
            for s in names
        }
        try:
            for reader in self._readers.values():
                reader.start()
        except Exception as exc:
            msg = f"{self.name}: could not start the {reader.name} stream: {exc}{self._usb_hint()}"
            raise CameraError(msg) from None
        self._liveness.start()
        log.info(
            "%s: %s streaming colour %s and IR %s",
            self.name,
            uri,
            modes["color"],
            modes["ir"],
        )

    def _color_as_grey(self) -> bool:
        """Whether colour is delivered as grey (``color_format``; for ``auto``, when no
        output takes colour images: ``color_wanted``, set by the daemon before it opens
        the camera). RGB888 to grey directly spares the conversion to BGR (0.23 ms a
        1920x1080 frame) and moves the one to grey (0.8 ms) onto the reading thread."""
        return self.grey_color(self.options.color_format)

    def _configure_playback(self) -> None:
        import ctypes

        from openni import _openni2 as c_api

        # The speed property is a C float; openni's set_speed would pass a double.
        speed = float(self.options.speed) if self.options.speed > 0 else -1.0
        self._device.set_property(c_api.ONI_DEVICE_PROPERTY_PLAYBACK_SPEED, ctypes.c_float(speed))
        self._device.set_property(
            c_api.ONI_DEVICE_PROPERTY_PLAYBACK_REPEAT_ENABLED, c_api.OniBool(int(self.options.loop))
        )

    def _stream(self, stream: Literal["color", "ir"], is_file: bool) -> Any:
        label = "colour" if stream == "color" else "IR"
        if stream in self._given_streams:
            s = self._given_streams[stream]
        else:
            if not self._device.has_sensor(_sensor(stream)):
                msg = f"{self.name}: {self._info.model} has no {label} stream"
                raise UnsupportedError(msg)
            s = self._device.create_stream(_sensor(stream))
            self._owned_streams.append(s)
        if is_file:
            return s  # a recording's mode is what was recorded
        wanted = self.options.mode(stream)
        info = s.get_sensor_info()
        modes = list(info.videoModes) if info is not None else []
        current = s.get_video_mode()
        if _mode_of(current) == wanted and _format_name(current) == _PIXEL_FORMATS[stream]:
            return s
        for vm in modes:
            if _mode_of(vm) == wanted and _format_name(vm) == _PIXEL_FORMATS[stream]:
                try:
                    s.set_video_mode(vm)
                except Exception as exc:
                    msg = f"{self.name}: the driver refused {label} mode {wanted}: {exc}"
                    raise UnsupportedError(msg) from None
                return s
        have = ", ".join(
            sorted(
                {
                    f"{_mode_of(vm)} {_format_name(vm).removeprefix('ONI_PIXEL_FORMAT_')}"
                    for vm in modes
                }
            )
        )
        fmt = _PIXEL_FORMATS[stream].removeprefix("ONI_PIXEL_FORMAT_")
        msg = f"{self.name}: {label} mode {wanted} {fmt} is not available; the device offers: {have or 'nothing'}"
        raise UnsupportedError(msg)

    def _mirroring(self, stream: str, s: Any) -> bool:
        """Whether to flip this stream's images back (True when the driver mirrors them)."""
        setting = self.options.mirrored
        if setting != "auto":
            return setting == "yes"
        try:
            mirrored = bool(s.get_mirroring_enabled())
        except Exception:  # drivers without the property do not mirror
            return False
        if not mirrored:
            return False
        try:
            s.set_mirroring_enabled(False)
            if not s.get_mirroring_enabled():
                log.info(
                    "%s: turned off the driver's mirroring of the %s stream", self.name, stream
                )
                return False
        except Exception:
            log.debug("%s: %s mirroring cannot be turned off", self.name, stream, exc_info=True)
        log.info("%s: the driver mirrors the %s stream; flipping it back", self.name, stream)
        return True

    def _frame_limits(self, streams: Mapping[str, Any]) -> dict[str, int]:
        if self.options.loop:
            return {}
        out = {}
        for name, s in streams.items():
            try:
                out[name] = int(s.get_number_of_frames())
            except Exception:
                log.debug("%s: frame count of %s unknown", self.name, name, exc_info=True)
        return out

    def _close(self) -> None:
        for reader in self._readers.values():
            reader.stop()
        stuck = any(r.stuck for r in self._readers.values())
        self._readers = {}
        if stuck:
            # A thread still inside the driver would crash on a closed stream: leave them open.
            self._owned_streams = []
            self._device = None
            return
        # Streams before their device: OpenNI2 crashes at exit on a stream whose device is gone.
        for stream in self._owned_streams:
            try:
                stream.close()
            except Exception:
                log.debug("%s: closing a stream failed", self.name, exc_info=True)
        self._owned_streams = []
        if self._device is not None:
            try:
                self._device.close()
            except Exception:
                log.debug("%s: closing the device failed", self.name, exc_info=True)
            self._device = None

    # -- reading ------------------------------------------------------------------------------

    def _read_pair(self, timeout: float | None) -> FramePair | None:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            wait = 0.1 if deadline is None else max(0.0, min(0.1, deadline - time.monotonic()))
            try:
                item = self._merger.take(wait)
            except Exception as exc:  # a reader's driver error
                msg = f"{self.name}: the Kinect stopped delivering frames: {exc}{self._usb_hint()}"
                raise DeviceLostError(msg) from None
            if item is not None:
                self._liveness.frame(item.stream)
                pair = self._push(item)
                if pair is not None:
                    return pair
                continue
            if self._readers and all(r.exhausted for r in self._readers.values()):
                msg = f"{self.name}: end of {self.options.file}"
                raise EndOfStreamError(msg)
            # A stream that read a recording's last frame is finished, not silent.
            ended = {s for s, r in self._readers.items() if r.exhausted}
            if self.options.file:
                self._liveness.check("the recording", ignore=ended)
            else:
                self._liveness.check("the Kinect", self._usb_hint, ended)
            if deadline is not None and time.monotonic() >= deadline:
                return None

    def _push(self, raw: RawFrame) -> FramePair | None:
        if self._offset_ns is None:
            self._offset_ns = raw.host_ns - raw.device_us * 1000
        stamp = raw.device_us * 1000 + self._offset_ns
        assert self._cal is not None
        model = self._cal.color if raw.stream == "color" else self._cal.ir
        if (raw.image.shape[1], raw.image.shape[0]) != model.size:
            msg = (
                f"{self.name}: {raw.stream} frame is {raw.image.shape[1]}x{raw.image.shape[0]} "
                f"but the calibration is {model.width}x{model.height}"
            )
            raise CameraError(msg)
        frame = Frame(
            raw.image,
            stamp,
            raw.host_ns,
            raw.index,
            model,
            optical_frame(self.name, raw.stream),
            {
                "frame_number": raw.index,
                "timestamp_domain": "openni2 (driver, placed on the host clock)",
                **({"emitter_on": True, "emitter_source": "model"} if raw.stream == "ir" else {}),
                **({"decoded_grey": True} if raw.stream == "color" and raw.image.ndim == 2 else {}),
            },
        )
        key = raw.host_ns if self.options.pair_clock == "host" else stamp
        before = (self._pairer.stats.unpaired_color, self._pairer.stats.unpaired_ir)
        matched = self._pairer.push(raw.stream, frame, key)
        st = self._pairer.stats
        self.stats.unpaired_color += st.unpaired_color - before[0]
        self.stats.unpaired_ir += st.unpaired_ir - before[1]
        if matched is None:
            return None
        color, ir = matched
        return FramePair(color, ir, self._cal.T_color_ir, self.name)
