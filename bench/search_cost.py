"""What the search in regions of interest costs and loses against full-frame detection.

A simulated sequence (``moving_sequence``): three markers in front of a
D435 or a Kinect V2 at 30 fps,

- marker 7 (15 cm) swinging sideways at up to 1.9 m/s at 1.0-1.3 m,
  turning as it goes;
- marker 23 (10 cm) entering the view from the right at 1 m/s and stopping;
- marker 3 (15 cm) standing at 1.6 m, then leaving the view to the left at
  1.5 m/s.

Both ``mode: full`` and ``mode: roi`` (each guide) process the same pairs in
this process, one after the other, without a thread pool, so that
``time.process_time`` per pair is the CPU of that pair alone (OpenCV's own
threads included). The modes take turns ``--repeats`` times and each one's
CPU is the median of its repeats, as other work on the machine comes and
goes. Printed per mode:

- recall: markers found per stream over markers wholly in that stream's image
  (ground truth), and how many of the full search's detections each mode
  missed;
- pose error of the fused pose against ground truth (translation mm,
  rotation degrees; RMS over the markers both modes found);
- the frames marker 23 took to be found after the full search first found it;
- CPU per pair (mean and 95th percentile) and its split by step (thread
  time, from ``StreamCost``), wall time per pair (latency).

CPU per pair is printed as the median of the repeats and as their least (other
work on the machine only adds to a turn's CPU), each against ``full``'s.

``--opencv-threads 0 1`` runs every mode with OpenCV's default thread pool (0)
and on one thread (1), taking turns as well, each against ``full`` with the
same setting: in crops OpenCV's pool costs more CPU in waking and waiting
than it does work (docs/performance-and-accuracy.md).

Run: ``python -m bench.search_cost [--sensor d435|kinect2] [--frames 60]
[--opencv-threads 0 1]``.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from retrocam.detect import MarkerDetector
from retrocam.detector_config import MarkersConfig
from retrocam.dictionary import load_dictionary
from retrocam.frame_ids import optical_frame
from retrocam.frames import Frame, FramePair, MarkerTruth
from retrocam.geometry import Transform
from retrocam.pipeline import PairProcessor
from retrocam.result import PairResult
from retrocam.search import SearchConfig
from retrocam.sim.imaging import render_color, render_ir
from retrocam.sim.scene import facing
from retrocam.sim.sensors import preset
from retrocam.stages.se3_filter import so3_log

DICT = "DICT_4X4_50"
FPS = 30.0
#: The id that enters the view, and when (seconds) it starts to move in.
ENTERING = 23


def scene_at(t: float) -> tuple[MarkerTruth, ...]:
    """The three markers at ``t`` seconds (see the module docstring)."""
    swing = 2.0 * math.pi * t / 1.3
    m7 = facing(
        (0.4 * math.sin(swing), 0.1, 1.15 + 0.15 * math.sin(0.7 * swing)),
        yaw_deg=20.0 * math.sin(swing),
        pitch_deg=10.0,
    )
    x23 = 1.6 - 1.0 * min(max(t - 0.2, 0.0), 1.4)
    m23 = facing((x23, -0.25, 1.2), yaw_deg=-10.0, pitch_deg=15.0)
    x3 = -0.3 - 1.5 * max(t - 0.8, 0.0)
    m3 = facing((x3, 0.3, 1.6), yaw_deg=5.0, pitch_deg=20.0)
    return (MarkerTruth(7, m7, 0.15), MarkerTruth(ENTERING, m23, 0.10), MarkerTruth(3, m3, 0.15))


def moving_sequence(
    sensor: str = "d435", frames: int = 60, seed: int = 5, ids: frozenset[int] | None = None
) -> list[FramePair]:
    """Rendered pairs of ``scene_at`` at 30 fps (only the markers ``ids``, when given)."""
    p = preset(sensor)
    rng = np.random.default_rng(seed)
    pairs = []
    for k in range(frames):
        truth = tuple(t for t in scene_at(k / FPS) if ids is None or t.id in ids)
        stamp = 1_700_000_000_000_000_000 + round(k * 1e9 / FPS)
        color = Frame(
            render_color(p, truth, DICT, rng, seed),
            stamp,
            stamp,
            k,
            p.color,
            optical_frame("cam", "color"),
        )
        ir = Frame(
            render_ir(p, truth, DICT, rng, False, seed),
            stamp + p.skew_ns,
            stamp,
            k,
            p.ir,
            optical_frame("cam", "ir"),
        )
        pairs.append(FramePair(color, ir, p.T_color_ir, "cam", k, truth))
    return pairs


def in_view(pair: FramePair, truth: MarkerTruth, stream: str) -> bool:
    """True when the marker's four corners lie inside the stream's image, 2 px in."""
    from retrocam.detect import marker_object_points

    frame = pair.color if stream == "color" else pair.ir
    T = (
        truth.T_color_marker
        if stream == "color"
        else pair.T_color_ir.inverse() @ truth.T_color_marker
    )
    pts = T @ marker_object_points(truth.size_m)
    if np.any(pts[:, 2] <= 0.05):
        return False
    px = frame.model.project(pts)
    w, h = frame.model.size
    return bool(np.all(px >= 2) and np.all(px[:, 0] < w - 2) and np.all(px[:, 1] < h - 2))


def processors(sensor: str = "d435") -> dict[str, PairProcessor]:
    """``full`` and ``roi`` (both guides) processors sharing one pair of detectors."""
    d = load_dictionary(DICT)
    m = MarkersConfig(sizes_m={ENTERING: 0.10})
    color = MarkerDetector(d, m, stream="color")
    ir = MarkerDetector(d, m, stream="ir")
    return {
        "full": PairProcessor(color, ir, search=SearchConfig(mode="full")),
        "roi ir_first": PairProcessor(color, ir, search=SearchConfig(mode="roi", guide="ir_first")),
        "roi none": PairProcessor(color, ir, search=SearchConfig(mode="roi", guide="none")),
    }


@dataclass
class Run:
    """One mode's results and costs over a sequence."""

    results: list[PairResult] = field(default_factory=list)
    cpu_ms: list[float] = field(default_factory=list)
    wall_ms: list[float] = field(default_factory=list)
    steps_ms: dict[str, float] = field(default_factory=dict)
    whole: dict[str, int] = field(default_factory=dict)
    tracked: dict[str, int] = field(default_factory=dict)


def run(proc: PairProcessor, pairs: list[FramePair]) -> Run:
    """Process ``pairs`` in order on this thread, timing each."""
    out = Run()
    for pair in pairs:
        c0, w0 = time.process_time(), time.perf_counter()
        result = proc.process(pair)
        out.cpu_ms.append((time.process_time() - c0) * 1000.0)
        out.wall_ms.append((time.perf_counter() - w0) * 1000.0)
        out.results.append(result)
        costs = proc.last_costs
        if costs is not None and proc.search is not None:
            for stream, cost in zip(("color", "ir"), costs, strict=True):
                for step in ("prepare", "plan", "track", "discovery", "locate", "finish"):
                    key = f"{stream} {step}"
                    out.steps_ms[key] = out.steps_ms.get(key, 0.0) + getattr(cost, f"{step}_ms")
                out.whole[stream] = out.whole.get(stream, 0) + (cost.how == "whole")
                out.tracked[stream] = out.tracked.get(stream, 0) + cost.tracked
    return out


def found(result: PairResult, stream: str) -> set[int]:
    """Ids the stream detected in the pair."""
    return {d.id for d in (result.color if stream == "color" else result.ir)}


def recall(r: Run, pairs: list[FramePair], stream: str) -> float:
    """Markers found over markers wholly in view, in ``stream``."""
    seen = total = 0
    for result, pair in zip(r.results, pairs, strict=True):
        ids = found(result, stream)
        for truth in pair.truth:
            if in_view(pair, truth, stream):
                total += 1
                seen += truth.id in ids
    return seen / max(total, 1)


def missed(r: Run, full: Run, stream: str) -> int:
    """Detections of the full search that ``r`` did not make."""
    return sum(
        len(found(f, stream) - found(g, stream))
        for f, g in zip(full.results, r.results, strict=True)
    )


def pose_errors(r: Run, full: Run, pairs: list[FramePair]) -> tuple[float, float, int]:
    """RMS translation (mm) and rotation (degrees) errors of the fused poses against ground
    truth, over the markers both ``r`` and ``full`` found; and their count."""
    dt: list[float] = []
    dr: list[float] = []
    for a, b, pair in zip(r.results, full.results, pairs, strict=True):
        truth = {t.id: t.T_color_marker for t in pair.truth}
        common = {m.id for m in a.markers} & {m.id for m in b.markers}
        for m in a.markers:
            if m.id in common:
                T: Transform = truth[m.id]
                dt.append(float(np.linalg.norm(m.T_color_marker.t - T.t)) * 1000.0)
                dr.append(math.degrees(float(np.linalg.norm(so3_log(T.R.T @ m.T_color_marker.R)))))
    if not dt:
        return math.nan, math.nan, 0
    return float(np.sqrt(np.mean(np.square(dt)))), float(np.sqrt(np.mean(np.square(dr)))), len(dt)


def first_found(r: Run, marker_id: int) -> int | None:
    """The first pair index where ``marker_id`` was found in either stream."""
    for k, result in enumerate(r.results):
        if any(m.id == marker_id for m in result.markers):
            return k
    return None


def entering_delay(r: Run, full: Run, marker_id: int = ENTERING) -> int | None:
    """Frames after the full search first found ``marker_id`` until ``r`` did (0: same pair)."""
    a, b = first_found(r, marker_id), first_found(full, marker_id)
    if a is None or b is None:
        return None
    return a - b


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sensor", default="d435", choices=["d435", "kinect2"])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--ids", type=int, nargs="*", help="render only these markers (7, 23, 3)")
    ap.add_argument(
        "--opencv-threads",
        type=int,
        nargs="*",
        default=[0],
        help="OpenCV thread counts to run every mode with (0: OpenCV's default)",
    )
    args = ap.parse_args()
    t0 = time.perf_counter()
    ids = frozenset(args.ids) if args.ids else None
    pairs = moving_sequence(args.sensor, args.frames, args.seed, ids)
    default_threads = cv2.getNumThreads()
    print(
        f"{args.sensor}: {len(pairs)} pairs rendered in {time.perf_counter() - t0:.1f} s; "
        f"OpenCV's default thread pool: {default_threads}"
    )
    procs = processors(args.sensor)
    for proc in procs.values():
        run(proc, pairs[:3])  # warm-up: compiled kernels, first allocations
    # The modes (and thread counts) take turns, --repeats times, so that a load that comes
    # and goes on the machine is shared out between them; each one's CPU is its median over
    # the repeats.
    variants = [(name, n) for n in args.opencv_threads for name in procs]
    runs: dict[tuple[str, int], Run] = {}
    cpus: dict[tuple[str, int], list[float]] = {v: [] for v in variants}
    steps: dict[tuple[str, int], list[dict[str, float]]] = {v: [] for v in variants}
    for _ in range(args.repeats):
        for name, threads in variants:
            cv2.setNumThreads(threads or default_threads)
            proc = procs[name]
            if proc.search is not None:
                proc.search.forget("cam")
            runs[name, threads] = run(proc, pairs)
            steps[name, threads].append(runs[name, threads].steps_ms)
            cpus[name, threads].append(float(np.mean(runs[name, threads].cpu_ms)))
    cv2.setNumThreads(default_threads)
    first = args.opencv_threads[0]
    full = runs["full", first]
    for (name, threads), r in runs.items():
        base_cpu = float(np.median(cpus["full", threads]))
        et, er, n = pose_errors(r, full, pairs)
        delay = entering_delay(r, full)
        cpu = float(np.median(cpus[name, threads]))
        label = "OpenCV's default threads" if threads == 0 else f"OpenCV on {threads} thread(s)"
        print(f"\n{name}, {label}")
        print(
            f"  recall color {recall(r, pairs, 'color'):.3f} ir {recall(r, pairs, 'ir'):.3f}; "
            f"missed vs full: color {missed(r, full, 'color')}, ir {missed(r, full, 'ir')}"
        )
        print(f"  fused pose RMS error: {et:.2f} mm, {er:.3f} deg over {n} markers")
        print(f"  marker {ENTERING} found {delay} frames after the full search found it")
        against = ""
        if threads != first:
            ref = float(np.median(cpus["full", first]))
            against = f", {cpu / ref:.2f}x full with the first thread setting"
        # Other work on the machine only adds to a turn's CPU: the least of the repeats is
        # the figure it disturbed least.
        least = min(cpus[name, threads]) / min(cpus["full", threads])
        print(
            f"  CPU per pair: mean {cpu:.1f} ms ({cpu / base_cpu:.2f}x full{against}; "
            f"least of the repeats {min(cpus[name, threads]):.1f} ms, {least:.2f}x full's; repeats "
            f"{', '.join(f'{c:.1f}' for c in cpus[name, threads])}), "
            f"p95 {np.percentile(r.cpu_ms, 95):.1f} ms; wall mean {np.mean(r.wall_ms):.1f} ms, "
            f"p95 {np.percentile(r.wall_ms, 95):.1f} ms"
        )
        if r.steps_ms:
            med = {
                k: float(np.median([turn.get(k, 0.0) for turn in steps[name, threads]]))
                for k in r.steps_ms
            }
            line = ", ".join(f"{k} {v / len(pairs):.2f}" for k, v in med.items() if v)
            print(f"  per pair by step (thread ms, median of the repeats): {line}")
            print(f"  whole-image searches: {r.whole}")
            found_in = {
                stream: sum(len(getattr(res, stream)) for res in r.results)
                for stream in ("color", "ir")
            }
            print(
                "  found by tracking in place: "
                + ", ".join(f"{k} {r.tracked.get(k, 0)} of {n}" for k, n in found_in.items())
            )


if __name__ == "__main__":
    main()
