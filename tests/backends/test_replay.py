"""Replaying retrocam recordings: exact round trip, pacing, loop, and every way a file can be bad."""

from __future__ import annotations

import itertools
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from retrocam.backends.replay import ReplayCamera
from retrocam.errors import ConfigError, EndOfStreamError, FrameTimeoutError, RecordingError
from retrocam.frames import FramePair
from retrocam.recording import RecordingWriter, WriterOptions
from tests.conftest import synthetic_pairs, write_recording


def replay_all(path: Path, **options: object) -> list[FramePair]:
    with ReplayCamera("cam", source=path, speed=0, **options) as cam:
        return list(cam.pairs())


@pytest.mark.parametrize(("storage", "suffix"), [("none", ".mcap"), ("png", ".mcap"), ("none", "")])
def test_round_trip_is_exact(
    tmp_path: Path, d435_pairs: list[FramePair], storage: str, suffix: str
) -> None:
    path = write_recording(tmp_path / f"rec{suffix}", d435_pairs, WriterOptions.preset(storage))
    got = replay_all(path)
    assert len(got) == len(d435_pairs)
    for a, b in zip(got, d435_pairs, strict=True):
        for fa, fb in ((a.color, b.color), (a.ir, b.ir)):
            assert np.array_equal(fa.image, fb.image)
            assert fa.image.dtype == fb.image.dtype
            assert fa.stamp_ns == fb.stamp_ns
            assert fa.seq == fb.seq
            assert dict(fa.metadata) == dict(fb.metadata)
            assert fa.model.almost_equal(fb.model, atol=0)
        assert a.T_color_ir.almost_equal(b.T_color_ir, atol_m=1e-12, atol_rad=1e-9)
        assert [t.id for t in a.truth] == [t.id for t in b.truth]
        for ta, tb in zip(a.truth, b.truth, strict=True):
            assert ta.T_color_marker.almost_equal(tb.T_color_marker, atol_m=1e-12, atol_rad=1e-9)
            assert ta.size_m == tb.size_m


def test_sixteen_bit_ir_round_trip(tmp_path: Path, kinect2_pairs: list[FramePair]) -> None:
    path = write_recording(tmp_path / "k.mcap", kinect2_pairs, WriterOptions.preset("jpeg"))
    got = replay_all(path)
    assert all(
        np.array_equal(a.ir.image, b.ir.image) for a, b in zip(got, kinect2_pairs, strict=True)
    )
    # The preset stamps IR 3 ms after colour; skew is colour minus IR.
    assert all(
        a.skew_ns == b.skew_ns == -3_000_000 for a, b in zip(got, kinect2_pairs, strict=True)
    )
    # JPEG colour is lossy but close.
    err = np.abs(got[0].color.image.astype(int) - kinect2_pairs[0].color.image.astype(int)).mean()
    assert err < 3.0


def test_sixteen_bit_ir_cannot_be_jpeg(tmp_path: Path, kinect2_pairs: list[FramePair]) -> None:
    with (
        RecordingWriter(tmp_path / "k.mcap", WriterOptions("jpeg", "jpeg")) as w,
        pytest.raises(RecordingError, match="16-bit IR cannot be stored as JPEG"),
    ):
        w.write_pair(kinect2_pairs[0])


def test_scene_description_survives(tmp_path: Path, d435_pairs: list[FramePair]) -> None:
    scene = {"dictionary": "DICT_4X4_50", "sizes_m": {"7": 0.15, "23": 0.1}}
    path = write_recording(tmp_path / "r.mcap", d435_pairs[:2], scene=scene)
    with ReplayCamera("cam", source=path) as cam:
        assert cam.scene_description() == scene
        assert "replay" in cam.info.model
        assert cam.can_wait


@pytest.mark.parametrize("speed", [1.0, 2.0])
def test_pacing_follows_the_recorded_stamps(tmp_path: Path, speed: float) -> None:
    pairs = synthetic_pairs("d435", 7, fps=20.0)
    path = write_recording(tmp_path / "r.mcap", pairs)
    with ReplayCamera("cam", source=path, speed=speed) as cam:
        cam.read()
        t0 = time.monotonic()
        for _ in range(6):
            cam.read()
        elapsed = time.monotonic() - t0
    # Six frame periods of 50 ms, scaled, and never early. The upper bound leaves room for
    # a stall of the machine (200 ms seen in CI); the exact pacing is held on a clock of
    # the test's own below.
    expected = 6 * 0.05 / speed
    assert expected - 0.01 < elapsed < expected + 0.5


class _Clock:
    """A clock whose ``sleep`` moves it on: the pacer's sleeps, without the machine's."""

    def __init__(self) -> None:
        self.now = 1000.0
        self.slept: list[float] = []

    def monotonic(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.slept.append(seconds)
        self.now += seconds


@pytest.mark.parametrize("speed", [1.0, 2.0, 0.5])
def test_pacing_sleeps_the_recorded_periods_scaled_by_speed(
    tmp_path: Path, speed: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    from retrocam.backends import pacing

    pairs = synthetic_pairs("d435", 7, fps=20.0)
    path = write_recording(tmp_path / "r.mcap", pairs)
    clock = _Clock()
    monkeypatch.setattr(pacing, "time", clock)
    with ReplayCamera("cam", source=path, speed=speed) as cam:
        cam.read()  # the first pair is released at once
        assert clock.slept == []
        for _ in range(6):
            cam.read()
    # One sleep per pair, each the 50 ms between recorded stamps over the speed (the
    # decoding takes no time on this clock).
    np.testing.assert_allclose(clock.slept, [0.05 / speed] * 6, rtol=1e-9)


def test_a_long_gap_times_out_then_delivers(tmp_path: Path) -> None:
    pairs = synthetic_pairs("d435", 2, fps=2.0)  # 0.5 s apart
    path = write_recording(tmp_path / "r.mcap", pairs)
    with ReplayCamera("cam", source=path, speed=1.0) as cam:
        cam.read(0.1)
        with pytest.raises(FrameTimeoutError):
            cam.read(0.1)
        assert cam.read(1.0).color.seq == 1
        with pytest.raises(EndOfStreamError):
            cam.read()


def restamped(pairs: list[FramePair], count: int, fps: float) -> list[FramePair]:
    """``count`` pairs cycling through ``pairs``, stamped ``1 / fps`` apart (each stream
    keeps its offset from the first pair): a long recording without rendering each pair.

    Each colour image carries its index in a 16x16 block at its top left (values far
    apart, so that JPEG keeps them apart): no two pairs' images are the same.
    """
    period = round(1e9 / fps)
    first = pairs[0]
    out = []
    for i in range(count):
        p = pairs[i % len(pairs)]
        step = i * period
        image = p.color.image.copy()
        image[:16, :16] = (i * 37) % 256
        color = replace(
            p.color,
            image=image,
            stamp_ns=first.color.stamp_ns + step,
            host_stamp_ns=first.color.host_stamp_ns + step,
            seq=i,
        )
        ir = replace(
            p.ir,
            stamp_ns=first.ir.stamp_ns + step,
            host_stamp_ns=first.ir.host_stamp_ns + step,
            seq=i,
        )
        host = None if first.host_stamp is None else first.host_stamp + step
        out.append(replace(p, color=color, ir=ir, seq=i, host_stamp=host))
    return out


def test_loop_continues_with_evenly_increasing_stamps(
    tmp_path: Path, d435_pairs: list[FramePair]
) -> None:
    # 70 pairs: more than the replay samples to estimate the frame period. The six
    # rendered pairs are cycled with new stamps: what is tested is the stamps.
    pairs = restamped(d435_pairs, 70, fps=60.0)
    path = write_recording(tmp_path / "r.mcap", pairs, WriterOptions("jpeg", "jpeg"))
    with ReplayCamera("cam", source=path, speed=0, loop=True) as cam:
        got = [cam.read() for _ in range(150)]
    stamps = [p.color.stamp_ns for p in got]
    steps = {b - a for a, b in itertools.pairwise(stamps)}
    # Every step, including the two wrap-arounds, is one frame period (to the ns rounding).
    assert max(steps) - min(steps) <= 1
    # The loop starts again at the first pair (its image alone has its marks).
    assert np.array_equal(got[70].color.image, got[0].color.image)
    assert not any(np.array_equal(got[70].color.image, got[i].color.image) for i in range(1, 70))
    assert [p.seq for p in got] == list(range(150))


def test_missing_and_corrupt_files(tmp_path: Path, d435_pairs: list[FramePair]) -> None:
    with pytest.raises(RecordingError, match="no such recording"):
        ReplayCamera(source=tmp_path / "nope.mcap").open()
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not an mcap file" * 100)
    with pytest.raises(RecordingError, match="not a readable recording"):
        ReplayCamera(source=junk).open()
    good = write_recording(tmp_path / "good.mcap", d435_pairs)
    data = good.read_bytes()
    truncated = tmp_path / "truncated.mcap"
    truncated.write_bytes(data[: len(data) // 2])
    # A file cut in half replays the pairs whose chunks are whole, once the loss is accepted.
    with pytest.raises(RecordingError, match="recording damaged after pair"):
        replay_all(truncated)
    recovered = replay_all(truncated, accept_damage=True)
    assert 0 < len(recovered) < len(d435_pairs)
    for got, want in zip(recovered, d435_pairs, strict=False):
        assert np.array_equal(got.ir.image, want.ir.image)
    # MCAP's magic followed by garbage has nothing to recover: one clear error.
    fake = tmp_path / "fake.mcap"
    fake.write_bytes(b"\x89MCAP0\r\n" + b"garbage" * 100)
    with pytest.raises(RecordingError, match="fake.mcap"):
        ReplayCamera(source=fake).open()


def test_bags_without_camera_info_need_calibration_files(
    tmp_path: Path, d435_pairs: list[FramePair]
) -> None:
    from tests.bags import BagBuilder

    path = tmp_path / "noinfo"
    bag = BagBuilder(path, 2)
    for p in d435_pairs[:2]:
        bag.image(
            "/camera/camera/color/image_raw",
            p.color.stamp_ns,
            p.color.stamp_ns,
            "c",
            p.color.image,
            "bgr8",
        )
        bag.image(
            "/camera/camera/infra1/image_rect_raw",
            p.ir.stamp_ns,
            p.ir.stamp_ns,
            "i",
            p.ir.image,
            "mono8",
        )
    bag.close()
    with pytest.raises(
        ConfigError, match="no camera_info for the color stream; give color_calibration"
    ):
        ReplayCamera(source=path).open()
    color_yaml, ir_yaml = tmp_path / "color.yaml", tmp_path / "ir.yaml"
    d435_pairs[0].color.model.save_opencv_yaml(color_yaml)
    ir_yaml.write_text(d435_pairs[0].ir.model.to_ros_yaml())
    with pytest.raises(ConfigError, match="no transform between 'i' and 'c'"):
        ReplayCamera(source=path, color_calibration=color_yaml, ir_calibration=ir_yaml).open()
    got = replay_all(
        path,
        color_calibration=color_yaml,
        ir_calibration=ir_yaml,
        T_color_ir={"translation": [0.015, 0, 0]},
    )
    assert len(got) == 2
    assert got[0].color.model.almost_equal(d435_pairs[0].color.model)


def test_multi_camera_recordings_need_a_camera_choice(
    tmp_path: Path, d435_pairs: list[FramePair], kinect2_pairs: list[FramePair]
) -> None:
    from dataclasses import replace

    path = tmp_path / "two.mcap"
    with RecordingWriter(path) as w:
        for a, b in zip(d435_pairs[:2], kinect2_pairs[:2], strict=True):
            w.write_pair(replace(a, camera_name="front"))
            w.write_pair(replace(b, camera_name="rear"))
    with pytest.raises(RecordingError, match="holds cameras front, rear; choose one"):
        ReplayCamera(source=path).open()
    rear = replay_all(path, camera="rear")
    assert [p.ir.image.dtype.name for p in rear] == ["uint16", "uint16"]
    with pytest.raises(RecordingError, match="camera 'side' is not in this recording"):
        ReplayCamera(source=path, camera="side").open()


def test_writer_refuses_to_overwrite(tmp_path: Path, d435_pairs: list[FramePair]) -> None:
    path = write_recording(tmp_path / "r.mcap", d435_pairs[:1])
    with pytest.raises(RecordingError, match="exists already"):
        RecordingWriter(path).open()


def test_reopening_starts_again_from_the_beginning(
    tmp_path: Path, d435_pairs: list[FramePair]
) -> None:
    path = write_recording(tmp_path / "r.mcap", d435_pairs[:3])
    cam = ReplayCamera("cam", source=path, speed=0, loop=True)
    with cam:
        first = [cam.read().color.stamp_ns for _ in range(5)]
    with cam:
        again = [cam.read().color.stamp_ns for _ in range(5)]
    assert again == first
