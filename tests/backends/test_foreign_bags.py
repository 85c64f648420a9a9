"""Replaying bags that realsense-ros and kinect2_bridge wrote, then detecting in them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from retrocam.backends.replay import ReplayCamera
from retrocam.detect import MarkerDetector
from retrocam.detector_config import MarkersConfig
from retrocam.dictionary import load_dictionary
from retrocam.frames import FramePair
from retrocam.pipeline import PairProcessor
from tests.bags import kinect2_bag, realsense_bag


def replay_preset(path: Path, preset: str, expected: int) -> list[FramePair]:
    """Replay ``path``, checking that its topics were recognised as ``preset``."""
    with ReplayCamera("cam", source=path, speed=0) as cam:
        assert cam.topics is not None
        assert cam.topics.preset == preset
        pairs = list(cam.pairs())
    assert len(pairs) == expected
    return pairs


def replay(path: Path, **options: object) -> list[FramePair]:
    with ReplayCamera("cam", source=path, speed=0, **options) as cam:
        return list(cam.pairs())


def assert_fused_poses_match_truth(
    replayed: list[FramePair], originals: list[FramePair], tol: float
) -> None:
    d = load_dictionary("DICT_4X4_50")
    m = MarkersConfig(sizes_m={23: 0.10})
    proc = PairProcessor(MarkerDetector(d, m, stream="color"), MarkerDetector(d, m, stream="ir"))
    for got, orig in zip(replayed, originals, strict=True):
        truth = {t.id: t.T_color_marker for t in orig.truth}
        result = proc.process(got)
        assert {mk.id for mk in result.markers} == set(truth)
        for mk in result.markers:
            assert mk.sources == ("color", "ir")
            err = np.linalg.norm(mk.T_color_marker.t - truth[mk.id].t) / np.linalg.norm(
                truth[mk.id].t
            )
            assert err < tol


@pytest.mark.parametrize(
    ("ros", "storage", "name"), [(2, "mcap", "rs"), (2, "sqlite3", "rs_db"), (1, "", "rs.bag")]
)
def test_realsense_ros_bags(
    tmp_path: Path, d435_pairs: list[FramePair], ros: int, storage: str, name: str
) -> None:
    path = realsense_bag(tmp_path / name, d435_pairs, ros=ros, storage=storage or "mcap")
    pairs = replay_preset(path, "realsense", len(d435_pairs))
    for got, orig in zip(pairs, d435_pairs, strict=True):
        assert np.array_equal(got.color.image, orig.color.image)  # rgb8 came back as BGR
        assert np.array_equal(got.ir.image, orig.ir.image)
        assert got.color.stamp_ns == orig.color.stamp_ns
        assert got.color.model.almost_equal(orig.color.model)
        # T_color_ir was chained through camera_link across four /tf_static edges.
        assert got.T_color_ir.almost_equal(orig.T_color_ir, atol_m=1e-9, atol_rad=1e-9)
    assert_fused_poses_match_truth(pairs, d435_pairs, 0.01)


def test_realsense_compressed_colour(tmp_path: Path, d435_pairs: list[FramePair]) -> None:
    path = realsense_bag(tmp_path / "rsc", d435_pairs, compressed=True)
    pairs = replay(path)
    assert len(pairs) == len(d435_pairs)
    # "rgb8; jpeg compressed bgr8" decodes to BGR: compare against the BGR original.
    diff = np.abs(pairs[0].color.image.astype(int) - d435_pairs[0].color.image.astype(int))
    assert diff.mean() < 3.0
    assert_fused_poses_match_truth(pairs, d435_pairs, 0.01)


@pytest.mark.parametrize("compressed", [False, True])
def test_kinect2_bridge_bags(
    tmp_path: Path, kinect2_pairs: list[FramePair], compressed: bool
) -> None:
    path = kinect2_bag(tmp_path / "k2.bag", kinect2_pairs, compressed=compressed)
    pairs = replay_preset(path, "kinect2", len(kinect2_pairs))
    for got, orig in zip(pairs, kinect2_pairs, strict=True):
        assert got.ir.image.dtype == np.uint16
        assert np.array_equal(
            got.ir.image, orig.ir.image
        )  # 16UC1 and "16UC1; png compressed" are lossless
        # The streams were paired by header stamp within half a frame period: skew comes back.
        assert got.skew_ns == orig.skew_ns
        # /tf carries the calibration between the two optical frames.
        assert got.T_color_ir.almost_equal(orig.T_color_ir, atol_m=1e-9, atol_rad=1e-9)
    assert_fused_poses_match_truth(pairs, kinect2_pairs, 0.01)


def test_explicit_topics_and_transform(tmp_path: Path, kinect2_pairs: list[FramePair]) -> None:
    path = kinect2_bag(tmp_path / "k2.bag", kinect2_pairs)
    pairs = replay(
        path,
        color_topic="/kinect2/hd/image_color",
        ir_topic="/kinect2/sd/image_ir",
        T_color_ir={"translation": [-0.05, 0.0, 0.0], "rotation": [0, 0, 0, 1]},
    )
    assert len(pairs) == len(kinect2_pairs)
    assert np.allclose(pairs[0].T_color_ir.t, [-0.05, 0, 0])
