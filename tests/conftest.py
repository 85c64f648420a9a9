"""Shared fixtures.

No test needs a device. Tests marked ``hardware`` run only against the
cameras named in ``RETROCAM_TEST_CAMERAS`` (see the README); everything else
runs on the fake backends and real recordings built in ``tmp_path``.
"""

from __future__ import annotations

import os
import subprocess
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

from retrocam.backends.base import Camera
from retrocam.backends.synthetic import SyntheticCamera
from retrocam.corners.warm_up import warm_up
from retrocam.detect import MarkerDetector
from retrocam.detector_config import MarkersConfig
from retrocam.dictionary import load_dictionary
from retrocam.frames import FramePair, MarkerTruth
from retrocam.geometry import rotation_angle
from retrocam.pipeline import PairProcessor
from retrocam.recording import RecordingWriter, WriterOptions
from retrocam.result import PairResult

# In CI every run explores the same examples, so a submission passes or fails on its own
# merits; locally each run draws new ones and keeps finding new cases.
settings.register_profile("ci", derandomize=True)
if os.environ.get("CI"):
    settings.load_profile("ci")

REPO = Path(__file__).resolve().parent.parent
FAKES = REPO / "fakes"


@pytest.fixture(scope="session", autouse=True)
def _compiled_corner_kernels() -> None:
    """Compile the corner refinement's kernels before any test runs.

    On a fresh checkout numba compiles them once (several seconds) and caches them
    beside the module; without this the first daemon a test starts would compile
    them itself, inside that test's timeouts.
    """
    warm_up()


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
    if hardware_urls():
        return
    skip = pytest.mark.skip(reason="needs a camera: set RETROCAM_TEST_CAMERAS (see README)")
    for item in items:
        if "hardware" in item.keywords:
            item.add_marker(skip)


def hardware_urls(backend: str | None = None) -> list[str]:
    """Camera URLs named by ``RETROCAM_TEST_CAMERAS`` (``;``-separated), of ``backend`` if given."""
    urls = [u.strip() for u in os.environ.get("RETROCAM_TEST_CAMERAS", "").split(";") if u.strip()]
    return [u for u in urls if backend is None or u.startswith(f"{backend}:")]


def hardware_marks(backend: str) -> list[pytest.MarkDecorator]:
    """``pytestmark`` of a module that needs a physical camera of ``backend``."""
    return [
        pytest.mark.hardware,
        pytest.mark.skipif(
            not hardware_urls(backend), reason=f"no {backend}: URL in RETROCAM_TEST_CAMERAS"
        ),
    ]


def open_hardware(backend: str) -> Iterator[Camera]:
    """The first physical camera of ``backend``, open for the test (a fixture body)."""
    from retrocam.backends.registry import open_url

    with open_url(hardware_urls(backend)[0], name="hw") as cam:
        yield cam


def wait_until(cond: Callable[[], object], timeout_s: float = 10.0) -> bool:
    """Whether ``cond()`` came true within ``timeout_s`` (asked every 20 ms, and once more
    at the end): for what travels asynchronously, such as Zenoh's declarations."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.02)
    return bool(cond())


def fusing_processor(markers: MarkersConfig | None = None) -> PairProcessor:
    """Colour and IR detectors of DICT_4X4_50 (marker 23 is 10 cm) and fusion, sequential."""
    m = markers or MarkersConfig(sizes_m={23: 0.10})
    d = load_dictionary(m.dictionary)
    return PairProcessor(MarkerDetector(d, m, stream="color"), MarkerDetector(d, m, stream="ir"))


def assert_fused_close_to_truth(
    result: PairResult, truth: Iterable[MarkerTruth], distance_frac: float, max_deg: float
) -> None:
    """Every true marker fused from both streams, within ``distance_frac`` of its distance
    and ``max_deg`` of its rotation, and nothing else."""
    by_id = {m.id: m.T_color_marker for m in truth}
    assert sorted(m.id for m in result.markers) == sorted(by_id)
    for m in result.markers:
        assert m.sources == ("color", "ir")
        t = by_id[m.id]
        assert np.linalg.norm(m.T_color_marker.t - t.t) < distance_frac * np.linalg.norm(t.t)
        assert np.degrees(rotation_angle(m.T_color_marker.R, t.R)) < max_deg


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


def wait_for_line(proc: subprocess.Popen[str], text: str, timeout: float = 30.0) -> list[str]:
    """Read stderr until a line contains ``text``; returns the lines read.

    A process that goes quiet without exiting would leave ``readline`` waiting for
    ever: at ``timeout`` it is killed, which ends the read, and the test fails with
    what it had printed."""
    assert proc.stderr is not None
    lines: list[str] = []
    fired = threading.Event()

    def kill() -> None:
        fired.set()
        proc.kill()

    watchdog = threading.Timer(timeout, kill)
    watchdog.daemon = True
    watchdog.start()
    try:
        while True:
            line = proc.stderr.readline()
            if not line:
                break
            lines.append(line)
            if text in line:
                return lines
    finally:
        watchdog.cancel()
    why = f"was killed after {timeout:g} s" if fired.is_set() else "ended"
    raise AssertionError(f"no line with {text!r} before the process {why}: {''.join(lines)}")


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
