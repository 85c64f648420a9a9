"""Image messages: every raw encoding and compressed format, both ways."""

from __future__ import annotations

from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from retrocam.recording.images import (
    ImageDecodeError,
    as_color,
    as_ir,
    compress_image,
    compressed_to_array,
    decode_image,
    image_to_msg,
    msg_to_array,
)

RNG = np.random.default_rng(3)
BGR = RNG.integers(0, 255, (20, 30, 3), dtype=np.uint8)
MONO8 = RNG.integers(0, 255, (20, 30), dtype=np.uint8)
MONO16 = RNG.integers(0, 65535, (20, 30), dtype=np.uint16)
# Photographs, not noise, are what JPEG is for: a gradient with a dark square.
SMOOTH8 = np.tile(np.linspace(40, 220, 30, dtype=np.uint8), (20, 1))
SMOOTH8[5:15, 8:18] = 10
# Low chroma: JPEG subsamples colour 2x2, which a saturated 30 px image would show.
SMOOTH_BGR = np.dstack(
    [SMOOTH8, (SMOOTH8 * 0.9).astype(np.uint8), (SMOOTH8 * 0.8).astype(np.uint8)]
)


def raw(
    pixels: np.ndarray, encoding: str, *, bigendian: bool = False, pad: int = 0
) -> SimpleNamespace:
    data = pixels.astype(pixels.dtype.newbyteorder(">")) if bigendian else pixels
    rows = data.view(np.uint8).reshape(pixels.shape[0], -1)
    step = rows.shape[1] + pad
    buf = np.zeros((pixels.shape[0], step), np.uint8)
    buf[:, : rows.shape[1]] = rows
    return SimpleNamespace(
        encoding=encoding,
        height=pixels.shape[0],
        width=pixels.shape[1],
        step=step,
        is_bigendian=int(bigendian),
        data=buf.reshape(-1),
    )


@pytest.mark.parametrize("image", [BGR, MONO8, MONO16], ids=["bgr8", "mono8", "mono16"])
def test_raw_round_trip(image: np.ndarray) -> None:
    msg = image_to_msg(image, 5, "f")
    out = msg_to_array(msg)
    assert out.dtype == image.dtype
    assert np.array_equal(out, image)


@pytest.mark.parametrize(
    ("pixels", "encoding", "expected"),
    [
        (cv2.cvtColor(BGR, cv2.COLOR_BGR2RGB), "rgb8", BGR),
        (cv2.cvtColor(BGR, cv2.COLOR_BGR2BGRA), "bgra8", BGR),
        (cv2.cvtColor(BGR, cv2.COLOR_BGR2RGBA), "rgba8", BGR),
        (BGR, "8UC3", BGR),
        (MONO8, "8UC1", MONO8),
        (MONO16, "16UC1", MONO16),
        (MONO16.astype(np.float32), "32FC1", MONO16),
    ],
)
def test_foreign_raw_encodings(pixels: np.ndarray, encoding: str, expected: np.ndarray) -> None:
    assert np.array_equal(msg_to_array(raw(pixels, encoding)), expected)


def test_big_endian_and_row_padding() -> None:
    assert np.array_equal(msg_to_array(raw(MONO16, "16UC1", bigendian=True, pad=6)), MONO16)
    assert np.array_equal(msg_to_array(raw(BGR, "bgr8", pad=2)), BGR)


def test_unsupported_and_short_raw_images() -> None:
    with pytest.raises(ImageDecodeError, match="'yuv422' is not supported"):
        msg_to_array(raw(MONO8, "yuv422"))
    msg = raw(MONO8, "mono8")
    msg.data = msg.data[:100]
    with pytest.raises(ImageDecodeError, match="too short"):
        msg_to_array(msg)


@pytest.mark.parametrize(
    ("image", "fmt", "lossless"),
    [
        (BGR, "png", True),
        (MONO8, "png", True),
        (MONO16, "png", True),
        (SMOOTH_BGR, "jpeg", False),
        (SMOOTH8, "jpeg", False),
    ],
)
def test_compressed_round_trip(image: np.ndarray, fmt: str, lossless: bool) -> None:
    msg = compress_image(image, 1, "f", fmt, 95)
    expected_format = {
        (3, "png"): "bgr8; png compressed bgr8",
        (3, "jpeg"): "bgr8; jpeg compressed bgr8",
        (2, "png"): ("16UC1" if image.dtype == np.uint16 else "mono8") + "; png compressed ",
        (2, "jpeg"): "mono8; jpeg compressed ",
    }[(image.ndim, fmt)]
    assert msg.format == expected_format
    out = decode_image(msg)
    assert out.dtype == image.dtype
    assert out.shape == image.shape
    if lossless:
        assert np.array_equal(out, image)
    else:
        assert np.abs(out.astype(int) - image.astype(int)).mean() < 3.0  # quality 95


def test_jpeg_needs_8_bits() -> None:
    with pytest.raises(ValueError, match="8-bit"):
        compress_image(MONO16, 1, "f", "jpeg")


def test_compressed_depth_header_is_skipped() -> None:
    ok, png = cv2.imencode(".png", MONO16)
    assert ok
    msg = SimpleNamespace(
        format="16UC1; compressedDepth png",
        data=np.concatenate([np.zeros(12, np.uint8), png.ravel()]),
    )
    assert np.array_equal(compressed_to_array(msg), MONO16)


def test_broken_compressed_data() -> None:
    with pytest.raises(ImageDecodeError, match="cannot decode"):
        compressed_to_array(SimpleNamespace(format="jpeg", data=np.arange(50, dtype=np.uint8)))


def test_stream_shaping() -> None:
    assert as_color(MONO8).shape == (20, 30, 3)
    assert as_ir(BGR).ndim == 2
    assert as_ir(MONO16) is MONO16
