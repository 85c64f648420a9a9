"""What each per-pair step of pose estimation costs: refinement, covariance, fusion, tracker.

Renders a sequence of frame pairs with the simulator (``render_color`` and
``render_ir`` of a sensor preset): one or two 15 cm markers seen by both
streams, moving at about 1 m/s from 0.8 to 1.7 m, turning between 15 and 35
degrees, at 30 Hz. Each round runs every pair through the code the daemon
runs: ``PairProcessor.process`` (detection of both streams and fusion, with
the default configuration) and then the ``tracker`` stage; a fresh stage each
round. What each step costs is read off the real calls, by timing the
functions the pipeline calls:

- refinement, OpenCV SUBPIX: it runs inside ``detectMarkers``, so it is timed
  as the ``cornerSubPix`` call it makes per marker (same window and stopping
  rule), and cross-checked as detection with SUBPIX minus detection without
  (a mean with its standard error: that difference is small against the
  noise of detection itself);
- refinement, edges: the SUBPIX above plus ``refine_edges``, which starts from
  SUBPIX's corners; ``refine_edges`` alone is what the edges refinement adds;
- poses and covariances: ``pose_solutions.solve`` (OpenCV's IPPE, then one
  compiled call for both solutions' reprojection errors, the corner-noise
  prior and the covariances) and ``clipped_near``, for every detection of both
  streams (the numpy forms, ``estimate_poses`` and ``with_covariances``, are
  timed the same way for a lens they are still used for: coefficients beyond 8);
- fusion: ``fuse`` (``weights: covariance``);
- tracker: ``TrackerStage.process`` (the pair of each round that starts the
  tracks is left out: a track starts once, it is stepped on every pair).
- whole pair, for scale: ``PairProcessor.process`` with ``edges`` (the
  default) and with ``subpix`` refinement.

The budget line is what the refinement and the filter add to every pair
(the edges line fits and the tracker), against the 1 ms allowed; the line
after it adds poses with covariances and fusion, and the floor line is everything a
pair costs after OpenCV's detection (poses, covariance, fusion and tracker). Every figure is CPU time of the calling
thread, with OpenCV on one thread so that all of its work is counted there,
in microseconds per pair (both streams): the median and the 90th percentile
over all pairs and rounds, with the load average the runs had. On a shared
machine wall time measures mostly the neighbours; CPU time less so, but a
busy machine still slows it (shared caches and cores): compare figures taken
under a similar load.

    python -m bench.per_pair_cost [--pairs 30] [--rounds 5] [--presets d435 kinect2]
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from types import ModuleType
from typing import Any

import cv2
import numpy as np

import retrocam.detect
import retrocam.pipeline.processor
from retrocam.config import DetectionConfig
from retrocam.detect import MarkerDetector
from retrocam.detector_config import MarkersConfig, StreamDetectorConfig, build_detector_parameters
from retrocam.dictionary import load_dictionary
from retrocam.frames import Frame, FramePair, MarkerTruth
from retrocam.fuse import FusionConfig
from retrocam.pipeline.processor import PairProcessor
from retrocam.sim.imaging import render_color, render_ir
from retrocam.sim.scene import facing
from retrocam.sim.sensors import preset
from retrocam.stages.registry import StageConfig, build_stages
from retrocam.stages.tracker import TrackerOptions

DICT = "DICT_4X4_50"
START_NS = 1_700_000_000_000_000_000
PERIOD_NS = 33_333_333  # 30 Hz
BUDGET_US = 1000.0


def _sequence(sensor: str, pairs: int, markers: int) -> list[FramePair]:
    """Rendered pairs of ``markers`` markers moving away and turning, 30 Hz."""
    p = preset(sensor)
    out = []
    for k in range(pairs):
        s = k / max(pairs - 1, 1)
        z = 0.8 + 0.9 * s
        yaw = 25.0 + 10.0 * math.sin(2.0 * math.pi * s)
        truth = tuple(
            MarkerTruth(i, facing((0.25 * (i - (markers - 1) / 2), 0.02, z), yaw, 10.0), 0.15)
            for i in range(markers)
        )
        rng = np.random.default_rng([markers, k])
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


@dataclass
class _CallTimer:
    """CPU time spent in calls of one function, summed until ``take``."""

    ns: int = 0
    calls: int = 0

    def wrap(self, fn: Callable[..., Any]) -> Callable[..., Any]:
        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = time.thread_time_ns()
            try:
                return fn(*args, **kwargs)
            finally:
                self.ns += time.thread_time_ns() - t0
                self.calls += 1

        return timed

    def take(self) -> float:
        """Microseconds since the last ``take``."""
        us, self.ns = self.ns / 1e3, 0
        return us


@contextmanager
def _timing(module: ModuleType, name: str, timer: _CallTimer) -> Iterator[None]:
    """Times every call the pipeline makes of ``module.name`` while the block runs."""
    original = getattr(module, name)
    setattr(module, name, timer.wrap(original))
    try:
        yield
    finally:
        setattr(module, name, original)


@dataclass
class _Figures:
    """Per-pair microseconds of each step, one entry per pair and round."""

    steps: dict[str, list[float]] = field(default_factory=dict)

    def add(self, step: str, us: float) -> None:
        self.steps.setdefault(step, []).append(us)

    def of(self, step: str) -> np.ndarray:
        return np.asarray(self.steps[step])


def _subpix_us(grays: list[np.ndarray], none: Any, params: Any, module_cells: int) -> float:
    """CPU time of OpenCV's SUBPIX refinement on these images: the ``cornerSubPix`` call
    ``detectMarkers`` makes for each marker under SUBPIX, with its window rule (the
    configured window, narrowed to ``relativeCornerRefinmentWinSize`` of the mean module
    size), on the unrefined corners."""
    crit = (
        cv2.TERM_CRITERIA_MAX_ITER | cv2.TERM_CRITERIA_EPS,
        params.cornerRefinementMaxIterations,
        params.cornerRefinementMinAccuracy,
    )
    total = 0
    for gray in grays:
        corners, ids, _ = none.detectMarkers(gray)
        for quad in corners if ids is not None else ():
            pts = np.ascontiguousarray(quad.reshape(4, 2), dtype=np.float32)
            side = float(np.linalg.norm(pts - np.roll(pts, 1, axis=0), axis=1).mean())
            module = side / module_cells
            win = min(
                params.cornerRefinementWinSize,
                max(1, round(params.relativeCornerRefinmentWinSize * module)),
            )
            t0 = time.thread_time_ns()
            cv2.cornerSubPix(gray, pts, (win, win), (-1, -1), crit)
            total += time.thread_time_ns() - t0
    return total / 1e3


def _subpix_in_detection_us(grays: list[np.ndarray], none: Any, subpix: Any) -> float:
    """The same seen from outside: ``detectMarkers`` with SUBPIX minus without, on the
    same images (each detected once untimed first, then none, SUBPIX, SUBPIX, none, which
    cancels a drift). Dominated by the noise of detection itself; a cross-check of the
    mean only."""
    total = 0
    for gray in grays:
        none.detectMarkers(gray)
        times = []
        for detector in (none, subpix, subpix, none):
            t0 = time.thread_time_ns()
            detector.detectMarkers(gray)
            times.append(time.thread_time_ns() - t0)
        total += (times[1] + times[2] - times[0] - times[3]) // 2
    return total / 1e3


def _measure(sensor: str, pairs: list[FramePair], rounds: int) -> _Figures:
    d = load_dictionary(DICT)
    markers = MarkersConfig()
    det = DetectionConfig()

    def processor(refinement: str) -> PairProcessor:
        cfg_c = _with_refinement(det.color, refinement)
        cfg_i = _with_refinement(det.ir, refinement)
        return PairProcessor(
            MarkerDetector(d, markers, cfg_c, "color", "detection.color"),
            MarkerDetector(d, markers, cfg_i, "ir", "detection.ir"),
            FusionConfig(),
        )

    edges, subpix = processor("edges"), processor("subpix")
    grays = [[edges.color.prepare(p.color.image), edges.ir.prepare(p.ir.image)] for p in pairs]
    params = {
        r: build_detector_parameters(_with_refinement(det.color, r)) for r in ("none", "subpix")
    }
    aruco = {r: cv2.aruco.ArucoDetector(d, p) for r, p in params.items()}
    module_cells = d.markerSize + 2 * params["subpix"].markerBorderBits
    refine, cov, fusion = _CallTimer(), _CallTimer(), _CallTimer()
    poses = _CallTimer()
    fig = _Figures()
    for _ in range(rounds):
        (stage,) = build_stages((StageConfig("tracker", TrackerOptions()),), sensor)
        for k, pair in enumerate(pairs):
            fig.add("subpix", _subpix_us(grays[k], aruco["none"], params["subpix"], module_cells))
            fig.add(
                "subpix_outside", _subpix_in_detection_us(grays[k], aruco["none"], aruco["subpix"])
            )
            t0 = time.thread_time_ns()
            subpix.process(pair)
            fig.add("pair_subpix", (time.thread_time_ns() - t0) / 1e3)
            with (
                _timing(retrocam.detect, "refine_edges", refine),
                _timing(retrocam.detect, "with_covariances", cov),
                _timing(retrocam.detect, "estimate_poses", poses),
                _timing(retrocam.detect, "solve_poses", poses),
                _timing(retrocam.detect, "clipped_near", poses),
                _timing(retrocam.pipeline.processor, "fuse", fusion),
            ):
                t0 = time.thread_time_ns()
                result = edges.process(pair)
                fig.add("pair_edges", (time.thread_time_ns() - t0) / 1e3)
            fig.add("line_fits", refine.take())
            fig.add("covariance", cov.take())
            fig.add("poses", poses.take())
            fig.add("fusion", fusion.take())
            t0 = time.thread_time_ns()
            stage.process(result)
            tracker_us = (time.thread_time_ns() - t0) / 1e3
            fig.add("tracker", tracker_us if k > 0 else math.nan)
            fig.add("markers", float(len(result.markers)))
    return fig


def _with_refinement(cfg: StreamDetectorConfig, refinement: str) -> StreamDetectorConfig:
    return replace(cfg, refinement=refinement)  # type: ignore[arg-type]


def _row(name: str, values: np.ndarray, note: str = "") -> str:
    v = values[~np.isnan(values)]
    med, p90 = float(np.median(v)), float(np.percentile(v, 90))
    return f"  {name:<44} {med:8.0f} {p90:8.0f}{('  ' + note) if note else ''}"


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def _load() -> str:
    return " ".join(f"{x:.1f}" for x in os.getloadavg())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=30, help="pairs in the rendered sequence")
    ap.add_argument("--rounds", type=int, default=5, help="times each sequence is run")
    ap.add_argument("--presets", nargs="+", default=["d435", "kinect2"])
    ap.add_argument("--markers", nargs="+", type=int, default=[1, 2])
    args = ap.parse_args()
    cv2.setNumThreads(1)
    print(
        f"machine: {platform.machine()}, {_cpu_model()}, {os.cpu_count()} cores; "
        f"Python {platform.python_version()}, numpy {np.__version__}, OpenCV {cv2.__version__}"
    )
    print(
        "CPU time of the calling thread (OpenCV on 1 thread), us per pair (both streams), "
        f"{args.pairs} pairs x {args.rounds} rounds\n"
    )
    for sensor in args.presets:
        for markers in args.markers:
            pairs = _sequence(sensor, args.pairs, markers)
            load0 = _load()
            fig = _measure(sensor, pairs, args.rounds)
            seen = fig.of("markers")
            line_fits, tracker = fig.of("line_fits"), fig.of("tracker")
            budget = line_fits + tracker
            added = budget + fig.of("poses") + fig.of("covariance") + fig.of("fusion")
            print(
                f"{sensor}, {markers} marker(s) in both streams ({seen.mean():.2f} fused per "
                f"pair); load average {load0} before, {_load()} after"
            )
            print(f"  {'step':<44} {'median':>8} {'p90':>8}")
            print(_row("refinement: OpenCV SUBPIX (its cornerSubPix)", fig.of("subpix")))
            outside = fig.of("subpix_outside")
            print(
                f"  {'  cross-check, detection with minus without':<44} "
                f"mean {outside.mean():.0f} +- {outside.std() / math.sqrt(len(outside)):.0f}"
            )
            print(_row("refinement: edges (SUBPIX + line fits)", fig.of("subpix") + line_fits))
            print(_row("  line fits alone (what edges adds)", line_fits))
            print(_row("poses and covariances (solve, clipped_near)", fig.of("poses")))
            print(_row("  numpy covariance (with_covariances)", fig.of("covariance")))
            print(_row("fusion (fuse, weights: covariance)", fig.of("fusion")))
            print(_row("tracker (TrackerStage.process)", tracker))
            print(_row("line fits + tracker", budget, f"budget {BUDGET_US:.0f}"))
            print(_row("line fits + poses + covariance + fusion + tracker", added))
            floor = fig.of("poses") + fig.of("covariance") + fig.of("fusion") + tracker
            print(_row("floor: poses + covariance + fusion + tracker", floor))
            print(_row("whole pair, edges (PairProcessor.process)", fig.of("pair_edges")))
            print(_row("whole pair, subpix (PairProcessor.process)", fig.of("pair_subpix")))
            print()


if __name__ == "__main__":
    main()
