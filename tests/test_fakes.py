"""The recordings in fakes/: readable, small, self-describing, and accurate against their truth."""

from __future__ import annotations

import numpy as np
import pytest

from retrocam.backends.replay import ReplayCamera
from retrocam.detect import MarkerDetector
from retrocam.detector_config import MarkersConfig
from retrocam.dictionary import load_dictionary
from retrocam.pipeline import PairProcessor
from tests.conftest import FAKES, REPO

CLIPS = {
    "d435.mcap": (16, (1280, 720), (848, 480), "uint8"),
    "kinect2.mcap": (10, (1920, 1080), (512, 424), "uint16"),
}


def test_fakes_stay_small() -> None:
    total = sum(p.stat().st_size for p in FAKES.glob("*.mcap"))
    assert total < 5_000_000  # committed to git: a few MB in all


@pytest.mark.parametrize("name", CLIPS)
def test_fake_clip(name: str) -> None:
    pairs_expected, color_size, ir_size, ir_dtype = CLIPS[name]
    with ReplayCamera("fake", source=FAKES / name, speed=0) as cam:
        scene = cam.scene_description()
        pairs = list(cam.pairs())
    assert scene is not None
    # The recording names the command that made it, and the Makefile runs that command.
    assert scene["generator"].split(" --seed")[0] in (REPO / "Makefile").read_text()
    assert len(pairs) == pairs_expected
    d = load_dictionary(scene["dictionary"])
    markers = MarkersConfig(sizes_m={int(k): v for k, v in scene["sizes_m"].items()})
    proc = PairProcessor(
        MarkerDetector(d, markers, stream="color"), MarkerDetector(d, markers, stream="ir")
    )
    for pair in pairs:
        assert pair.color.model.size == color_size
        assert pair.ir.model.size == ir_size
        assert pair.ir.image.dtype.name == ir_dtype
        truth = {t.id: t for t in pair.truth}
        assert set(truth) == {7, 23}
        result = proc.process(pair)
        assert {m.id for m in result.markers} == {7, 23}
        for m in result.markers:
            assert m.sources == ("color", "ir")
            t = truth[m.id].T_color_marker.t
            # Colour is JPEG at quality 85 here; fused poses stay within 1% of distance.
            assert np.linalg.norm(m.T_color_marker.t - t) < 0.01 * np.linalg.norm(t)
