"""Frame and FramePair validation."""

from __future__ import annotations

import numpy as np
import pytest

from retrocam.camera_model import CameraModel
from retrocam.frames import Frame, FramePair
from retrocam.geometry import Transform

CAM = CameraModel.pinhole(64, 48, 50.0)


def frame(image: np.ndarray, stamp: int = 0, **meta: object) -> Frame:
    return Frame(image, stamp, 0, 0, CAM, "f", meta)


def test_valid_images() -> None:
    assert frame(np.zeros((48, 64, 3), np.uint8)).is_color
    assert not frame(np.zeros((48, 64), np.uint8)).is_color
    assert not frame(np.zeros((48, 64), np.uint16)).is_color


@pytest.mark.parametrize(
    ("image", "message"),
    [
        (np.zeros((48, 64, 3), np.uint16), "colour image must be uint8"),
        (np.zeros((48, 64), np.float32), "uint8 or uint16"),
        (np.zeros((48, 64, 4), np.uint8), "colour image must be uint8"),
        (np.zeros((40, 64), np.uint8), "its camera model is 64x48"),
    ],
)
def test_invalid_images(image: np.ndarray, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        frame(image)


def test_metadata_is_read_only() -> None:
    f = frame(np.zeros((48, 64), np.uint8), emitter_on=True)
    with pytest.raises(TypeError):
        f.metadata["emitter_on"] = False  # type: ignore[index]


def test_pair_skew_stamp_and_emitter() -> None:
    c = frame(np.zeros((48, 64, 3), np.uint8), stamp=1_000_000)
    i = frame(np.zeros((48, 64), np.uint16), stamp=997_000, emitter_on=False)
    pair = FramePair(c, i, Transform())
    assert pair.skew_ns == 3000
    assert pair.stamp_ns == 1_000_000
    assert pair.emitter_on is False
    assert FramePair(c, frame(np.zeros((48, 64), np.uint8)), Transform()).emitter_on is None


def test_pair_streams_must_be_the_right_way_round() -> None:
    c = frame(np.zeros((48, 64, 3), np.uint8))
    i = frame(np.zeros((48, 64), np.uint8))
    with pytest.raises(ValueError, match="colour"):
        FramePair(i, i, Transform())
    with pytest.raises(ValueError, match="single-channel"):
        FramePair(c, c, Transform())
