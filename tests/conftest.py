"""Shared fixtures.

No test needs a device. Tests marked ``hardware`` run only against the
cameras named in ``RETROCAM_TEST_CAMERAS`` (see the README); everything else
runs on the fake backends and real recordings built in ``tmp_path``.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

from retrocam.backends.base import Camera
from retrocam.backends.synthetic import SyntheticCamera
from retrocam.frames import FramePair
from retrocam.recording import RecordingWriter, WriterOptions

# In CI every run explores the same examples, so a submission passes or fails on its own
# merits; locally each run draws new ones and keeps finding new cases.
settings.register_profile("ci", derandomize=True)
if os.environ.get("CI"):
    settings.load_profile("ci")

REPO = Path(__file__).resolve().parent.parent
FAKES = REPO / "fakes"


@pytest.fixture(autouse=True)
def _no_camera_left_open() -> Iterator[None]:
    """Fail any test that leaves a camera open (and close it so the next test starts clean)."""
    before = set(map(id, Camera.open_cameras()))
    yield
    leaked = [c for c in Camera.open_cameras() if id(c) not in before]
    for cam in leaked:
        cam.close()
    if leaked:
        pytest.fail(f"test left cameras open: {leaked}")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if os.environ.get("RETROCAM_TEST_CAMERAS"):
        return
    skip = pytest.mark.skip(reason="needs a camera: set RETROCAM_TEST_CAMERAS (see README)")
    for item in items:
        if "hardware" in item.keywords:
            item.add_marker(skip)


def synthetic_pairs(preset: str = "d435", frames: int = 6, **options: object) -> list[FramePair]:
    """Rendered pairs of the default scene."""
    with SyntheticCamera(preset, preset=preset, frames=frames, speed=0, **options) as cam:
        return list(cam.pairs())


def write_recording(
    path: Path,
    pairs: list[FramePair],
    options: WriterOptions | None = None,
    scene: dict[str, object] | None = None,
) -> Path:
    """A retrocam recording of ``pairs``."""
    with RecordingWriter(path, options, scene) as writer:
        for pair in pairs:
            writer.write_pair(pair)
    return path


@pytest.fixture(scope="session")
def d435_pairs() -> list[FramePair]:
    """Six rendered D435-like pairs (shared; treat as read-only)."""
    return synthetic_pairs("d435", 6)


@pytest.fixture(scope="session")
def kinect2_pairs() -> list[FramePair]:
    """Four rendered Kinect-V2-like pairs (shared; treat as read-only)."""
    return synthetic_pairs("kinect2", 4)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)
