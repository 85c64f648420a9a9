"""StreamLiveness: first-frame grace, loss after silence, per-stream messages, resets."""

from __future__ import annotations

import pytest

from retrocam.backends.liveness import FIRST_FRAME_GRACE_S, StreamLiveness
from retrocam.errors import DeviceLostError


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now

    def advance(self, s: float) -> None:
        self.now += s


def kinect_like(clock: FakeClock, lost_after_s: float = 0.5) -> StreamLiveness:
    return StreamLiveness("cam", {"color": "colour", "ir": "IR"}, lost_after_s, clock=clock)


def test_before_the_first_frames_the_grace_applies_then_the_device_is_lost() -> None:
    clock = FakeClock()
    live = kinect_like(clock)
    assert live.in_grace and live.allowed_s == FIRST_FRAME_GRACE_S
    clock.advance(FIRST_FRAME_GRACE_S - 0.1)
    live.check("the Kinect")  # far past lost_after_s, still within the grace
    clock.advance(0.2)
    with pytest.raises(DeviceLostError, match=r"^cam: no colour frames from the Kinect for 5\.1 s"):
        live.check("the Kinect")


def test_the_grace_is_never_shorter_than_lost_after_s() -> None:
    clock = FakeClock()
    live = kinect_like(clock, lost_after_s=8.0)
    assert live.allowed_s == 8.0
    clock.advance(7.9)
    live.check("x")
    clock.advance(0.2)
    with pytest.raises(DeviceLostError):
        live.check("x")


def test_the_grace_lasts_until_every_stream_has_delivered() -> None:
    clock = FakeClock()
    live = kinect_like(clock)
    live.frame("color")
    assert live.in_grace
    clock.advance(1.0)
    live.check("x")  # IR quiet for 1 s, colour for 1 s: both within the grace
    live.frame("ir")
    assert not live.in_grace and live.allowed_s == 0.5
    with pytest.raises(DeviceLostError, match=r"no colour frames from x for 1\.0 s$"):
        live.check("x")  # colour's last frame is now older than lost_after_s


def test_silence_after_frames_is_lost_after_lost_after_s_and_a_frame_resets_the_timer() -> None:
    clock = FakeClock()
    live = kinect_like(clock)
    for _ in range(10):
        live.frame("color")
        live.frame("ir")
        clock.advance(0.4)
        live.check("x")  # each stream delivers every 0.4 s, inside 0.5 s
    clock.advance(0.2)
    assert set(live.silent()) == {"color", "ir"}
    live.frame("ir")
    assert set(live.silent()) == {"color"}


def test_the_message_names_each_silent_stream_longest_first_and_how_long() -> None:
    clock = FakeClock()
    live = kinect_like(clock)
    live.frame("color")
    live.frame("ir")
    clock.advance(0.3)
    live.frame("color")
    clock.advance(0.4)
    # Colour keeps coming; IR alone has gone silent.
    with pytest.raises(DeviceLostError) as lost:
        live.check("the Kinect", " (a hint)")
    assert str(lost.value) == "cam: no IR frames from the Kinect for 0.7 s (a hint)"
    clock.advance(0.2)
    with pytest.raises(DeviceLostError) as lost:
        live.check("the Kinect")
    assert (
        str(lost.value)
        == "cam: no IR frames from the Kinect for 0.9 s, nor colour frames for 0.6 s"
    )


def test_ignored_streams_are_not_silent_and_a_hint_is_computed_only_when_lost() -> None:
    clock = FakeClock()
    live = kinect_like(clock)
    live.frame("color")
    live.frame("ir")
    clock.advance(1.0)
    assert list(live.silent(ignore={"ir"})) == ["color"]
    live.check("x", hint=pytest.fail, ignore={"color", "ir"})
    with pytest.raises(DeviceLostError, match=r"for 1\.0 s: probed$"):
        live.check("x", hint=lambda: ": probed", ignore={"ir"})


def test_one_unlabelled_stream_says_no_frames() -> None:
    clock = FakeClock()
    live = StreamLiveness("front", {"frames": ""}, 0.5, clock=clock)
    live.frame("frames")
    clock.advance(0.6)
    with pytest.raises(DeviceLostError) as lost:
        live.check("the RealSense device")
    assert str(lost.value) == "front: no frames from the RealSense device for 0.6 s"


def test_start_resets_the_timers_and_the_grace() -> None:
    clock = FakeClock()
    live = kinect_like(clock)
    live.frame("color")
    live.frame("ir")
    clock.advance(3.0)
    with pytest.raises(DeviceLostError):
        live.check("x")
    live.start()  # the device was reopened
    assert live.in_grace and live.silent() == {}
    clock.advance(FIRST_FRAME_GRACE_S)
    live.check("x")
    live.frame("color")
    live.frame("ir")
    assert not live.in_grace


def test_an_unknown_stream_and_no_streams_are_refused() -> None:
    live = kinect_like(FakeClock())
    with pytest.raises(ValueError, match="unknown stream 'depth'"):
        live.frame("depth")
    with pytest.raises(ValueError, match="at least one stream"):
        StreamLiveness("cam", {}, 0.5)
