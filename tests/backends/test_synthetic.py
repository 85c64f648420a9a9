"""The synthetic camera: device-like streams, ground truth, emitter capability, determinism."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest

from retrocam.backends.capabilities import EmitterControl
from retrocam.backends.synthetic import SyntheticCamera
from retrocam.errors import ConfigError, EndOfStreamError, UnsupportedError
from retrocam.ir_preprocess import dot_fraction


def test_d435_and_kinect2_look_like_their_devices() -> None:
    with SyntheticCamera(preset="d435", frames=1, speed=0) as cam:
        p = cam.read()
    assert p.color.image.shape == (720, 1280, 3)
    assert p.ir.image.shape == (480, 848)
    assert p.ir.image.dtype == np.uint8
    assert p.ir.model.is_rectified
    with SyntheticCamera(preset="kinect2", frames=1, speed=0) as cam:
        k = cam.read()
    assert k.color.image.shape == (1080, 1920, 3)
    assert k.ir.image.shape == (424, 512)
    assert k.ir.image.dtype == np.uint16
    assert k.skew_ns == -3_000_000
    assert k.emitter_on is None  # a time-of-flight camera has no switchable projector


def test_finite_clip_ends_and_is_deterministic() -> None:
    def grab() -> list[np.ndarray]:
        with SyntheticCamera(preset="d435", frames=2, speed=0, seed=4) as cam:
            out = [p.ir.image for p in cam.pairs()]
            with pytest.raises(EndOfStreamError):
                cam.read()
            return out

    a, b = grab(), grab()
    assert len(a) == 2
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


def render_taking(cam: SyntheticCamera, seconds: float) -> None:
    """Make ``cam.render`` cost ``seconds`` and return one pre-rendered pair: the pacing
    under test must not depend on how fast this machine renders."""
    pair = cam.render(0)

    def render(frame_number: int) -> object:
        time.sleep(seconds)
        stamp = cam.options.start_ns + round(frame_number * 1e9 / cam.fps)
        return replace(pair, color=replace(pair.color, stamp_ns=stamp), seq=frame_number)

    cam.render = render  # type: ignore[method-assign,assignment]


def test_real_time_pacing() -> None:
    # At 2 fps, so that a stall of the machine (200 ms seen in CI) between two reads
    # does not make the camera skip a frame: each period leaves some 495 ms to spare.
    with SyntheticCamera(preset="d435", frames=4, speed=1.0, fps=2.0) as cam:
        render_taking(cam, 0.005)
        assert not cam.can_wait
        cam.read()
        t0 = time.monotonic()
        for _ in range(3):
            cam.read()
        assert cam.stats.dropped_frames == 0  # a 5 ms render keeps up
    # Three 500 ms periods: a read never comes early (a pacer that did not pace takes a
    # few ms), and a period too many (2.0 s) fails too; the 0.45 s over is room for a
    # stall of the machine (200 ms seen in CI).
    assert 1.45 < time.monotonic() - t0 < 1.95


def test_emitter_capability_drives_the_dot_pattern() -> None:
    with SyntheticCamera(preset="d435", frames=6, speed=0) as cam:
        emitter = cam.capability(EmitterControl)
        assert emitter is not None
        assert emitter.get_emitter().mode == "off"
        off = cam.read()
        assert emitter.set_emitter("interleaved", 90).mode == "interleaved"
        frames = [cam.read() for _ in range(4)]
        with pytest.raises(UnsupportedError, match="steps of 30"):
            emitter.set_emitter("on", 100)
        with pytest.raises(UnsupportedError, match="not one of"):
            emitter.set_emitter("strobe")  # type: ignore[arg-type]
    assert off.emitter_on is False
    assert dot_fraction(off.ir.image) < 0.002
    lit = [p.emitter_on for p in frames]
    assert lit in ([True, False, True, False], [False, True, False, True])
    for p in frames:
        assert (dot_fraction(p.ir.image) > 0.02) == p.emitter_on
        assert p.ir.metadata["laser_power_mw"] == (90.0 if p.emitter_on else 0.0)


def test_kinect_has_no_emitter_to_switch() -> None:
    with SyntheticCamera(preset="kinect2", frames=1, speed=0) as cam:
        assert cam.capability(EmitterControl) is None
    # A configuration error, caught when the file is checked, not when the camera opens.
    with pytest.raises(ConfigError, match="no IR projector"):
        SyntheticCamera(preset="kinect2", emitter="on")


def test_truth_is_in_the_colour_frame_and_scene_is_described() -> None:
    with SyntheticCamera(preset="d435", frames=1, speed=0) as cam:
        p = cam.read()
        scene = cam.scene_description()
    assert {t.id for t in p.truth} == {7, 23}
    assert scene["sizes_m"] == {"7": 0.15, "23": 0.10}
    assert all(t.T_color_marker.t[2] > 0.5 for t in p.truth)


def test_a_paced_camera_that_cannot_keep_up_stamps_real_time_and_counts_what_it_missed() -> None:
    # A 50 ms render cannot keep up with 100 fps; a device would not wait either: its
    # frames carry the time they were due, and the frames it never made are counted.
    with SyntheticCamera(preset="d435", fps=100, speed=1.0, frames=100) as cam:
        render_taking(cam, 0.05)
        t0 = time.monotonic()
        pairs = list(cam.pairs(timeout=1.0))
        wall_s = time.monotonic() - t0
        dropped = cam.stats.dropped_frames
    # One second of device time, one render every 50 ms: 20 pairs, a few fewer if the
    # machine stalls (200 ms seen in CI); a camera that rendered every frame would give
    # 100, one that rendered every other slot 10.
    assert 13 <= len(pairs) <= 21
    assert len(pairs) + dropped == 100
    # Stamps follow the clock, not the render rate: about 1 s from first to last, and the
    # last read ends about one render after the last stamp (55 ms typically; room for a
    # stall). Stamped one period apart, as if no frame were missed, they would span 0.2 s.
    span_s = (pairs[-1].stamp_ns - pairs[0].stamp_ns) / 1e9
    assert 0.0 <= wall_s - span_s < 0.5
