"""Overlays: what every viewer draws lands on the detections and where the pose projects."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from retrocam.detect import MarkerDetector
from retrocam.detector_config import MarkersConfig
from retrocam.dictionary import load_dictionary
from retrocam.frames import FramePair
from retrocam.pipeline.processor import PairProcessor
from retrocam.view.overlay import foxglove_pixels, pair_overlays, project_axes
from tests.conftest import fusing_processor


def _kinect_processor() -> PairProcessor:
    m = MarkersConfig(sizes_m={7: 0.15, 23: 0.10})
    d = load_dictionary(m.dictionary)
    return PairProcessor(MarkerDetector(d, m, stream="color"), MarkerDetector(d, m, stream="ir"))


def _diagonals_cross(c: np.ndarray) -> np.ndarray:
    """Where the quad's diagonals cross: the image of the marker's centre under perspective."""
    d1, d2 = c[2] - c[0], c[3] - c[1]
    s, _ = np.linalg.solve(np.column_stack([d1, -d2]), c[1] - c[0])
    return c[0] + s * d1


def test_corners_are_the_detections_and_the_axes_start_at_the_marker_centre(
    d435_pairs: list[FramePair],
) -> None:
    result = fusing_processor().process(d435_pairs[0])
    color, ir = pair_overlays(result)
    assert (color.width, color.height) == d435_pairs[0].color.image.shape[1::-1]
    for overlay, dets in ((color, result.color), (ir, result.ir)):
        by_id = {m.id: m for m in overlay.markers}
        assert set(by_id) >= {d.id for d in dets}
        for d in dets:
            drawn = by_id[d.id]
            assert drawn.corners_px is not None
            assert np.array_equal(drawn.corners_px, d.corners_px)
            if drawn.published:
                # The pose's origin is the marker's centre: where the diagonals cross, to
                # a pixel (the pose is fused from both streams, not this one's alone).
                centre = _diagonals_cross(drawn.corners_px)
                assert drawn.axes_px is not None
                assert np.linalg.norm(drawn.axes_px[0] - centre) < 1.0
                assert drawn.distance_m is not None
                assert drawn.label.startswith(f"{d.id} · ")


def test_the_ir_state_says_lit_skipped_and_the_tone_map(kinect2_pairs: list[FramePair]) -> None:
    pair = kinect2_pairs[0]
    assert pair.ir.image.dtype == np.uint16
    result = _kinect_processor().process(pair)
    assert result.ir_seen is not None and result.ir_seen.dtype == np.uint8
    assert result.ir_seen.shape == pair.ir.image.shape
    _, ir = pair_overlays(result)
    assert "percentile 1-99.99 %" in ir.state
    lit = dataclasses.replace(pair.ir, metadata={**pair.ir.metadata, "emitter_on": True})
    skipped = _kinect_processor().process(dataclasses.replace(pair, ir=lit), detect_ir=False)
    _, ir = pair_overlays(skipped)
    assert ir.state == "emitter on · IR detection skipped"
    assert skipped.ir_seen is None
    # The skipped stream still shows where the published pose lands.
    assert all(m.corners_px is None for m in ir.markers)
    assert any(m.axes_px is not None for m in ir.markers)


def test_axes_behind_the_camera_are_not_drawn(d435_pairs: list[FramePair]) -> None:
    result = fusing_processor().process(d435_pairs[0])
    m = result.markers[0]
    model = d435_pairs[0].color.model
    assert project_axes(m.T_color_marker, 0.1, model) is not None
    behind = dataclasses.replace(m.T_color_marker, t=m.T_color_marker.t * np.array([1, 1, -1]))
    assert project_axes(behind, 0.1, model) is None


def test_foxglove_pixels_are_half_a_pixel_on() -> None:
    assert foxglove_pixels(np.array([[0.0, 0.0], [10.0, 2.5]])).tolist() == [
        [0.5, 0.5],
        [10.5, 3.0],
    ]


@pytest.mark.parametrize("stream", ["color", "ir"])
def test_a_pair_without_markers_gives_empty_overlays(
    d435_pairs: list[FramePair], stream: str
) -> None:
    pair = d435_pairs[0]
    blank = dataclasses.replace(
        pair,
        color=dataclasses.replace(pair.color, image=np.zeros_like(pair.color.image)),
        ir=dataclasses.replace(pair.ir, image=np.zeros_like(pair.ir.image)),
    )
    overlays = dict(
        zip(("color", "ir"), pair_overlays(fusing_processor().process(blank)), strict=True)
    )
    assert overlays[stream].markers == ()
