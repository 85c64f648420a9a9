"""Decoding straight to grey, as replay does for IR: the same pixels as decoding and converting."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from retrocam.backends.replay import ReplayCamera
from retrocam.detect import MarkerDetector
from retrocam.detector_config import MarkersConfig
from retrocam.dictionary import load_dictionary
from retrocam.recording.images import compress_image, decode_image, image_to_msg

FAKES = Path(__file__).resolve().parents[2] / "fakes"


def _photo_like_bgr(h: int = 120, w: int = 160) -> np.ndarray:
    """A smooth colour gradient with a dark marker-like square, what JPEG is made for."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    img = np.dstack([40 + x, 60 + y, 200 - 0.5 * x]).clip(0, 255).astype(np.uint8)
    img[30:90, 50:110] = (12, 14, 10)
    return img


def test_a_colour_jpeg_decoded_to_grey_equals_the_converted_colour_decode() -> None:
    msg = compress_image(_photo_like_bgr(), 0, "f", "jpeg", jpeg_quality=90)
    bgr = decode_image(msg)
    grey = decode_image(msg, grey=True)
    reference = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    assert grey.shape == reference.shape and grey.dtype == np.uint8
    diff = np.abs(grey.astype(int) - reference.astype(int))
    # libjpeg takes the luma plane as it is; converting the decoded BGR recomputes it from
    # rounded 8-bit channels, which moves a level or two, and chroma upsampling near sharp
    # edges a few more. 6 levels is 2.4 % of the range, far below a marker's contrast.
    assert diff.max() <= 6
    assert diff.mean() < 0.5


def test_a_grey_jpeg_decodes_to_the_same_pixels_either_way() -> None:
    grey_image = cv2.cvtColor(_photo_like_bgr(), cv2.COLOR_BGR2GRAY)
    msg = compress_image(grey_image, 0, "f", "jpeg")
    assert np.array_equal(decode_image(msg, grey=True), decode_image(msg))


@pytest.mark.parametrize(
    "image",
    [
        np.arange(120 * 160, dtype=np.uint16).reshape(120, 160) * 3,
        np.arange(120 * 160, dtype=np.uint32).reshape(120, 160).astype(np.uint8),
    ],
    ids=["16-bit", "8-bit"],
)
def test_png_and_raw_ir_keep_their_depth_and_pixels(image: np.ndarray) -> None:
    png = compress_image(image, 0, "f", "png")
    raw = image_to_msg(image, 0, "f")
    for msg in (png, raw):
        out = decode_image(msg, grey=True)
        assert out.dtype == image.dtype
        assert np.array_equal(out, image)


def test_raw_colour_asked_for_grey_is_converted() -> None:
    bgr = _photo_like_bgr()
    out = decode_image(image_to_msg(bgr, 0, "f"), grey=True)
    assert np.array_equal(out, cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY))


def test_replay_decodes_ir_to_one_channel_and_times_each_decode() -> None:
    with ReplayCamera("d435", source=FAKES / "d435.mcap", speed=0) as cam:
        pair = cam.read()
    assert pair.ir.image.ndim == 2 and pair.color.image.ndim == 3
    # Each frame's decode is timed on the camera's thread: a 1280x720 JPEG takes
    # milliseconds, an 848x480 one about one; neither can be free or take a second.
    assert 0.0 < pair.color.decode_ms < 1000.0
    assert 0.0 < pair.ir.decode_ms < 1000.0


def test_colour_decoded_to_grey_detects_the_same_corners() -> None:
    """``color_decode: grey`` (what ``retrocam replay`` uses) changes no detection.

    The grey decode differs from converting the BGR decode on a few pixels by a few
    levels (above), which cannot move a corner fitted along a 100 px edge by more
    than a hundredth of a pixel; on the stored D435 clip the corners are the same.
    """
    dictionary = load_dictionary("DICT_4X4_50")
    detector = MarkerDetector(dictionary, MarkersConfig(sizes_m={23: 0.10}), stream="color")
    corners: dict[str, list[dict[int, np.ndarray]]] = {}
    for mode in ("bgr", "grey"):
        with ReplayCamera("d435", source=FAKES / "d435.mcap", speed=0, color_decode=mode) as cam:
            pairs = list(cam.pairs())
        assert {p.color.image.ndim for p in pairs} == {3 if mode == "bgr" else 2}
        corners[mode] = [
            {d.id: np.asarray(d.corners_px) for d in detector.detect(p.color)} for p in pairs
        ]
    assert len(corners["bgr"]) == 16
    for bgr, grey in zip(corners["bgr"], corners["grey"], strict=True):
        assert bgr.keys() == grey.keys() and len(bgr) == 2
        for marker_id, c in bgr.items():
            assert np.abs(grey[marker_id] - c).max() <= 0.01
