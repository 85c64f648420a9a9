"""The D4xx IR projector: switching it, and deciding per frame whether it lit the IR image.

Switching (``RealSenseEmitter``) goes through three options of the depth
sensor: ``emitter_enabled`` (0 off, 1 laser), ``laser_power`` (mW, 0-360 in
steps of 30) and ``emitter_on_off`` (the projector toggles every frame; needs
firmware 5.11.3 or newer). Reading back always asks the device.

Per frame (``EmitterJudge``), the SDK's frame metadata says whether the
projector was on (``frame_emitter_mode``, or the older
``frame_laser_power_mode``). That metadata is missing without the kernel
patches or the RSUSB backend, and is reported inverted on some kernels, so it
is cross-checked with ``dot_fraction``, the share of pixels that stand out as
small bright dots. On rendered D435 frames a clean image scores 0.0002 and a
lit one 0.030, so below ``DOTS_OFF`` the image is clearly unlit and above
``DOTS_ON`` clearly lit; between the two the image is undecided and metadata
stands. When a decided image contradicts the metadata, the image wins: what
detection needs to know is whether dots are in the picture (in bright sunlight
the dots wash out and an "on" frame is, for detection, an "off" frame).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
import pyrealsense2 as rs

from ...errors import UnsupportedError
from ...ir_preprocess import dot_fraction
from ..capabilities import EMITTER_MODES, EmitterControl, EmitterMode, EmitterState

log = logging.getLogger(__name__)

#: Firmware that first accepts ``emitter_on_off``.
INTERLEAVE_FIRMWARE = (5, 11, 3)
LASER_POWER_RANGE_MW = (0.0, 360.0, 30.0)
#: ``dot_fraction`` at or below this: the projector did not light the frame.
DOTS_OFF = 0.002
#: ``dot_fraction`` at or above this: it did.
DOTS_ON = 0.008


def firmware_tuple(version: str) -> tuple[int, ...]:
    """``"5.13.0.50"`` as ``(5, 13, 0, 50)``; unparsable parts end the tuple."""
    out = []
    for part in version.split("."):
        if not part.isdigit():
            break
        out.append(int(part))
    return tuple(out)


class RealSenseEmitter(EmitterControl):
    """``EmitterControl`` over a D4xx depth sensor's projector options."""

    laser_power_range_mw = LASER_POWER_RANGE_MW

    def __init__(self, sensor: Any, device_name: str, firmware: str, read_only: bool) -> None:
        self._sensor = sensor
        self._device_name = device_name
        self._firmware = firmware
        self._read_only = read_only
        self._has_power = sensor.supports(rs.option.laser_power)
        self._has_interleave = sensor.supports(rs.option.emitter_on_off)
        self.modes = tuple(m for m in EMITTER_MODES if m != "interleaved" or self._has_interleave)
        #: The state last read from or written to the device (per-frame code reads this).
        self.state = self.get_emitter()

    def _get(self, option: Any) -> float | None:
        return float(self._sensor.get_option(option)) if self._sensor.supports(option) else None

    def get_emitter(self) -> EmitterState:
        """The device's current projector state."""
        enabled = self._get(rs.option.emitter_enabled) or 0.0
        toggling = self._get(rs.option.emitter_on_off) or 0.0
        power = self._get(rs.option.laser_power)
        mode: EmitterMode = "interleaved" if toggling else ("on" if enabled else "off")
        self.state = EmitterState(mode, power)
        return self.state

    def _refuse(self, reason: str) -> None:
        raise UnsupportedError(f"{self._device_name}: {reason}")

    def check(self, mode: EmitterMode, laser_power_mw: float | None) -> None:
        """Raise ``UnsupportedError`` (with the reason) unless ``set_emitter`` can do this."""
        if self._read_only:
            self._refuse("this is a recording; its projector state was fixed when it was made")
        if mode not in EMITTER_MODES:
            self._refuse(f"emitter mode {mode!r} is not one of {', '.join(EMITTER_MODES)}")
        if not self._sensor.supports(rs.option.emitter_enabled):
            self._refuse("this device has no IR projector (no emitter_enabled option)")
        if mode == "interleaved":
            if not self._has_interleave:
                self._refuse(
                    "interleaved mode needs the emitter_on_off option, which this device "
                    f"does not offer (firmware {self._firmware or 'unknown'}; it needs "
                    f"{'.'.join(map(str, INTERLEAVE_FIRMWARE))} or newer)"
                )
            fw = firmware_tuple(self._firmware)
            if fw and fw < INTERLEAVE_FIRMWARE:
                self._refuse(
                    f"interleaved mode needs firmware {'.'.join(map(str, INTERLEAVE_FIRMWARE))} "
                    f"or newer; this device runs {self._firmware}"
                )
        if laser_power_mw is not None:
            if not self._has_power:
                self._refuse("this device has no laser_power option")
            lo, hi, step = LASER_POWER_RANGE_MW
            if not lo <= laser_power_mw <= hi or laser_power_mw % step:
                self._refuse(
                    f"laser power {laser_power_mw:g} mW is not in {lo:g}..{hi:g} mW "
                    f"in steps of {step:g}"
                )

    def set_emitter(self, mode: EmitterMode, laser_power_mw: float | None = None) -> EmitterState:
        """Switch the projector; returns what the device reports afterwards."""
        self.check(mode, laser_power_mw)
        s = self._sensor
        try:
            if self._has_interleave and mode != "interleaved":
                s.set_option(rs.option.emitter_on_off, 0)
            if mode == "off":
                # Power first: setting laser_power switches the projector on.
                if laser_power_mw is not None:
                    s.set_option(rs.option.laser_power, laser_power_mw)
                s.set_option(rs.option.emitter_enabled, 0)
            else:
                s.set_option(rs.option.emitter_enabled, 1)
                if laser_power_mw is not None:
                    s.set_option(rs.option.laser_power, laser_power_mw)
                if mode == "interleaved":
                    s.set_option(rs.option.emitter_on_off, 1)
        except RuntimeError as exc:
            self._refuse(f"the device refused emitter mode {mode!r}: {exc}")
        state = self.get_emitter()
        log.info(
            "%s: emitter %s%s",
            self._device_name,
            state.mode,
            f", {state.laser_power_mw:g} mW" if state.laser_power_mw is not None else "",
        )
        return state


@dataclass(frozen=True)
class EmitterVerdict:
    """Whether the projector lit one IR frame, and how that was decided."""

    on: bool | None
    source: str | None
    metadata_on: bool | None
    dot_fraction: float | None

    @property
    def disagreement(self) -> bool:
        """True when metadata said one thing and the image showed the other."""
        return self.metadata_on is not None and self.on is not None and self.on != self.metadata_on


def metadata_emitter_on(frame: Any) -> bool | None:
    """The projector state a frame's metadata reports, None when it reports none."""
    for key in (
        rs.frame_metadata_value.frame_emitter_mode,
        rs.frame_metadata_value.frame_laser_power_mode,
    ):
        if frame.supports_frame_metadata(key):
            return frame.get_frame_metadata(key) != 0
    return None


class EmitterJudge:
    """Decides per IR frame whether the projector lit it; see the module docstring."""

    def __init__(self, image_check: bool = True) -> None:
        self.image_check = image_check
        self.disagreements = 0
        self.judged = 0

    def judge(
        self, metadata_on: bool | None, image: np.ndarray, mode: EmitterMode | None
    ) -> EmitterVerdict:
        """The verdict for one frame.

        Args:
            metadata_on: what the frame's metadata says, None when it says nothing.
            image: the IR image.
            mode: the projector mode the device was set to, None when unknown (a recording).
        """
        self.judged += 1
        fraction = dot_fraction(image) if self.image_check else None
        image_on: bool | None = None
        if fraction is not None:
            image_on = True if fraction >= DOTS_ON else False if fraction <= DOTS_OFF else None
        if image_on is not None:
            verdict = EmitterVerdict(
                image_on,
                "metadata" if metadata_on == image_on else "image",
                metadata_on,
                fraction,
            )
        elif metadata_on is not None:
            verdict = EmitterVerdict(metadata_on, "metadata", metadata_on, fraction)
        elif mode in ("off", "on"):
            verdict = EmitterVerdict(mode == "on", "mode", None, fraction)
        else:
            verdict = EmitterVerdict(None, None, None, fraction)
        if verdict.disagreement:
            self.disagreements += 1
            if self.disagreements == 1 or self.disagreements % 300 == 0:
                log.warning(
                    "per-frame emitter metadata says %s but the image %s a dot pattern "
                    "(dot fraction %.4f); trusting the image (%d of %d frames so far)",
                    "on" if metadata_on else "off",
                    "shows" if verdict.on else "shows no",
                    fraction or 0.0,
                    self.disagreements,
                    self.judged,
                )
        return verdict
