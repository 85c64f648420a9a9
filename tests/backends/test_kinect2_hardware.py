"""Checks that need a physical Kinect V2: run on a robot with
``RETROCAM_TEST_CAMERAS='kinect2:' .venv/bin/pytest -m hardware``
(``kinect2:freenect2://0?serial=...`` picks one of several).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from retrocam.backends.base import Camera
from tests.conftest import hardware_marks, open_hardware

pytestmark = hardware_marks("kinect2")


@pytest.fixture
def camera() -> Iterator[Camera]:
    yield from open_hardware("kinect2")


def test_streams_pair_at_the_native_modes(camera: Camera) -> None:
    pairs = [camera.read(timeout=5.0) for _ in range(30)]
    for p in pairs:
        assert p.color.image.shape == (1080, 1920, 3)
        assert p.ir.image.shape == (424, 512) and p.ir.image.dtype == np.uint16
        assert abs(p.skew_ns) <= 16_700_000
    stamps = np.diff([p.stamp_ns for p in pairs])
    # 30 fps: consecutive pairs 33 ms apart, a dropped frame at most doubles that.
    assert stamps.min() > 25e6 and np.median(stamps) < 40e6
