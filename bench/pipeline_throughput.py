"""Throughput of the pipeline against a plain sequential loop, on the same recordings.

Both run the same retrocam components over the same pairs, as fast as possible:

- sequential: read a pair (decode), detect colour, detect IR (with solvePnP),
  fuse (average), one after another in one thread;
- pipeline: the daemon's path: an acquisition thread per camera decodes while
  worker threads detect, colour and IR of a pair concurrently.

The clips in fakes/ are looped to ``--pairs`` pairs. Each measurement runs
``--repeat`` times and the median is printed, with the CPU the run used (cores
busy on average) and the bound two cores set: 2 / (CPU seconds per pair).
Note that OpenCV's ArUco detector already parallelises its thresholding, so the
sequential loop is not confined to one core. Also prints per-stage times,
latency percentiles and peak memory.

    python bench/pipeline_throughput.py [--pairs 160] [--workers 2] [--repeat 3]
        [--sequential-threads N] [--pipeline-threads N]
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import cv2
import numpy as np

from retrocam.backends.replay import ReplayCamera
from retrocam.config import parse_config
from retrocam.daemon import Daemon
from retrocam.detect import MarkerDetector, MarkersConfig
from retrocam.dictionary import load_dictionary
from retrocam.fuse import fuse
from retrocam.outputs import Output
from retrocam.result import PairResult

T = TypeVar("T")
FAKES = Path(__file__).resolve().parent.parent / "fakes"
MARKERS = MarkersConfig(sizes_m={23: 0.10})


class Count(Output):
    name = "count"

    def __init__(self) -> None:
        self.n = 0

    def write(self, result: PairResult) -> None:
        self.n += 1

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass


def sequential(clip: str, pairs: int, opencv_threads: int) -> dict[str, float]:
    cv2.setNumThreads(opencv_threads)  # --pipeline-threads changes it process-wide; reset every run
    d = load_dictionary("DICT_4X4_50")
    color = MarkerDetector(d, MARKERS, stream="color")
    ir = MarkerDetector(d, MARKERS, stream="ir")
    stages = {"read": 0.0, "detect_color": 0.0, "detect_ir": 0.0, "fuse": 0.0}
    with ReplayCamera("seq", source=FAKES / clip, speed=0, loop=True) as cam:
        t_start = time.perf_counter()
        for _ in range(pairs):
            t0 = time.perf_counter()
            pair = cam.read()
            t1 = time.perf_counter()
            a = color.detect(pair.color)
            t2 = time.perf_counter()
            b = ir.detect(pair.ir)
            t3 = time.perf_counter()
            fuse(a, b, pair.T_color_ir)
            t4 = time.perf_counter()
            for k, dt in zip(stages, (t1 - t0, t2 - t1, t3 - t2, t4 - t3), strict=True):
                stages[k] += dt
        total = time.perf_counter() - t_start
    out = {f"{k}_ms": v / pairs * 1000 for k, v in stages.items()}
    out["pairs_per_s"] = pairs / total
    return out


def pipelined(
    clips: list[str], pairs: int, workers: int, opencv_threads: int | None = 1
) -> tuple[float, dict[str, dict[str, float | None]]]:
    cameras = {
        Path(c).stem: {"backend": "replay", "source": str(FAKES / c), "speed": 0, "loop": True}
        for c in clips
    }
    cfg = parse_config(
        {
            "cameras": cameras,
            "markers": {"sizes_m": {23: 0.10}},
            "pipeline": {"workers": workers, "opencv_threads": opencv_threads},
        },
        "bench",
        FAKES.parent,
    )
    out = Count()
    daemon = Daemon(cfg, outputs=[out])
    target = pairs * len(clips)

    def stop_when_done() -> None:
        while out.n < target:
            time.sleep(0.005)
        daemon.request_stop()

    threading.Thread(target=stop_when_done, daemon=True).start()
    t0 = time.perf_counter()
    daemon.run()
    elapsed = time.perf_counter() - t0
    assert daemon.pipeline is not None
    stats = {}
    for name in cameras:
        c = daemon.pipeline.counters(name)
        stats[name] = {
            "detect_color_p50_ms": c.detect_color_ms.percentile(50),
            "detect_ir_p50_ms": c.detect_ir_ms.percentile(50),
            "latency_p50_ms": c.latency_ms.percentile(50),
            "latency_p99_ms": c.latency_ms.percentile(99),
        }
    return out.n / elapsed, stats


def measured(fn: Callable[[], T], repeat: int) -> tuple[T, float]:
    """The median-throughput run of ``fn`` and the cores it kept busy on average."""
    runs = []
    for _ in range(repeat):
        c0, w0 = os.times(), time.perf_counter()
        value = fn()
        c1, w1 = os.times(), time.perf_counter()
        cpu = (c1.user - c0.user) + (c1.system - c0.system)
        runs.append((value, cpu / (w1 - w0)))
    runs.sort(key=lambda r: _rate(r[0]))
    return runs[len(runs) // 2]


def _rate(value: object) -> float:
    if isinstance(value, dict):
        return float(value["pairs_per_s"])
    if isinstance(value, tuple):
        return float(value[0])
    raise TypeError(value)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=160, help="pairs per clip")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument(
        "--repeat", type=int, default=3, help="runs per measurement; the median is shown"
    )
    parser.add_argument(
        "--sequential-threads",
        type=int,
        default=cv2.getNumThreads(),
        help="OpenCV threads for the sequential loop (default: OpenCV's own, one per core)",
    )
    parser.add_argument(
        "--pipeline-threads",
        type=int,
        default=None,
        help="OpenCV threads inside the pipeline (default: OpenCV's own, as the daemon)",
    )
    args = parser.parse_args()
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"OpenCV {cv2.__version__}, numpy {np.__version__}; OpenCV threads: sequential "
        f"{args.sequential_threads}, pipeline {args.pipeline_threads or 'default'}; {args.workers} workers"
    )
    for clip in ("d435.mcap", "kinect2.mcap"):
        seq, seq_cores = measured(
            lambda c=clip: sequential(c, args.pairs, args.sequential_threads), args.repeat
        )
        (par, stats), par_cores = measured(
            lambda c=clip: pipelined([c], args.pairs, args.workers, args.pipeline_threads),
            args.repeat,
        )
        s = stats[Path(clip).stem]
        cpu_ms = seq_cores / seq["pairs_per_s"] * 1000
        print(f"\n{clip} ({args.pairs} pairs, median of {args.repeat})")
        print(
            f"  sequential: {seq['pairs_per_s']:6.1f} pairs/s, {seq_cores:.2f} cores busy; per pair: read+decode "
            f"{seq['read_ms']:.1f} ms, detect color {seq['detect_color_ms']:.1f} ms, detect ir "
            f"{seq['detect_ir_ms']:.1f} ms, fuse {seq['fuse_ms']:.2f} ms ({cpu_ms:.1f} ms CPU)"
        )
        print(
            f"  pipeline:   {par:6.1f} pairs/s, {par_cores:.2f} cores busy ({par / seq['pairs_per_s']:.2f}x "
            f"sequential; two cores allow {2000 / cpu_ms:.0f}); detect p50 color {s['detect_color_p50_ms']:.1f} ms, "
            f"ir {s['detect_ir_p50_ms']:.1f} ms; pair-in to fused p50 {s['latency_p50_ms']:.1f} ms, "
            f"p99 {s['latency_p99_ms']:.1f} ms"
        )
    both, stats = pipelined(
        ["d435.mcap", "kinect2.mcap"], args.pairs, args.workers, args.pipeline_threads
    )
    print(f"\nboth clips at once through one daemon: {both:.1f} pairs/s in total")
    for name, s in stats.items():
        print(
            f"  {name}: pair-in to fused p50 {s['latency_p50_ms']:.1f} ms, p99 {s['latency_p99_ms']:.1f} ms"
        )
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"\npeak resident memory: {peak_mb:.0f} MB")


if __name__ == "__main__":
    main()
