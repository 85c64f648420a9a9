"""Fusion accuracy on recorded sequences with ground truth, in both foreign-bag layouts.

A marker (15 cm) moves from 0.5 m to 2.5 m in front of a simulated D435 and a
simulated Kinect V2, turning and tilting as it goes. The pairs are written as a
realsense-ros and a kinect2_bridge bag (tests/bags.py), replayed, and run
through ``PairProcessor``. The numbers are printed (``pytest -s``).
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from retrocam.backends.replay import ReplayCamera
from retrocam.detect import MarkerDetector
from retrocam.detector_config import MarkersConfig
from retrocam.dictionary import load_dictionary
from retrocam.frame_ids import optical_frame
from retrocam.frames import Frame, FramePair, MarkerTruth
from retrocam.fuse import FusionConfig, fuse
from retrocam.geometry import Transform
from retrocam.pipeline import PairProcessor
from retrocam.sim.imaging import render_color, render_ir
from retrocam.sim.scene import facing
from retrocam.sim.sensors import preset
from tests.bags import kinect2_bag, realsense_bag

DICT = "DICT_4X4_50"
FRAMES = 44
#: Fusion as configured for a factory-calibrated camera: T_color_ir good to about
#: 0.1 degrees and 0.5 mm (per axis, one standard deviation).
#: The defaults: a factory calibration's error, 0.1 degrees and 0.5 mm.
CALIBRATED = FusionConfig()


def sequence(sensor: str, frames: int = FRAMES, seed: int = 3) -> list[FramePair]:
    """Rendered pairs of a marker travelling 0.5 m to 2.5 m, turning and tilting."""
    p = preset(sensor)
    rng = np.random.default_rng(seed)
    pairs = []
    for k in range(frames):
        s = k / (frames - 1)
        z = 0.5 + 2.0 * s
        yaw = 35.0 * math.sin(2.1 * math.pi * s)
        pitch = 20.0 + 12.0 * math.cos(1.7 * math.pi * s)
        truth = MarkerTruth(7, facing((0.12 * z * math.sin(5 * s), 0.05 * z, z), yaw, pitch), 0.15)
        stamp = 1_700_000_000_000_000_000 + round(k * 1e9 / p.fps)
        color = Frame(
            render_color(p, (truth,), DICT, rng),
            stamp,
            stamp,
            k,
            p.color,
            optical_frame("cam", "color"),
        )
        ir = Frame(
            render_ir(p, (truth,), DICT, rng),
            stamp + p.skew_ns,
            stamp,
            k,
            p.ir,
            optical_frame("cam", "ir"),
        )
        pairs.append(FramePair(color, ir, p.T_color_ir, "cam", k, (truth,)))
    return pairs


def replay(path: Path) -> list[FramePair]:
    with ReplayCamera("cam", source=path, speed=0) as cam:
        return list(cam.pairs())


def errors(
    pairs: list[FramePair], originals: list[FramePair], extrinsic_error: Transform | None = None
) -> dict[str, list[float]]:
    """Translation errors (m) of each stream and of the fused pose, per configuration.

    ``extrinsic_error`` spoils each pair's ``T_color_ir`` (``error @ T_color_ir``), as a
    real calibration is never exact.
    """
    d = load_dictionary(DICT)
    m = MarkersConfig()
    proc = PairProcessor(
        MarkerDetector(d, m, stream="color"), MarkerDetector(d, m, stream="ir"), CALIBRATED
    )
    out: dict[str, list[float]] = {
        "rgb": [],
        "ir": [],
        "covariance": [],
        "exact": [],
        "uncertainty": [],
        "equal": [],
    }
    worse = 0
    excess = 0.0
    for pair, orig in zip(pairs, originals, strict=True):
        truth = orig.truth[0].T_color_marker
        got = pair
        if extrinsic_error is not None:
            got = replace(pair, T_color_ir=extrinsic_error @ pair.T_color_ir)
        result = proc.process(got)
        if len(result.markers) != 1 or result.markers[0].sources != ("color", "ir"):
            continue
        mk = result.markers[0]
        assert mk.color is not None and mk.ir is not None
        e = {
            "rgb": float(np.linalg.norm(mk.color.T_color_marker.t - truth.t)),
            "ir": float(np.linalg.norm(mk.ir.T_color_marker.t - truth.t)),
            "covariance": float(np.linalg.norm(mk.T_color_marker.t - truth.t)),
        }
        for w in ("uncertainty", "equal"):
            (f,) = fuse(result.color, result.ir, got.T_color_ir, FusionConfig(weights=w))  # type: ignore[arg-type]
            e[w] = float(np.linalg.norm(f.T_color_marker.t - truth.t))
        # Covariance fusion that takes the extrinsic as exact.
        exact = FusionConfig(extrinsic_rotation_deg=0.0, extrinsic_translation_m=0.0)
        (f,) = fuse(result.color, result.ir, got.T_color_ir, exact)
        e["exact"] = float(np.linalg.norm(f.T_color_marker.t - truth.t))
        worse += e["covariance"] > max(e["rgb"], e["ir"])
        excess = max(excess, e["covariance"] / max(e["rgb"], e["ir"]) - 1.0)
        for k, v in e.items():
            out[k].append(v)
    out["worse_than_both"] = [float(worse)]
    out["excess"] = [excess]
    return out


def rms(values: list[float]) -> float:
    return float(np.sqrt(np.mean(np.square(values))))


def figures_of(e: dict[str, list[float]], title: str) -> dict[str, float]:
    """RMS per configuration, printed with each over the better stream."""
    figures = {k: rms(v) for k, v in e.items() if k not in ("worse_than_both", "excess")}
    better = min(figures["rgb"], figures["ir"])
    print(f"\n{title}: translation RMS over {len(e['rgb'])} pairs, and over the better stream")
    for k, v in figures.items():
        print(f"  {k:11s} {v * 1000:6.3f} mm  {v / better:5.3f}x")
    print(
        f"  fused worse than both streams: {int(e['worse_than_both'][0])} pairs"
        f" (at most {100 * max(e['excess'][0], 0.0):.2f} % worse than the worse stream)"
    )
    return {**figures, "better": better, "worse": e["worse_than_both"][0], "excess": e["excess"][0]}


def recorded(tmp_path: Path, layout: str) -> tuple[list[FramePair], list[FramePair]]:
    sensor = "d435" if layout == "realsense-ros" else "kinect2"
    originals = sequence(sensor)
    path = (
        realsense_bag(tmp_path / "rs", originals)
        if sensor == "d435"
        else kinect2_bag(tmp_path / "k2.bag", originals)
    )
    return replay(path), originals


#: The fused translation RMS over the better stream's, at most.
MAX_RATIO = 0.9
#: A fused pose further from the truth than both streams' is allowed in at most one
#: pair of the 44, and then by at most 2 % of the worse stream's error: when the IR
#: rotation pulls the fused rotation off colour's, colour's correlation between depth
#: and tilt moves the fused depth a few micrometres with it.
MAX_WORSE, MAX_EXCESS = 1, 0.02


@pytest.mark.parametrize("layout", ["realsense-ros", "kinect2_bridge"])
def test_fused_translation_beats_the_better_stream(tmp_path: Path, layout: str) -> None:
    pairs, originals = recorded(tmp_path, layout)
    e = errors(pairs, originals)
    assert len(e["rgb"]) == FRAMES  # every pair fused from both streams
    f = figures_of(e, layout)
    assert f["covariance"] <= MAX_RATIO * f["better"]
    assert f["covariance"] < f["equal"]
    assert f["worse"] <= MAX_WORSE
    assert f["excess"] <= MAX_EXCESS


@pytest.mark.parametrize("layout", ["realsense-ros", "kinect2_bridge"])
def test_an_extrinsic_off_by_a_tenth_of_a_degree_costs_fusion_nothing(
    tmp_path: Path, layout: str
) -> None:
    # A calibration 0.1 degrees off (yaw) moves IR poses by 3.5 mm across the ray at 2 m.
    # Fusion that takes the extrinsic as exact triangulates depth over the baseline from
    # that lateral gap; with the extrinsic's uncertainty in the IR covariance
    # (CALIBRATED) the error costs nothing measurable.
    pairs, originals = recorded(tmp_path, layout)
    spoiled = Transform.from_euler_xyz((0.0, math.radians(0.1), 0.0))
    f = figures_of(errors(pairs, originals, spoiled), f"{layout}, extrinsic 0.1 deg off")
    assert f["covariance"] <= MAX_RATIO * f["better"]
    assert f["worse"] <= MAX_WORSE
    assert f["excess"] <= MAX_EXCESS
    # Taken as exact, the same extrinsic makes the fused pose worse than colour alone.
    assert f["exact"] > 1.1 * f["better"]
