"""What ``retrocam view`` draws: outlines on the detected corners, axes from the projected
origin, IR that is not black, a sheet of bounded size that says when nothing was found,
and a video that reads back frame for frame."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest

from retrocam.errors import ConfigError
from retrocam.frames import FramePair
from retrocam.geometry import Transform
from retrocam.result import PairResult
from retrocam.view.draw import (
    AXES,
    OUTLINE,
    annotated,
    ascii_text,
    draw_overlay,
    ir_shown,
    scaled_px,
)
from retrocam.view.overlay import ImageOverlay, MarkerOverlay, pair_overlays
from retrocam.view.panel import Line, rpy_deg, text_panel
from retrocam.view.sheet import (
    BANNER_SCALE,
    BANNER_THICKNESS,
    GAP,
    ContactSheet,
    no_markers_text,
    row_height,
)
from retrocam.view.video import CODECS, VideoOut, codec_for
from tests.conftest import fusing_processor
from tests.view.test_overlay import _kinect_processor


def _blank(pair: FramePair, seq: int = 0, stamp_step_ns: int = 100_000_000) -> PairResult:
    """A result without detections for ``pair`` with black images, ``seq`` steps later."""
    step = seq * stamp_step_ns
    color = dataclasses.replace(
        pair.color,
        image=np.zeros_like(pair.color.image),
        stamp_ns=pair.color.stamp_ns + step,
        host_stamp_ns=pair.color.host_stamp_ns + step,
    )
    ir = dataclasses.replace(
        pair.ir,
        image=np.zeros_like(pair.ir.image),
        stamp_ns=pair.ir.stamp_ns + step,
        host_stamp_ns=pair.ir.host_stamp_ns + step,
    )
    blank = dataclasses.replace(pair, color=color, ir=ir, seq=seq, host_stamp=None)
    return PairResult(blank, (), (), (), ir_seen=ir.image, ir_seen_as="none")


def _pixel(image: np.ndarray, px: np.ndarray) -> tuple[int, ...]:
    x, y = np.round(px).astype(int)
    return tuple(int(v) for v in image[y, x])


# -- the outline and the axes land where the overlay says ---------------------------------------


@pytest.mark.parametrize("height", [None, 270])
def test_the_outline_passes_through_every_detected_corner(
    d435_pairs: list[FramePair], height: int | None
) -> None:
    """Drawn on black at full size and scaled into a sheet tile: the pixel holding each
    detected corner (to the nearest pixel), and each edge's midpoint, are the outline's
    colour; 5 px outside the marker along its diagonal is still black."""
    result = fusing_processor().process(d435_pairs[0])
    color, ir = pair_overlays(result)
    checked = 0
    for overlay, image in ((color, d435_pairs[0].color.image), (ir, d435_pairs[0].ir.image)):
        black = np.zeros_like(image)
        if height is None:
            scale: tuple[float, float] = (1.0, 1.0)
            drawn = draw_overlay(np.zeros((*image.shape[:2], 3), np.uint8), overlay, state="")
        else:
            drawn = annotated(black, overlay, height, state="")
            scale = (drawn.shape[1] / image.shape[1], height / image.shape[0])
        for m in overlay.markers:
            assert m.corners_px is not None
            corners = scaled_px(m.corners_px, scale)
            centre = corners.mean(axis=0)
            for i, c in enumerate(corners):
                assert _pixel(drawn, c) == OUTLINE, (overlay.stream, m.id, i)
                mid = 0.5 * (c + corners[(i + 1) % 4])
                assert _pixel(drawn, mid) == OUTLINE
                out = c + 5.0 * (c - centre) / np.linalg.norm(c - centre)
                assert _pixel(drawn, out) == (0, 0, 0)
                checked += 1
    assert checked == 16  # two markers, four corners, two images


def test_the_axes_start_at_the_projected_origin(d435_pairs: list[FramePair]) -> None:
    """x is drawn last, so the projected origin's pixel is red; every marker's."""
    result = fusing_processor().process(d435_pairs[0])
    frames = (d435_pairs[0].color, d435_pairs[0].ir)
    for overlay, image in zip(pair_overlays(result), frames, strict=True):
        drawn = annotated(np.zeros_like(image.image), overlay, 270, state="")
        scale = (drawn.shape[1] / image.image.shape[1], 270 / image.image.shape[0])
        for m in overlay.markers:
            assert m.axes_px is not None
            assert _pixel(drawn, scaled_px(m.axes_px[0], scale)) == AXES[0]


def test_each_axis_is_drawn_in_its_colour_from_the_origin() -> None:
    axes = np.array([[50.0, 50.0], [90.0, 50.0], [50.0, 10.0], [20.0, 80.0]])
    marker = MarkerOverlay(3, None, axes, True, ("color",), 1.0)
    overlay = ImageOverlay("color", 120, 100, (marker,), "", 0)
    drawn = draw_overlay(np.zeros((100, 120, 3), np.uint8), overlay)
    assert _pixel(drawn, axes[0]) == AXES[0]
    for axis in (1, 2, 3):
        for f in (0.3, 0.6, 0.95):  # along the whole segment, up to its end
            p = axes[0] + f * (axes[axis] - axes[0])
            assert _pixel(drawn, p) == AXES[axis - 1], (axis, f)
    # Nothing beyond the ends.
    assert _pixel(drawn, axes[1] + [4, 0]) == (0, 0, 0)


def test_scaled_pixels_follow_cv2_resize() -> None:
    """A bright pixel at (x, y) shrunk by cv2.resize peaks where ``scaled_px`` says."""
    point = np.zeros((400, 600), np.float32)
    point[137, 421] = 1.0
    blurred = cv2.GaussianBlur(point, (0, 0), 6)
    small = cv2.resize(blurred, (150, 100), interpolation=cv2.INTER_AREA)
    y, x = np.unravel_index(np.argmax(small), small.shape)
    expected = scaled_px(np.array([421.0, 137.0]), 0.25)
    assert np.max(np.abs(np.array([x, y]) - expected)) <= 0.5


# -- IR as the detector saw it --------------------------------------------------------------------


def test_16_bit_kinect_ir_is_shown_tone_mapped_not_black(kinect2_pairs: list[FramePair]) -> None:
    """A dim 16-bit IR image (the rendered one / 16: nothing saturated, as a real Kinect's
    IR of a room a few metres deep) is black as 8 bits (value / 256), and bright in the
    tile: its mean and spread several times the /256 view's, its highlights near white."""
    pair = kinect2_pairs[0]
    dim_ir = dataclasses.replace(pair.ir, image=(pair.ir.image // 16).astype(np.uint16))
    dim = dataclasses.replace(pair, ir=dim_ir)
    result = _kinect_processor().process(dim)
    assert result.ir  # the tone map lets the detector find the markers
    _, overlay = pair_overlays(result)
    image, state = ir_shown(result, overlay)
    assert "tone map: percentile 1-99.99 %" in state
    tile = annotated(image, overlay, 270, state)
    naive = cv2.resize((dim_ir.image >> 8).astype(np.uint8), tile.shape[1::-1])
    assert naive.max() < 20 and naive.mean() < 1.0  # what a plain viewer shows: black
    grey = cv2.cvtColor(tile, cv2.COLOR_BGR2GRAY)
    assert grey.mean() > 5 * naive.mean()
    assert grey.std() > 5 * naive.std()
    assert np.percentile(grey, 99.5) > 200


def test_skipped_ir_is_shown_from_the_raw_image_and_says_so(
    kinect2_pairs: list[FramePair],
) -> None:
    pair = kinect2_pairs[0]
    result = _kinect_processor().process(pair, detect_ir=False)
    assert result.ir_seen is None
    _, overlay = pair_overlays(result)
    image, state = ir_shown(result, overlay)
    assert state == "IR detection skipped · shown with tone map: percentile 1-99.99 %"
    assert image.dtype == np.uint8 and image.shape == pair.ir.image.shape
    assert image.max() == 255 and image.std() > 10


# -- the sheet ------------------------------------------------------------------------------------


def _banner_score(sheet_image: np.ndarray, text: str) -> float:
    """How well ``text``, rendered as the banner is, matches somewhere in the image's top
    (normalised cross-correlation, 1 = identical)."""
    (w, h), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, BANNER_SCALE, BANNER_THICKNESS)
    template = np.full((h + base + 8, w + 8), 40, np.uint8)
    cv2.putText(
        template,
        text,
        (4, 4 + h),
        cv2.FONT_HERSHEY_SIMPLEX,
        BANNER_SCALE,
        255,
        BANNER_THICKNESS,
        cv2.LINE_AA,
    )
    top = cv2.cvtColor(sheet_image[:300], cv2.COLOR_BGR2GRAY)
    return float(cv2.matchTemplate(top, template, cv2.TM_CCOEFF_NORMED).max())


def test_a_sheet_without_markers_says_so(d435_pairs: list[FramePair]) -> None:
    sheet = ContactSheet("empty.mcap", max_rows=8)
    for seq in range(5):
        sheet.add(_blank(d435_pairs[0], seq))
    image = sheet.render()
    text = no_markers_text(5)
    assert text == "no markers detected in 5 pairs"
    assert _banner_score(image, text) > 0.995
    # One digit off scores clearly lower (0.97): the match is the text, not any text.
    assert _banner_score(image, no_markers_text(7)) < 0.99
    assert sheet.summary() == "5 rows of 5 pairs, every pair; no markers detected in 5 pairs"
    # A sheet with markers has no banner.
    found = ContactSheet("d435", max_rows=8)
    found.add(fusing_processor().process(d435_pairs[0]))
    assert _banner_score(found.render(), text) < 0.8
    assert "markers detected in 1 of 1 pairs: #7 in 1, #23 in 1" in [
        line.text for line in found.header_lines()
    ]


@pytest.mark.parametrize(
    ("every", "pairs", "rows", "stride"),
    [
        (1, 20, [0, 8, 16], 8),
        (3, 20, [0, 6, 12, 18], 6),
        (1, 4, [0, 1, 2, 3], 1),
        (5, 4, [0], 5),
    ],
)
def test_rows_widen_their_step_to_span_the_recording_within_the_cap(
    d435_pairs: list[FramePair], every: int, pairs: int, rows: list[int], stride: int
) -> None:
    """At most 4 rows: each time one more would not fit, every other row goes and the
    step doubles, so the rows still start at the first pair and reach near the last."""
    sheet = ContactSheet("long", every=every, max_rows=4, tile_width=160)
    for seq in range(pairs):
        sheet.add(_blank(d435_pairs[0], seq))
    assert [i for i, _ in sheet.rows] == rows
    assert sheet.stride == stride
    height = row_height((1280, 720), 160)
    image = sheet.render()
    body = len(rows) * (height + GAP)
    assert image.shape[0] - body < 200  # the rest is the header
    left = pairs - len(rows)
    last = sheet.header_lines()[-1].text
    assert last.startswith(f"rows: every {stride if stride > 1 else ''}")
    assert (f"{left} left out" in last) == (left > 0)


def test_a_long_recording_keeps_the_sheet_small(d435_pairs: list[FramePair]) -> None:
    sheet = ContactSheet("long", max_rows=16, tile_width=160)
    for seq in range(300):
        sheet.add(_blank(d435_pairs[0], seq))
    assert 8 <= len(sheet.rows) <= 16
    assert sheet.render().shape[0] < 200 + 16 * (row_height((1280, 720), 160) + GAP)


def test_the_panel_cuts_what_does_not_fit_and_says_how_much() -> None:
    def orange(block: np.ndarray) -> bool:  # the "... N more" note's colour, anti-aliased
        b, _, r = (block[..., k].astype(int) for k in range(3))
        return bool(np.any((r > 150) & (b < 60)))

    lines = [Line(f"line {i}") for i in range(40)]
    small = text_panel(lines, 200, 100)
    assert small.shape == (100, 200, 3)
    assert orange(small[55:100]) and not orange(small[:45])
    assert not orange(text_panel(lines[:3], 200, 100))

    # Few lines get a larger font than many: the first line's letters are taller.
    def first_line_height(panel: np.ndarray) -> int:
        ink = np.flatnonzero(panel.max(axis=(1, 2)) > 100)
        gaps = np.flatnonzero(np.diff(ink) > 1)
        return int(ink[gaps[0]] - ink[0] + 1) if gaps.size else int(ink[-1] - ink[0] + 1)

    few = first_line_height(text_panel(lines[:2], 300, 180))
    many = first_line_height(text_panel(lines[:30], 300, 180))
    assert few >= 1.4 * many


def test_roll_pitch_yaw_invert_from_euler_xyz() -> None:
    for angles in ([0.3, -0.7, 2.5], [-3.0, 0.2, -1.0], [0.0, 0.0, 0.0]):
        T = Transform.from_euler_xyz(angles)
        assert np.allclose(rpy_deg(T.R), np.degrees(angles), atol=1e-9)
    # Gimbal lock: pitch 90 degrees, roll folded into yaw; the rotation is the same.
    T = Transform.from_euler_xyz([0.4, np.pi / 2, 0.1])
    r, p, y = np.radians(rpy_deg(T.R))
    assert p == pytest.approx(np.pi / 2)
    assert np.allclose(Transform.from_euler_xyz([r, p, y]).R, T.R, atol=1e-9)


def test_text_is_drawn_in_ascii() -> None:
    assert ascii_text("7 · 1.23 m, 5°, naïve") == "7 | 1.23 m, 5 deg, na?ve"


# -- the video ------------------------------------------------------------------------------------


@pytest.mark.parametrize(("suffix", "frames", "every"), [(".mp4", 12, 1), (".avi", 12, 4)])
def test_the_video_reads_back_frame_for_frame(
    tmp_path: Path, d435_pairs: list[FramePair], suffix: str, frames: int, every: int
) -> None:
    """12 pairs 100 ms apart: 12 / every frames at 10 / every fps, colour and IR side by
    side at 540 rows (1280x720 + 848x480 -> 960 + 954 wide), under a text strip."""
    video = VideoOut(tmp_path / f"v{suffix}", every)
    for seq in range(frames):
        video.add(_blank(d435_pairs[0], seq), seq)
    video.close()
    assert video.frames == frames // every
    cap = cv2.VideoCapture(str(video.path))
    try:
        assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(10.0 / every, rel=1e-3)
        read = []
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            read.append(frame)
    finally:
        cap.release()
    assert len(read) == frames // every
    h, w = read[0].shape[:2]
    assert w == 960 + 954 and 540 < h < 600 and h % 2 == 0
    # The images are black and the strip above them is not: the strip holds the text.
    strip = read[0][: h - 540]
    assert strip.max() > 150
    assert read[0][h - 500 :, :].mean() < 10


def test_a_short_video_is_written_at_close(tmp_path: Path, d435_pairs: list[FramePair]) -> None:
    video = VideoOut(tmp_path / "short.mp4")
    for seq in range(3):
        video.add(_blank(d435_pairs[0], seq, stamp_step_ns=50_000_000), seq)
    assert video.frames == 0  # held back to measure the rate
    video.close()
    assert video.frames == 3 and video.fps == pytest.approx(20.0)
    video.close()  # idempotent


def test_only_known_video_types_are_accepted() -> None:
    assert {codec_for(Path(f"a{s}")) for s in CODECS} == {"mp4v", "MJPG"}
    with pytest.raises(ConfigError, match=r"unknown video type '\.mkv'; use \.mp4, \.avi"):
        codec_for(Path("a.mkv"))
    with pytest.raises(ConfigError, match="no extension"):
        codec_for(Path("video"))
