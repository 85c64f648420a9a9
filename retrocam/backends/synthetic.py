"""The ``synthetic`` backend: a fake camera that renders a scene live, with ground truth.

It behaves like the device its preset describes (``d435`` or ``kinect2``):
the same image sizes, intrinsics, extrinsics and IR format, stamps on a device
clock, paced in real time (``speed: 1``) or as fast as it can render
(``speed: 0``). The ``d435`` preset models the IR projector and offers the
``EmitterControl`` capability: with the emitter on, a dot pattern lies over the
IR image, and in ``interleaved`` mode every other frame has it.

Frames are rendered deterministically from ``seed`` and the frame number, so a
recording of this camera is reproducible bit for bit.

Host stamps (``stamp_source`` ``"synthetic"``): paced (``speed`` > 0), a
frame's host stamp is the host time at which the simulated sensor took it,
the moment it fell due (the first frame's read, plus its device time since,
divided by ``speed``), so it lines up with real time, TF and other cameras as a
device's would. Unpaced (``speed: 0``) there is no real time to follow, and the
host stamp is the simulated clock itself (``start_ns``, a UNIX-epoch time, plus
the frame's time), which keeps recordings made with ``retrocam simulate``
reproducible.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np

from ..errors import EndOfStreamError, UnsupportedError
from ..frame_ids import optical_frame
from ..frames import Frame, FramePair
from ..schema import check, in_range, non_negative, positive
from ..sim.imaging import render_color, render_ir
from ..sim.scene import Scene, default_scene
from ..sim.sensors import SensorPreset, preset
from .base import Camera, DeviceInfo
from .capabilities import EmitterControl, EmitterMode, EmitterState
from .pacing import Pacer

LASER_POWER_RANGE_MW = (0.0, 360.0, 30.0)


def laser_power(value: float) -> str | None:
    """Check: the D435's grid, 0..360 mW in steps of 30, as the device would refuse otherwise."""
    lo, hi, step = LASER_POWER_RANGE_MW
    if not lo <= value <= hi or abs(value / step - round(value / step)) > 1e-9:
        return f"must be {lo:g}..{hi:g} mW in steps of {step:g}"
    return None


@dataclass(frozen=True)
class SyntheticOptions:
    """Options of the ``synthetic`` backend."""

    preset: Literal["d435", "kinect2"] = field(
        default="d435", metadata={"doc": "the device it renders like: resolutions, IR sensor"}
    )
    frames: int | None = field(
        default=None, metadata={**check(positive), "doc": "pairs, then the end"}
    )
    fps: float | None = field(
        default=None,
        metadata={**check(in_range(0.1, 1000)), "doc": "0.1..1000; default: the preset's"},
    )
    speed: float = field(
        default=1.0, metadata={**check(non_negative), "doc": "1 real time, 0 fastest"}
    )
    seed: int = field(
        default=0,
        metadata={
            **check(in_range(0, 2**32 - 1)),
            "doc": "frames follow from seed and frame number",
        },
    )
    dictionary: str = field(default="DICT_4X4_50", metadata={"doc": "of the markers drawn"})
    emitter: EmitterMode = field(default="off", metadata={"doc": "projector mode at open (d435)"})
    laser_power_mw: float = field(
        default=150.0, metadata={**check(laser_power), "doc": "projector power (d435)"}
    )
    start_ns: int = field(
        default=1_700_000_000_000_000_000, metadata={"doc": "device clock at frame 0"}
    )

    def __post_init__(self) -> None:
        # Only the d435 preset has a projector; checked here so `run --check` sees it.
        if self.emitter != "off" and self.preset != "d435":
            msg = f"emitter: the {self.preset} preset has no IR projector to switch {self.emitter}"
            raise ValueError(msg)


class _SyntheticEmitter(EmitterControl):
    laser_power_range_mw = LASER_POWER_RANGE_MW

    def __init__(self, mode: EmitterMode, power: float) -> None:
        self.state = EmitterState(mode, power)

    def get_emitter(self) -> EmitterState:
        return self.state

    def set_emitter(self, mode: EmitterMode, laser_power_mw: float | None = None) -> EmitterState:
        if mode not in self.modes:
            msg = f"emitter mode {mode!r} is not one of {', '.join(self.modes)}"
            raise UnsupportedError(msg)
        power = self.state.laser_power_mw if laser_power_mw is None else float(laser_power_mw)
        lo, hi, step = LASER_POWER_RANGE_MW
        if power is None or not lo <= power <= hi or abs(power / step - round(power / step)) > 1e-9:
            msg = f"laser_power_mw {power} is not in {lo:g}..{hi:g} mW in steps of {step:g}"
            raise UnsupportedError(msg)
        self.state = EmitterState(mode, power)
        return self.state

    def lit(self, frame_number: int) -> bool:
        mode = self.state.mode
        return mode == "on" or (mode == "interleaved" and frame_number % 2 == 0)


class SyntheticCamera(Camera):
    """Renders the default scene as the chosen sensor would see it."""

    Options = SyntheticOptions
    url_target = "preset"
    options: SyntheticOptions

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.preset: SensorPreset = preset(self.options.preset)
        self.scene: Scene = default_scene(self.options.dictionary)
        self._pacer = Pacer(self.options.speed)
        self._frame_number = 0
        self._started_at: float | None = None
        self._host_at_start = 0  # the host clock when frame 0 fell due (paced)
        self._emitter: _SyntheticEmitter | None = None

    @property
    def fps(self) -> float:
        """Frame rate."""
        return self.options.fps or self.preset.fps

    @property
    def can_wait(self) -> bool:
        """Only when it renders as fast as it is read (``speed: 0``); paced, it is like a device."""
        return self.options.speed == 0

    @property
    def info(self) -> DeviceInfo:
        """A made-up device of the preset's model."""
        return DeviceInfo(
            "synthetic", self.preset.model, f"SYN-{self.options.seed:04d}", "", "synthetic"
        )

    def scene_description(self) -> dict[str, Any]:
        """Dictionary and marker sizes of the rendered scene."""
        return {
            "dictionary": self.scene.dictionary,
            "sizes_m": {str(m.id): m.size_m for m in self.scene.markers},
            "generator": f"synthetic:{self.preset.name}?seed={self.options.seed}",
        }

    def _capabilities(self) -> tuple[object, ...]:
        return (self._emitter,) if self._emitter is not None else ()

    def _open(self) -> None:
        self._frame_number = 0
        self._started_at = None
        self._pacer.reset()
        if self.preset.has_emitter:
            self._emitter = _SyntheticEmitter(self.options.emitter, self.options.laser_power_mw)

    def _close(self) -> None:
        self._emitter = None

    def render(self, frame_number: int) -> FramePair:
        """Pair number ``frame_number``, rendered without pacing."""
        p = self.preset
        period_ns = 1e9 / self.fps
        stamp = self.options.start_ns + round(frame_number * period_ns)
        t_s = frame_number / self.fps
        truth = self.scene.truth_at(t_s)
        rng = np.random.default_rng([self.options.seed, frame_number])
        lit = self._emitter.lit(frame_number) if self._emitter is not None else None
        color_img = render_color(p, truth, self.scene.dictionary, rng, self.options.seed)
        ir_img = render_ir(p, truth, self.scene.dictionary, rng, bool(lit), self.options.seed)
        host = self.now_ns()
        ir_meta: dict[str, Any] = {"frame_number": frame_number}
        if self._emitter is not None:
            state = self._emitter.state
            ir_meta.update(
                emitter_on=bool(lit),
                emitter_source="model",
                emitter_mode=state.mode,
                laser_power_mw=state.laser_power_mw if lit else 0.0,
            )
        color = Frame(
            color_img,
            stamp,
            host,
            frame_number,
            p.color,
            optical_frame(self.name, "color"),
            {"frame_number": frame_number},
        )
        ir = Frame(
            ir_img,
            stamp + p.skew_ns,
            host,
            frame_number,
            p.ir,
            optical_frame(self.name, "ir"),
            ir_meta,
        )
        return FramePair(
            color,
            ir,
            p.T_color_ir,
            self.name,
            frame_number,
            truth,
            host_stamp=stamp,
            stamp_source="synthetic",
        )

    def _read_pair(self, timeout: float | None) -> FramePair | None:
        n = self._frame_number
        if self.options.speed > 0:
            # Like a device, whose sensor runs on its own clock: when rendering falls
            # behind, the frames whose time has passed are never made, and counted.
            now = time.monotonic()
            if self._started_at is None:
                self._started_at = now
                self._host_at_start = self.now_ns()
            due = int((now - self._started_at) * self.options.speed * self.fps)
            if self.options.frames is not None:
                due = min(due, self.options.frames)
            if due > n:
                self.stats.dropped_frames += due - n
                n = due
        if self.options.frames is not None and n >= self.options.frames:
            msg = f"{self.name}: synthetic clip of {self.options.frames} pairs ended"
            raise EndOfStreamError(msg)
        stamp = self.options.start_ns + round(n * 1e9 / self.fps)
        if not self._pacer.wait(stamp, timeout):
            self._frame_number = n
            return None
        self._frame_number = n + 1
        pair = self.render(n)
        if self.options.speed > 0:
            due = self._host_at_start + round(n * 1e9 / self.fps / self.options.speed)
            pair = replace(pair, host_stamp=due)
        return pair
