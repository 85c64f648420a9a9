"""``retrocam view`` against what a careless or unlucky user gives it: geometry at the
edge of the lens model, far-off and non-finite points, a full disk, a signal midway,
a damaged recording, a drawing that fails, and outputs aimed at the recording itself.
Each defect found is pinned here; what held is pinned beside it."""

from __future__ import annotations

import contextlib
import dataclasses
import os
import resource
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import cv2
import numpy as np
import pytest

from retrocam.cli.main import main
from retrocam.errors import RetrocamError
from retrocam.frames import FramePair
from retrocam.geometry import Transform
from retrocam.recording.writer import WriterOptions
from retrocam.view import video as video_module
from retrocam.view.draw import (
    AXES,
    OUTLINE,
    annotated,
    clip_segment,
    draw_overlay,
    ir_shown,
    scaled_px,
)
from retrocam.view.overlay import ImageOverlay, MarkerOverlay, pair_overlays, project_axes
from retrocam.view.sheet import ContactSheet, row_height
from retrocam.view.video import VideoOut, strip_text
from tests.conftest import FAKES, REPO, write_recording
from tests.test_cli import assert_one_line_error, retrocam
from tests.view.test_overlay import _kinect_processor
from tests.view.test_sheet import _blank, _pixel


def _red(image: np.ndarray) -> np.ndarray:
    """Pixels of the x axis's colour."""
    b, g, r = AXES[0]
    return np.all(image == (b, g, r), axis=2)


# -- axes at the edge of what a lens model can say ------------------------------------------------


def test_an_axis_past_the_lens_models_reach_is_not_drawn_the_wrong_way(
    kinect2_pairs: list[FramePair],
) -> None:
    """A 40 cm marker 10 cm in front of a Kinect's colour camera, its origin near the right
    edge: its x axis ends 71 degrees off the optical axis, where the fitted distortion
    polynomial has folded back and maps the end to the far left (x = -6700). Such axes
    are not given, so no line crosses the image; a 5 cm marker at the same place, whose
    ends lie inside the image's reach, still gets its axes, pointing right."""
    model = kinect2_pairs[0].color.model
    T = Transform(t=np.array([0.085, 0.0, 0.1]))
    ends = np.asarray(T @ np.array([[0.0, 0.0, 0.0], [0.2, 0.0, 0.0]]))
    assert model.project(ends)[1, 0] < 0  # the folded projection that drew a line leftwards
    assert project_axes(T, 0.4, model) is None
    small = project_axes(T, 0.05, model)
    assert small is not None and small[1, 0] > small[0, 0] > 1800


def test_an_axis_ending_far_off_the_image_is_drawn_towards_its_end() -> None:
    """An x axis to (1e12, 50): the line runs right from the origin to the image's edge
    (cv2's fixed-point pixels overflowed and drew it leftwards, to x = 0)."""
    axes = np.array([[50.0, 50.0], [1e12, 50.0], [50.0, 10.0], [-3e9, 1e10]])
    marker = MarkerOverlay(3, None, axes, True, ("color",), 1.0)
    drawn = draw_overlay(
        np.zeros((100, 120, 3), np.uint8), ImageOverlay("color", 120, 100, (marker,), "", 0)
    )
    cols = np.flatnonzero(_red(drawn).any(axis=0))
    assert cols.min() >= 48 and cols.max() == 119


def test_clip_segment() -> None:
    """Liang-Barsky against a 100x80 image with the default 8 px margin."""
    a, b = clip_segment(np.array([50.0, 40.0]), np.array([1e12, 40.0]), 100, 80)  # type: ignore[misc]
    assert a.tolist() == [50.0, 40.0] and b == pytest.approx([107.0, 40.0])
    assert clip_segment(np.array([-50.0, -50.0]), np.array([-20.0, 200.0]), 100, 80) is None
    assert clip_segment(np.array([10.0, np.nan]), np.array([20.0, 20.0]), 100, 80) is None
    inside = clip_segment(np.array([1.0, 2.0]), np.array([30.0, 40.0]), 100, 80)
    assert inside is not None and [p.tolist() for p in inside] == [[1.0, 2.0], [30.0, 40.0]]


def test_labels_and_outlines_that_are_not_finite_are_left_out() -> None:
    """A label anchored at NaN made ``round`` raise, which lost the whole pair; now the
    pair is drawn and the finite marker with it."""
    bad = MarkerOverlay(1, None, np.full((4, 2), np.nan), True, ("color",), None)
    corners = np.array([[np.nan, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    bad_corners = MarkerOverlay(2, corners, None, False)
    good = MarkerOverlay(
        3, np.array([[20.0, 20.0], [40.0, 20.0], [40.0, 40.0], [20.0, 40.0]]), None, False
    )
    overlay = ImageOverlay("color", 120, 100, (bad, bad_corners, good), "", 0)
    drawn = draw_overlay(np.zeros((100, 120, 3), np.uint8), overlay)
    assert _pixel(drawn, np.array([40.0, 30.0])) != (0, 0, 0)  # the finite outline
    assert not drawn[:15, :15].any()  # nothing from the non-finite one near the origin


# -- the corners land on the detected corners at any tile size ------------------------------------


@pytest.mark.parametrize("tile_width", [333, 1001, 1919])
def test_kinect_outlines_pass_through_the_corners_at_odd_tile_widths(
    kinect2_pairs: list[FramePair], tile_width: int
) -> None:
    """1920x1080 colour and 512x424 IR, scaled by factors that are no integer fraction
    (the IR tile is up-scaled at 1919): each detected corner's pixel, to the nearest
    pixel, has the outline's colour in both tiles."""
    result = _kinect_processor().process(kinect2_pairs[0])
    assert result.color and result.ir
    height = row_height((1920, 1080), tile_width)
    checked = 0
    frames = (kinect2_pairs[0].color.image, kinect2_pairs[0].ir.image)
    for overlay, image in zip(pair_overlays(result), frames, strict=True):
        drawn = annotated(np.zeros(image.shape[:2], np.uint8), overlay, height, state="")
        scale = (drawn.shape[1] / image.shape[1], height / image.shape[0])
        for m in overlay.markers:
            if m.corners_px is None:
                continue
            for c in scaled_px(m.corners_px, scale):
                assert _pixel(drawn, c) == OUTLINE, (overlay.stream, m.id, tile_width)
                checked += 1
    assert checked >= 12  # two markers in colour, at least one in IR


# -- the words ------------------------------------------------------------------------------------


def test_one_pair_is_one_row_and_one_frame(d435_pairs: list[FramePair]) -> None:
    sheet = ContactSheet("one")
    sheet.add(_blank(d435_pairs[0]))
    assert sheet.summary().startswith("1 row of 1 pair, every pair")
    assert sheet.header_lines()[1].text.startswith("1 pair over 0.000 s, from ")


def test_the_video_strip_says_how_many_markers_it_could_not_fit(
    d435_pairs: list[FramePair],
) -> None:
    """30 markers do not fit on a 1914-pixel strip: it names those that fit, and counts
    the rest, rather than running off the frame."""
    markers = tuple(
        SimpleNamespace(id=k, distance_m=1.0 + k / 100, sources=("color", "ir")) for k in range(30)
    )
    result = dataclasses.replace(_blank(d435_pairs[0]), markers=markers)  # type: ignore[arg-type]
    text = strip_text(result, 0, result.pair.stamp_ns, width=1914)
    assert text.endswith(" more")
    named = text.count("#")
    more = int(text.rsplit("+", 1)[1].split()[0])
    assert named + more == 30 and 5 <= named < 30
    assert "#0 1.00 m rgb+ir" in text
    from retrocam.view.draw import text_size
    from retrocam.view.video import STRIP_FONT

    assert text_size(text, STRIP_FONT)[0] <= 1914 - 12


# -- outputs: never the recording, whole or not at all --------------------------------------------


@pytest.mark.parametrize(
    ("rec", "out", "named"),
    [
        ("bag", "bag/", "bag"),
        ("bag", "bag/x.png", "bag"),
        ("bag", "bag/sub/../x.png", "bag"),
        ("bag/bag_0.mcap", "bag/x.png", "bag"),  # the storage file of the bag
    ],
)
def test_the_sheet_is_never_written_into_a_recording_directory(
    tmp_path: Path, rec: str, out: str, named: str
) -> None:
    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / "sub").mkdir()
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    (bag / "bag_0.mcap").write_bytes(b"")
    before = sorted(bag.rglob("*"))
    proc = retrocam("view", rec, "-o", out, cwd=tmp_path)
    assert_one_line_error(proc, 2, f"is inside the recording {named}; write elsewhere")
    assert sorted(bag.rglob("*")) == before


def test_the_video_is_never_the_recording(tmp_path: Path) -> None:
    (tmp_path / "rec.avi").write_bytes(b"not a video, a recording a user named .avi")
    proc = retrocam("view", "rec.avi", "--video", "./rec.avi", cwd=tmp_path)
    assert_one_line_error(proc, 2, "--video rec.avi: is the recording; choose another name")


def _limited(limit: int) -> Any:
    """A child's preexec: files may grow to ``limit`` bytes (writes past it fail with
    EFBIG, as on a full disk; SIGXFSZ is ignored so the write returns the error)."""

    def preexec() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.RLIM_INFINITY))

    return preexec


def test_a_full_disk_leaves_the_old_sheet_and_no_partial_file(tmp_path: Path) -> None:
    """The Kinect fake's two-row sheet (about 1.2 MB) against a 300 kB limit: one line,
    status 1, the existing sheet of that name untouched, nothing else left."""
    old = tmp_path / "s.png"
    old.write_bytes(b"the sheet of yesterday")
    proc = subprocess.run(
        [sys.executable, "-m", "retrocam", "view", str(FAKES / "kinect2.mcap"), "-o", "s.png",
         "--every", "5"],
        capture_output=True, text=True, cwd=tmp_path, timeout=120, check=False,
        preexec_fn=_limited(300_000), env={**os.environ, "PYTHONDONTWRITEBYTECODE": "1"},
    )  # fmt: skip
    assert_one_line_error(proc, 1, "s.png: cannot write the sheet: File too large")
    assert old.read_bytes() == b"the sheet of yesterday"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.png"]


@contextlib.contextmanager
def _file_size_limit(limit: int) -> Iterator[None]:
    previous = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
        signal.signal(signal.SIGXFSZ, previous)


@pytest.mark.parametrize("suffix", [".mp4", ".avi"])
def test_a_video_cut_short_by_a_full_disk_is_an_error_not_a_file(
    tmp_path: Path, d435_pairs: list[FramePair], suffix: str
) -> None:
    """OpenCV's writer says nothing when a write fails: the video is read back, and one
    that holds fewer frames (or no index) than were written is an error, and removed."""
    noise = np.random.default_rng(1).integers(0, 256, d435_pairs[0].color.image.shape, np.uint8)
    video = VideoOut(tmp_path / f"v{suffix}")
    with _file_size_limit(200_000):
        for seq in range(12):
            r = _blank(d435_pairs[0], seq)
            color = dataclasses.replace(r.pair.color, image=noise)
            video.add(dataclasses.replace(r, pair=dataclasses.replace(r.pair, color=color)), seq)
        with pytest.raises(
            RetrocamError, match=r"the video was not written \(\w+ of its 12 frames read back"
        ):
            video.close()
    assert not video.written and list(tmp_path.iterdir()) == []


def test_a_video_is_published_whole(tmp_path: Path, d435_pairs: list[FramePair]) -> None:
    """While frames are written only the partial file exists; after close, only the video."""
    video = VideoOut(tmp_path / "v.mp4")
    for seq in range(10):
        video.add(_blank(d435_pairs[0], seq), seq)
    assert [p.name for p in tmp_path.iterdir()] == [".v.partial.mp4"]
    video.close()
    assert [p.name for p in tmp_path.iterdir()] == ["v.mp4"] and video.written


# -- how a run ends -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def long_recording(tmp_path_factory: pytest.TempPathFactory, d435_pairs: list[FramePair]) -> Path:
    """80 D435 pairs at 30 fps (two rendered pairs repeated, colour as JPEG): a few
    seconds of replay on the shared 2-core machine."""
    pairs = []
    t0, h0 = d435_pairs[0].color.stamp_ns, d435_pairs[0].color.host_stamp_ns
    for k in range(80):
        p = d435_pairs[k % 2]
        step = t0 + k * 33_333_333 - p.color.stamp_ns  # device clock
        host = h0 + k * 33_333_333 - p.color.host_stamp_ns  # host clock: the log order
        c = dataclasses.replace(
            p.color, stamp_ns=p.color.stamp_ns + step, host_stamp_ns=p.color.host_stamp_ns + host
        )
        i = dataclasses.replace(
            p.ir, stamp_ns=p.ir.stamp_ns + step, host_stamp_ns=p.ir.host_stamp_ns + host
        )
        pairs.append(dataclasses.replace(p, color=c, ir=i, seq=k, host_stamp=None))
    path = tmp_path_factory.mktemp("long") / "long.mcap"
    return write_recording(path, pairs, WriterOptions.preset("jpeg"))


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_midway_writes_what_was_read_and_says_so(
    tmp_path: Path, long_recording: Path, signum: int
) -> None:
    """Stopped after its first pairs: exit 130, the sheet and the video of the pairs read
    so far, whole, the command's line saying the run was stopped, nothing partial."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "retrocam", "view", str(long_recording), "-o", "s.png",
         "--video", "v.mp4"],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    deadline = time.monotonic() + 60
    while not (tmp_path / ".v.partial.mp4").exists():  # 8 frames drawn: the video opened
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.02)
    proc.send_signal(signum)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    line = out.splitlines()[0]
    assert line.startswith("s.png: ") and "(stopped by a signal after " in line
    pairs = int(line.split("stopped by a signal after ")[1].split()[0])
    assert 8 <= pairs < 80, out + err
    assert cv2.imread(str(tmp_path / "s.png")) is not None
    assert out.splitlines()[1].startswith(f"v.mp4 ({pairs} frames")
    assert video_module.frames_in(tmp_path / "v.mp4") == pairs
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.png", "v.mp4"]


def _sheet_headers(monkeypatch: pytest.MonkeyPatch) -> list[list[str]]:
    """The header lines of every sheet written, captured as it is written."""
    seen: list[list[str]] = []
    write = ContactSheet.write

    def spy(self: ContactSheet, path: Path) -> Any:
        seen.append([line.text for line in self.header_lines()])
        return write(self, path)

    monkeypatch.setattr(ContactSheet, "write", spy)
    return seen


def test_a_damaged_recording_says_so_on_the_sheet(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The D435 fake cut at two thirds: the header says where it was damaged (the log's
    error line is gone once the sheet is all that is left)."""
    data = (FAKES / "d435.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    headers = _sheet_headers(monkeypatch)
    monkeypatch.chdir(tmp_path)
    assert main(["view", str(cut), "-o", "cut.png", "--accept-damage"]) == 0
    (head,) = headers
    assert head[1].startswith("recording damaged after pair 10: an unknown number of pairs lost")


def test_a_pair_that_cannot_be_drawn_ends_the_run_with_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """A drawing bug on the fourth pair: the sheet of the pairs before it is written and
    says so, no video is left, one error line and status 1 (it was a log line per pair
    and status 0, with a sheet that did not say it missed pairs)."""
    real = video_module.video_frame

    def flaky(result: Any, index: int, t0_ns: int, height: int) -> Any:
        if index == 3:
            raise ValueError("a bug")
        return real(result, index, t0_ns, height)

    monkeypatch.setattr(video_module, "video_frame", flaky)
    headers = _sheet_headers(monkeypatch)
    monkeypatch.chdir(tmp_path)
    status = main(["view", str(FAKES / "kinect2.mcap"), "-o", "k.png", "--video", "k.mp4"])
    err = capsys.readouterr().err
    assert status == 1
    errors = [line for line in err.splitlines() if line.startswith("retrocam: error:")]
    assert errors == ["retrocam: error: pair 3 could not be drawn: ValueError('a bug')"]
    assert headers[0][1].startswith("stopped after 3 pairs: pair 3 could not be drawn")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["k.png"]


def test_the_repository_fakes_are_left_alone() -> None:
    """The tests above wrote nowhere near the recordings they read."""
    assert not list(FAKES.glob(".*partial*")) and not list(REPO.glob("*-sheet.png"))


def test_a_video_that_fails_at_the_end_leaves_the_whole_sheet(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The video reads back short at close (a full disk): every pair is on the sheet, whose
    header does not say it stopped; the video is not left; one error line, status 1."""
    monkeypatch.setattr(video_module, "frames_in", lambda path: 3)
    headers = _sheet_headers(monkeypatch)
    monkeypatch.chdir(tmp_path)
    status = main(["view", str(FAKES / "kinect2.mcap"), "-o", "k.png", "--video", "k.avi"])
    out, err = capsys.readouterr()
    assert status == 1
    assert out.splitlines() == ["k.png: 10 rows of 10 pairs, every pair"]
    assert [line for line in err.splitlines() if line.startswith("retrocam: error:")] == [
        "retrocam: error: k.avi: the video was not written (3 of its 10 frames read back; "
        "is the disk full?)"
    ]
    assert not any("stopped" in line for line in headers[0])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["k.png"]


@pytest.mark.parametrize("value", [0, 65535])
def test_a_constant_16_bit_ir_image_says_so(kinect2_pairs: list[FramePair], value: int) -> None:
    """All zeros (a sensor that sent nothing) and all 65535 (saturated through) come out
    of the tone map plain black and plain white, as a dark or a glaring room would: the
    state line says the raw image held one value."""
    pair = kinect2_pairs[0]
    flat = dataclasses.replace(pair.ir, image=np.full_like(pair.ir.image, value))
    result = _kinect_processor().process(dataclasses.replace(pair, ir=flat))
    _, overlay = pair_overlays(result)
    image, state = ir_shown(result, overlay)
    assert state == f"tone map: percentile 1-99.99 % · raw IR all {value}"
    assert int(image.min()) == int(image.max()) == (0 if value == 0 else 255)
    # A real image does not get the note.
    real = _kinect_processor().process(pair)
    assert "raw IR all" not in ir_shown(real, pair_overlays(real)[1])[1]


def test_the_panel_shows_the_pose_replay_publishes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every pair of the Kinect fake: each marker's xyz and rpy on the panel are the
    position and rotation ``retrocam replay --json`` publishes for it (after fusion and
    the stage chain), to the panel's printed precision (1 mm, 0.1 degree)."""
    import json

    from retrocam.view import sheet as sheet_module
    from retrocam.view.panel import rpy_deg

    proc = retrocam("replay", "--json", str(FAKES / "kinect2.mcap"))
    assert proc.returncode == 0, proc.stderr
    published = {
        (msg["seq"], m["id"]): m
        for msg in map(json.loads, proc.stdout.splitlines())
        for m in msg["markers"]
    }
    panels: dict[int, list[str]] = {}
    real = sheet_module.pair_lines

    def spy(result: Any, index: int, t0_ns: int) -> Any:
        lines = real(result, index, t0_ns)
        panels[result.pair.seq] = [line.text for line in lines]
        return lines

    monkeypatch.setattr(sheet_module, "pair_lines", spy)
    monkeypatch.chdir(tmp_path)
    assert main(["view", str(FAKES / "kinect2.mcap"), "-o", "k.png"]) == 0
    assert len(panels) == 10
    checked = 0
    for seq, lines in panels.items():
        for k, line in enumerate(lines):
            if not line.startswith("#") or "not published" in line:
                continue
            mid = int(line[1:].split()[0])
            m = published[(seq, mid)]
            xyz = [float(v) for v in lines[k + 1].split()[1:4]]
            rpy = [float(v) for v in lines[k + 2].split()[1:4]]
            assert xyz == pytest.approx(m["t"], abs=0.0005 + 1e-6), (seq, mid)
            want = rpy_deg(Transform.from_quat(m["q"]).R)
            assert rpy == pytest.approx(want, abs=0.05 + 0.002), (seq, mid)
            assert f"{m['distance']:.3f} m" in line
            checked += 1
    assert checked == len(published) == 20
    # No "-0.0": a value that rounds to zero is printed unsigned-zero.
    assert not any(
        "-0.0 " in line or line.endswith("-0.0 deg") for ls in panels.values() for line in ls
    )


def test_a_bag_without_camera_info_is_viewed_with_calibrations_from_c(
    tmp_path: Path, d435_pairs: list[FramePair]
) -> None:
    """A realsense-ros bag of bare images: the error says where view takes calibrations
    (replay's own hint names options view has no flag for), and a replay camera in -c
    that gives them makes the bag viewable."""
    from tests.bags import BagBuilder

    bag = BagBuilder(tmp_path / "bare", 2)
    for p in d435_pairs[:2]:
        c, i = p.color, p.ir
        bag.image("/camera/camera/color/image_raw", c.stamp_ns, c.stamp_ns, "c", c.image, "bgr8")
        bag.image(
            "/camera/camera/infra1/image_rect_raw", i.stamp_ns, i.stamp_ns, "i", i.image, "mono8"
        )
    bag.close()
    proc = retrocam("view", "bare", "-o", "b.png", cwd=tmp_path)
    assert_one_line_error(
        proc, 2, "give color_calibration: FILE (OpenCV or ROS camera YAML); for retrocam view, in a "
        "replay camera of a -c CONFIG file"
    )  # fmt: skip
    d435_pairs[0].color.model.save_opencv_yaml(tmp_path / "color.yaml")
    (tmp_path / "ir.yaml").write_text(d435_pairs[0].ir.model.to_ros_yaml())
    t = [float(v) for v in d435_pairs[0].T_color_ir.t]
    (tmp_path / "c.yaml").write_text(
        "cameras:\n  front:\n    backend: replay\n    source: bare\n"
        "    color_calibration: color.yaml\n    ir_calibration: ir.yaml\n"
        f"    T_color_ir: {{translation: {t}}}\n"
        "markers: {sizes_m: {23: 0.10}}\n"
    )
    proc = retrocam("view", "bare", "-o", "b.png", "-c", "c.yaml", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines() == ["b.png: 2 rows of 2 pairs, every pair"]
    assert cv2.imread(str(tmp_path / "b.png")) is not None


def test_a_two_camera_recording_asks_for_camera(
    tmp_path: Path, d435_pairs: list[FramePair], kinect2_pairs: list[FramePair]
) -> None:
    from retrocam.recording.writer import RecordingWriter

    with RecordingWriter(tmp_path / "two.mcap") as w:
        for a, b in zip(d435_pairs[:1], kinect2_pairs[:1], strict=True):
            w.write_pair(dataclasses.replace(a, camera_name="front"))
            w.write_pair(dataclasses.replace(b, camera_name="rear"))
    proc = retrocam("view", "two.mcap", cwd=tmp_path)
    assert_one_line_error(
        proc, 1, "two.mcap: this recording holds cameras front, rear; choose one with --camera NAME"
    )
    proc = retrocam("view", "two.mcap", "--camera", "side", cwd=tmp_path)
    assert_one_line_error(proc, 1, "camera 'side' is not in this recording (it holds front, rear)")
    proc = retrocam("view", "two.mcap", "--camera", "rear", cwd=tmp_path)
    assert proc.stdout.startswith("two-sheet.png: 1 row of 1 pair, every pair"), proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["two-sheet.png", "two.mcap"]


def test_a_header_of_many_markers_wraps_within_the_sheet(d435_pairs: list[FramePair]) -> None:
    """30 marker ids seen (a wall of markers): the header names each, in lines that fit
    the sheet; before, one line ran 2,700 pixels off a 1,389-pixel sheet."""
    from retrocam.view.draw import text_size
    from retrocam.view.sheet import GAP, HEADER_FONT, wrapped

    sheet = ContactSheet("wall")
    sheet.add(_blank(d435_pairs[0]))
    sheet.ids = dict.fromkeys(range(30), 1)
    sheet.with_markers = 1
    width = sheet.render().shape[1]
    lines = wrapped(sheet.header_lines(), width - 2 * (GAP + 4), HEADER_FONT)
    ids = [line.text for line in lines if "#" in line.text]
    assert len(ids) >= 2
    assert all(text_size(t, HEADER_FONT)[0] <= width - 2 * (GAP + 4) for t in ids)
    text = " ".join(ids)
    assert all(f"#{k} in 1" in text for k in range(30))


@pytest.mark.parametrize("corner", [(2.0, 1.0), (150.0, 60.0)])
def test_a_label_at_the_image_edge_stays_on_the_image(corner: tuple[float, float]) -> None:
    """A marker touching the top edge, and one at the right edge: the label is drawn
    (below the corner, or moved in) instead of above or beyond the image, where it was
    lost. White text on black: its pixels are the only ones bright in all channels."""
    x, y = corner
    quad = np.array([[x, y], [x + 28, y], [x + 28, y + 28], [x, y + 28]])
    marker = MarkerOverlay(3, quad, None, True, ("color",), 1.234)
    drawn = draw_overlay(
        np.zeros((120, 180, 3), np.uint8), ImageOverlay("color", 180, 120, (marker,), "", 0)
    )
    text = np.all(drawn > 120, axis=2)
    assert text.sum() > 40
    cols = np.flatnonzero(text.any(axis=0))
    assert cols.max() < 179


def test_large_tiles_lower_the_row_cap_to_fit_the_sheet(d435_pairs: list[FramePair]) -> None:
    """--rows 48 --tile-width 1920 of D435 pairs: rows of 1086 pixels, 48 of them a
    52,000-pixel sheet of 0.7 GB. The cap drops to the 15 that fit 16384 pixels, the
    header says so, and the sheet spans the recording as before."""
    from retrocam.view.sheet import MAX_SHEET_HEIGHT

    sheet = ContactSheet("big", max_rows=48, tile_width=1920)
    small = [_blank(d435_pairs[0], k) for k in range(40)]
    for r in small:
        sheet.add(r)
    height = row_height((1280, 720), 1920)
    assert sheet.row_cap == MAX_SHEET_HEIGHT // (height + 6) == 15
    assert 8 <= len(sheet.rows) <= 15 and sheet.rows[0][0] == 0
    assert len(sheet.rows) * (height + 6) <= MAX_SHEET_HEIGHT
    assert "(at most 15 rows;" in sheet.header_lines()[-1].text
    # The default tiles keep the cap asked for.
    default = ContactSheet("d", max_rows=48)
    default.add(small[0])
    assert default.row_cap == 48


@pytest.mark.parametrize(
    ("suffix", "step_s", "fps"), [(".avi", 2.0, 1.0), (".mp4", 2.0, 0.5), (".mp4", 1e-6, 1000.0)]
)
def test_a_video_rate_its_container_cannot_hold_is_brought_into_range(
    tmp_path: Path, d435_pairs: list[FramePair], suffix: str, step_s: float, fps: float
) -> None:
    """Pairs 2 s apart (``--every 60`` of 30 fps) in an .avi: OpenCV's MJPG writer refuses
    0.5 fps and the whole video was lost; it is written at 1 fps. An .mp4 holds 0.5 fps.
    Stamps a microsecond apart (a million fps, which mp4v refuses): 1000 fps."""
    video = VideoOut(tmp_path / f"v{suffix}")
    for seq in range(3):
        video.add(_blank(d435_pairs[0], seq, stamp_step_ns=round(step_s * 1e9)), seq)
    video.close()
    assert video.written and video.frames == 3
    assert video.rate_fps == pytest.approx(1 / step_s, rel=0.05)  # stamps of 1 us: 1.024 us
    assert video.fps == pytest.approx(fps)
    assert video_module.frames_in(video.path) == 3


def test_the_command_says_when_the_video_is_not_real_time(
    tmp_path: Path, long_recording: Path
) -> None:
    proc = retrocam("view", str(long_recording), "--every", "40", "--video", "v.avi", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines()[1] == (
        "v.avi (2 frames, 1.0 fps, not the recording's 0.75: it does not play in real time)"
    )


def test_a_panel_of_30_markers_counts_the_lines_it_cuts(monkeypatch: pytest.MonkeyPatch) -> None:
    """90 lines (30 published markers) in a 270-pixel row: the last line drawn says how
    many lines are not shown, as lines (the note said "... 78 more", read as markers)."""
    from retrocam.view import panel as panel_module
    from retrocam.view.panel import Line, text_panel

    drawn: list[str] = []
    real = panel_module.put_text

    def spy(image: Any, text: str, *args: Any, **kwargs: Any) -> None:
        drawn.append(text)
        real(image, text, *args, **kwargs)

    monkeypatch.setattr(panel_module, "put_text", spy)
    lines = [Line(f"#{k // 3} line {k % 3}") for k in range(90)]
    text_panel(lines, 420, 270)
    shown = len(drawn) - 1
    assert 5 < shown < 90
    assert drawn[-1] == f"... {90 - shown} more lines"
    assert drawn[:shown] == [line.text for line in lines[:shown]]
    assert panel_module.more_lines(1) == "1 more line"


def test_the_time_span_is_the_device_clocks_and_the_start_the_host_clocks(
    d435_pairs: list[FramePair],
) -> None:
    """Four pairs 100 ms apart on the device clock, whose host stamps (the wall clock, a
    different epoch) jitter: the header spans 0.300 s and starts at the first pair's
    host stamp, in UTC; the panel's times are the device clock's too."""
    from retrocam.view.panel import pair_lines

    host0 = 1_797_000_000_000_000_000  # 2026-12-11 14:40:00 UTC
    sheet = ContactSheet("clocks")
    results = []
    for k, jitter in enumerate((0, 7_000_000, -3_000_000, 11_000_000)):
        r = _blank(d435_pairs[0], k)
        pair = dataclasses.replace(r.pair, host_stamp=host0 + k * 100_000_000 + jitter)
        results.append(dataclasses.replace(r, pair=pair))
        sheet.add(results[-1])
    assert sheet.header_lines()[1].text == (
        "4 pairs over 0.300 s (10.0 pairs/s), from 2026-12-11 14:40:00 UTC"
    )
    head = pair_lines(results[3], 3, results[0].pair.stamp_ns)[0].text
    assert head.startswith("pair 3 | seq 3 | +0.300 s")


def test_a_slow_video_close_at_a_stop_is_waited_for(
    tmp_path: Path, long_recording: Path, monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:  # fmt: skip
    """At a signal the daemon gives its outputs 1.5 s, then abandons them; a video whose
    close takes 2.5 s (a slow disk) was still being finished when the command wrote the
    sheet and returned: no video, a partial file left. Now the command waits for it."""
    import threading

    real_close = VideoOut.close

    def slow_close(self: VideoOut) -> None:
        time.sleep(2.5)
        real_close(self)

    monkeypatch.setattr(VideoOut, "close", slow_close)
    monkeypatch.chdir(tmp_path)

    def interrupt() -> None:
        deadline = time.monotonic() + 60
        while not (tmp_path / ".v.partial.mp4").exists() and time.monotonic() < deadline:
            time.sleep(0.02)
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=interrupt, daemon=True).start()
    status = main(["view", str(long_recording), "-o", "s.png", "--video", "v.mp4"])
    out = capsys.readouterr().out.splitlines()
    assert status == 130
    assert "(stopped by a signal after " in out[0]
    frames = int(out[1].split("(")[1].split()[0])
    assert frames >= 8 and video_module.frames_in(tmp_path / "v.mp4") == frames
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.png", "v.mp4"]


def test_a_cut_mp4_is_found_without_ffmpegs_noise(
    tmp_path: Path, d435_pairs: list[FramePair], capfd: pytest.CaptureFixture[str]
) -> None:
    """A whole .mp4 has its moov box and reads back; the same file cut in half has none,
    and is reported without FFmpeg writing "moov atom not found" to standard error."""
    video = VideoOut(tmp_path / "v.mp4")
    for seq in range(4):
        video.add(_blank(d435_pairs[0], seq), seq)
    video.close()
    assert b"moov" in video_module._mp4_boxes(video.path)
    assert video_module.frames_in(video.path) == 4
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(video.path.read_bytes()[: video.path.stat().st_size // 2])
    capfd.readouterr()
    assert video_module.frames_in(cut) is None
    assert "moov" not in capfd.readouterr().err
