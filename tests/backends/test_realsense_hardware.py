"""Checks that need a physical D4xx: run on a robot with
``RETROCAM_TEST_CAMERAS='realsense:SERIAL' .venv/bin/pytest -m hardware``.

They look at the projector in the real image, which no software device can
fake: with the emitter on the dot statistic must be high, with it off low, and
in interleaved mode the per-frame state must alternate. The agreement bound of
70% follows librealsense's own emitter test, which accepts that metadata and
image contrast disagree on some frames.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator

import pytest

from retrocam.backends.base import Camera
from retrocam.backends.capabilities import EmitterControl
from retrocam.ir_preprocess import dot_fraction
from tests.conftest import hardware_marks, open_hardware

pytestmark = hardware_marks("realsense")


@pytest.fixture
def camera() -> Iterator[Camera]:
    yield from open_hardware("realsense")


def test_the_projector_shows_in_the_image_when_on_and_not_when_off(camera: Camera) -> None:
    control = camera.capability(EmitterControl)
    assert control is not None
    control.set_emitter("on", 150)
    on = [camera.read(timeout=3.0) for _ in range(40)][10:]  # frames queued before the switch
    control.set_emitter("off")
    off = [camera.read(timeout=3.0) for _ in range(40)][10:]
    assert sum(p.emitter_on is True for p in on) >= 0.7 * len(on)
    assert sum(p.emitter_on is False for p in off) >= 0.7 * len(off)
    assert min(dot_fraction(p.ir.image) for p in on) > max(dot_fraction(p.ir.image) for p in off)


def test_interleaved_mode_alternates(camera: Camera) -> None:
    control = camera.capability(EmitterControl)
    assert control is not None
    if "interleaved" not in control.modes:
        pytest.skip("this unit's firmware has no emitter_on_off")
    control.set_emitter("interleaved")
    pairs = [camera.read(timeout=3.0) for _ in range(60)][10:]
    states = [p.emitter_on for p in pairs]
    alternations = sum(
        a is not None and b is not None and a != b for a, b in itertools.pairwise(states)
    )
    assert alternations >= 0.7 * (len(states) - 1)


def test_the_camera_is_on_usb3(camera: Camera) -> None:
    assert camera.info.connection.startswith("USB 3"), camera.info.connection
