"""One contract, every camera: the same checks on the fakes in CI and on real devices.

``RETROCAM_TEST_CAMERAS`` adds cameras by URL, separated by ``;``, for example
``RETROCAM_TEST_CAMERAS='realsense:123456789;kinect2:'`` on a robot. Without it
the hardware cases are skipped and only the fakes run.
"""

from __future__ import annotations

import numpy as np
import pytest

from retrocam.backends.base import Camera
from retrocam.backends.registry import open_url
from tests.conftest import FAKES, hardware_urls

FAKE_URLS = [
    "synthetic:d435?frames=3&speed=0",
    "synthetic:kinect2?frames=3&speed=0",
    f"replay:{FAKES / 'd435.mcap'}?speed=0",
    f"replay:{FAKES / 'kinect2.mcap'}?speed=0",
]
HARDWARE_URLS = hardware_urls()
CASES = [pytest.param(u, id=u.split("?")[0].rsplit("/", 1)[-1]) for u in FAKE_URLS] + [
    pytest.param(u, id=f"hw-{u}", marks=pytest.mark.hardware) for u in HARDWARE_URLS
]


@pytest.mark.parametrize("url", CASES)
def test_camera_contract(url: str) -> None:
    check_contract(open_url(url, name="conf"))


def check_contract(cam: Camera, name: str = "conf") -> None:
    """The contract every camera meets; also run on the SDK backends' test devices."""
    assert not cam.is_open
    with cam:
        cam.open()  # idempotent
        info = cam.info
        assert info.backend
        assert info.model
        pairs = [cam.read(timeout=5.0) for _ in range(3)]
    assert not cam.is_open
    assert [p.seq for p in pairs] == [0, 1, 2]
    for p in pairs:
        assert p.camera_name == name
        assert p.color.image.ndim == 3
        assert p.color.image.dtype == np.uint8
        assert p.ir.image.ndim == 2
        assert p.ir.image.dtype in (np.uint8, np.uint16)
        assert (p.color.image.shape[1], p.color.image.shape[0]) == p.color.model.size
        assert (p.ir.image.shape[1], p.ir.image.shape[0]) == p.ir.model.size
        # Colour and IR of one device: a few centimetres apart, nearly parallel.
        assert np.linalg.norm(p.T_color_ir.t) < 0.15
        assert np.trace(p.T_color_ir.R) > 2.99
        # Paired within half a frame period at 30 fps or slower.
        assert abs(p.skew_ns) < 17_000_000
    stamps = [p.color.stamp_ns for p in pairs]
    assert stamps == sorted(stamps)
    assert len(set(stamps)) == 3
