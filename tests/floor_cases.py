"""Stored cases of the per-pair pose steps: poses, covariances, fusion and the tracker.

``tests/data/floor_reference.npz`` holds, for short rendered sequences, what
every step after OpenCV's detection produced: for each detection its refined
corners, the image patches its covariance is measured on (the rest of the
image blanked), its IPPE solutions with their reprojection errors and
covariances, and its corner-noise prior; for each pair the fused poses; and
for each pair the tracker's filtered poses. ``tests/test_floor_equivalence.py``
feeds the stored inputs of each step to the code as it is now and asserts it
gives the stored outputs, so that a change made for speed cannot change the
results unnoticed. Being fed stored corners, the check does not depend on the
renderer or on OpenCV's detection, which may change on their own.

The file was written by the implementation before those steps were made
faster; rewrite it (``python -m tests.floor_cases``) only for a change that
is meant to change the results, and say so where the change is recorded.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from retrocam.frames import Frame, FramePair, MarkerTruth
from retrocam.geometry import Transform
from retrocam.sim.scene import facing
from retrocam.sim.sensors import preset

PATH = Path(__file__).parent / "data" / "floor_reference.npz"
DICT = "DICT_4X4_50"
START_NS = 1_700_000_000_000_000_000
PERIOD_NS = 33_333_333
#: Half the side of the square kept around each corner: ``corner_noise`` reads at most
#: 8 px either side of the rounded corner (shifted inwards at the image border).
KEEP_PX = 12

#: name: (sensor preset, markers, pairs, first distance m, yaw range deg, pitch deg). The
#: last is nearly head-on and far, where IPPE's two solutions fit about equally well
#: (fusion and the tracker then choose between branches).
SEQUENCES: dict[str, tuple[str, int, int, float, tuple[float, float], float]] = {
    "d435_1": ("d435", 1, 6, 0.8, (25.0, 35.0), 10.0),
    "d435_2": ("d435", 2, 6, 0.9, (20.0, 30.0), 10.0),
    "kinect2_1": ("kinect2", 1, 6, 0.8, (25.0, 35.0), 10.0),
    "kinect2_2": ("kinect2", 2, 6, 1.0, (15.0, 25.0), 10.0),
    "d435_headon": ("d435", 1, 6, 2.6, (0.0, 1.0), 0.5),
}


def sequence(name: str) -> list[FramePair]:
    """The rendered pairs of one stored case."""
    from retrocam.sim.imaging import render_color, render_ir

    sensor, markers, pairs, z0, (yaw0, yaw1), pitch = SEQUENCES[name]
    p = preset(sensor)
    out = []
    for k in range(pairs):
        s = k / max(pairs - 1, 1)
        yaw = yaw0 + (yaw1 - yaw0) * s
        truth = tuple(
            MarkerTruth(
                i,
                facing((0.25 * (i - (markers - 1) / 2), 0.02, z0 + 0.1 * s), yaw, pitch),
                0.15,
            )
            for i in range(markers)
        )
        rng = np.random.default_rng([markers, k, int(z0 * 10)])
        color = render_color(p, truth, DICT, rng, 3)
        ir = render_ir(p, truth, DICT, rng, False, 3)
        stamp = START_NS + k * PERIOD_NS
        out.append(
            FramePair(
                Frame(color, stamp, stamp, k, p.color),
                Frame(ir, stamp, stamp, k, p.ir),
                p.T_color_ir,
                sensor,
                k,
            )
        )
    return out


def blank_pair(sensor: str, k: int) -> FramePair:
    """A pair with the stamp, cameras and extrinsic of pair ``k`` of a case, images blank
    (what the tracker reads of a pair)."""
    p = preset(sensor)
    stamp = START_NS + k * PERIOD_NS
    color = np.zeros((p.color.height, p.color.width, 3), np.uint8)
    ir = np.zeros((p.ir.height, p.ir.width), np.uint16)
    return FramePair(
        Frame(color, stamp, stamp, k, p.color),
        Frame(ir, stamp, stamp, k, p.ir),
        p.T_color_ir,
        sensor,
        k,
    )


def keep_around(image: np.ndarray, corners: Iterator[np.ndarray]) -> np.ndarray:
    """``image`` blanked except for squares of ``KEEP_PX`` around the given corners."""
    out = np.zeros_like(image)
    h, w = image.shape[:2]
    for quad in corners:
        for x, y in np.rint(quad).astype(int):
            x0, x1 = max(x - KEEP_PX, 0), min(x + KEEP_PX + 1, w)
            y0, y1 = max(y - KEEP_PX, 0), min(y + KEEP_PX + 1, h)
            out[y0:y1, x0:x1] = image[y0:y1, x0:x1]
    return out


def _pose(prefix: str, T: Transform, out: dict[str, np.ndarray]) -> None:
    out[prefix + "R"] = np.asarray(T.R)
    out[prefix + "t"] = np.asarray(T.t)


def _cov(c: np.ndarray | None) -> np.ndarray:
    return np.full((6, 6), np.nan) if c is None else np.asarray(c)


def record() -> dict[str, np.ndarray]:
    """Run every case through detection, fusion and the tracker; the flat record."""
    import cv2

    from retrocam.config import DetectionConfig
    from retrocam.detect import MarkerDetector
    from retrocam.detector_config import MarkersConfig
    from retrocam.dictionary import load_dictionary
    from retrocam.fuse import FusionConfig
    from retrocam.pipeline.processor import PairProcessor
    from retrocam.pose_covariance import corner_noise
    from retrocam.stages.registry import StageConfig, build_stages
    from retrocam.stages.tracker import TrackerOptions

    cv2.setNumThreads(1)
    d = load_dictionary(DICT)
    det = DetectionConfig()
    out: dict[str, np.ndarray] = {}
    for name, (sensor, *_rest) in SEQUENCES.items():
        detectors = {
            "color": MarkerDetector(d, MarkersConfig(), det.color, "color", "detection.color"),
            "ir": MarkerDetector(d, MarkersConfig(), det.ir, "ir", "detection.ir"),
        }
        proc = PairProcessor(detectors["color"], detectors["ir"], FusionConfig())
        (stage,) = build_stages((StageConfig("tracker", TrackerOptions()),), sensor)
        pairs = sequence(name)
        out[f"{name}/pairs"] = np.array(len(pairs))
        for k, pair in enumerate(pairs):
            result = proc.process(pair)
            for stream, dets, frame in (
                ("color", result.color, pair.color),
                ("ir", result.ir, pair.ir),
            ):
                detector = detectors[stream]
                gray = detector.prepare(frame.image)
                raw = frame.image if frame.image.ndim == 2 else gray
                quads = [x.corners_px for x in dets]
                s = f"{name}/{k}/{stream}/"
                out[s + "count"] = np.array(len(dets))
                out[s + "gray"] = keep_around(gray, iter(quads))
                out[s + "raw"] = keep_around(raw, iter(quads))
                for j, x in enumerate(dets):
                    p = f"{s}{j}/"
                    out[p + "id"] = np.array(x.id)
                    out[p + "corners"] = np.asarray(x.corners_px)
                    out[p + "size"] = np.array(x.size_m)
                    out[p + "n"] = np.array(len(x.candidates))
                    for i, c in enumerate(x.candidates):
                        _pose(f"{p}{i}/", c.T_cam_marker, out)
                        out[f"{p}{i}/reproj"] = np.array(c.reproj_px)
                        out[f"{p}{i}/cov"] = _cov(c.cov)
                    from retrocam.pose_covariance import clipped_near

                    clipped = clipped_near(raw, x.corners_px)
                    noise = corner_noise(gray, x.corners_px, detector._noise_model, clipped)
                    out[p + "clipped"] = np.array(clipped)
                    out[p + "sigma"] = noise.sigma_px
                    out[p + "common"] = np.array(noise.common_px)
            f = f"{name}/{k}/fused/"
            out[f + "count"] = np.array(len(result.markers))
            for i, m in enumerate(result.markers):
                p = f"{f}{i}/"
                out[p + "id"] = np.array(m.id)
                out[p + "sources"] = np.array(",".join(m.sources))
                _pose(p, m.T_color_marker, out)
                out[p + "cov"] = _cov(m.cov)
                out[p + "d2"] = np.array(np.nan if m.streams_d2 is None else m.streams_d2)
                out[p + "agreement"] = np.array(
                    np.nan if m.agreement_deg is None else m.agreement_deg
                )
                for stream, sp in (("color", m.color), ("ir", m.ir)):
                    if sp is not None:
                        _pose(f"{p}{stream}/", sp.T_color_marker, out)
                        out[f"{p}{stream}/weight"] = np.array(sp.weight)
                        out[f"{p}{stream}/cov"] = _cov(sp.cov)
            tracked = stage.process(result)
            t = f"{name}/{k}/track/"
            out[t + "count"] = np.array(len(tracked.markers))
            for i, m in enumerate(tracked.markers):
                p = f"{t}{i}/"
                assert m.track is not None
                _pose(p, m.T_color_marker, out)
                out[p + "cov"] = _cov(m.cov)
                out[p + "state"] = np.array(m.track.state)
                out[p + "track_id"] = np.array(m.track.id)
                out[p + "updates"] = np.array(m.track.updates)
                out[p + "cov_measured"] = _cov(m.track.cov_measured)
        out[f"{name}/counters"] = np.array(sorted(stage.counters().items()), dtype=object).astype(
            str
        )
    return out


def main() -> None:
    data = record()
    PATH.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(PATH, **data)  # type: ignore[arg-type]
    print(f"wrote {PATH} ({PATH.stat().st_size / 1e3:.0f} kB, {len(data)} arrays)")
    for name in SEQUENCES:
        amb = []
        for k in range(int(data[f"{name}/pairs"])):
            for stream in ("color", "ir"):
                for j in range(int(data[f"{name}/{k}/{stream}/count"])):
                    p = f"{name}/{k}/{stream}/{j}/"
                    if int(data[p + "n"]) >= 2:
                        amb.append(float(data[p + "0/reproj"] / data[p + "1/reproj"]))
        print(name, "best/second reprojection:", " ".join(f"{a:.2f}" for a in amb))


if __name__ == "__main__":
    main()
