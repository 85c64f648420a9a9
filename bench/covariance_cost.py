"""What pose covariances and covariance fusion cost per frame pair.

Detects the markers of rendered D435 and Kinect V2 pairs once, then times, per
pair, with the detections fixed:

- covariance: ``with_covariances`` for every detection of both streams (the
  corner-noise measurement in the image plus both IPPE solutions' covariances);
- fuse: ``fuse`` with ``weights: covariance`` (branch choice, information
  fusion, the gate), and with ``weights: uncertainty`` for comparison.

Each figure is the median over ``--repeat`` rounds of all pairs, in
microseconds of this thread's CPU time per pair (one marker per pair by default).

    python bench/covariance_cost.py [--pairs 20] [--repeat 30] [--markers 1]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from retrocam.camera_model import CameraModel
from retrocam.detect import Detection, MarkerDetector, MarkersConfig, marker_object_points
from retrocam.dictionary import load_dictionary
from retrocam.frames import MarkerTruth
from retrocam.fuse import FusionConfig, fuse
from retrocam.geometry import Transform
from retrocam.pose_covariance import model_for, with_covariances
from retrocam.sim.imaging import render_color, render_ir
from retrocam.sim.scene import facing
from retrocam.sim.sensors import preset

DICT = "DICT_4X4_50"
#: One pair's detections, the grey images they came from, and T_color_ir.
Prepared = tuple[list[Detection], list[Detection], list[NDArray[np.uint8]], Transform]


def _pairs(sensor: str, count: int, markers: int) -> list[Prepared]:
    p = preset(sensor)
    d = load_dictionary(DICT)
    m = MarkersConfig()
    color, ir = MarkerDetector(d, m, stream="color"), MarkerDetector(d, m, stream="ir")
    rng = np.random.default_rng(0)
    out = []
    for k in range(count):
        z = 0.6 + 1.8 * k / max(count - 1, 1)
        truth = tuple(
            MarkerTruth(i, facing((0.25 * (i - (markers - 1) / 2), 0.0, z), 25.0, 10.0), 0.15)
            for i in range(markers)
        )
        ci, ii = render_color(p, truth, DICT, rng), render_ir(p, truth, DICT, rng)
        dc = color.detect_image(ci, p.color)
        di = ir.detect_image(ii, p.ir)
        out.append((dc, di, [color.prepare(ci), ir.prepare(ii)], p.T_color_ir))
    return out


def _median_us(fn: Callable[[], None], rounds: int, per: int) -> float:
    times = []
    for _ in range(rounds):
        # Thread CPU time: on a shared machine wall time mostly measures the neighbours.
        t0 = time.thread_time()
        fn()
        times.append((time.thread_time() - t0) / per * 1e6)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=20)
    ap.add_argument("--repeat", type=int, default=30)
    ap.add_argument("--markers", type=int, default=1)
    args = ap.parse_args()
    model = model_for("edges")
    for sensor in ("d435", "kinect2"):
        pairs = _pairs(sensor, args.pairs, args.markers)
        p = preset(sensor)
        n = len(pairs)
        cams = (p.color, p.ir)

        def covariances(
            pairs: list[Prepared] = pairs, cams: tuple[CameraModel, ...] = cams
        ) -> None:
            for dc, di, grays, _ in pairs:
                for dets, gray, cam in ((dc, grays[0], cams[0]), (di, grays[1], cams[1])):
                    for det in dets:
                        obj = marker_object_points(det.size_m or 0.15)
                        with_covariances(det.candidates, gray, det.corners_px, obj, cam, model)

        def fused(weights: str, pairs: list[Prepared] = pairs) -> Callable[[], None]:
            cfg = FusionConfig(weights=weights)  # type: ignore[arg-type]

            def run() -> None:
                for dc, di, _, T in pairs:
                    fuse(dc, di, T, cfg)

            return run

        cov_us = _median_us(covariances, args.repeat, n)
        fuse_cov_us = _median_us(fused("covariance"), args.repeat, n)
        fuse_unc_us = _median_us(fused("uncertainty"), args.repeat, n)
        print(
            f"{sensor}: {args.markers} marker(s) per pair, {n} pairs: "
            f"covariances {cov_us:.0f} us, fuse (covariance) {fuse_cov_us:.0f} us, "
            f"together {cov_us + fuse_cov_us:.0f} us per pair; "
            f"fuse (uncertainty) {fuse_unc_us:.0f} us"
        )


if __name__ == "__main__":
    main()
