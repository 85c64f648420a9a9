"""Throughput of the pipeline against a plain sequential loop, and where each pair's time goes.

Both run the same retrocam components over the same pairs, as fast as possible:

- sequential: read a pair (decode), detect colour, detect IR (with solvePnP),
  fuse (average), one after another in one thread;
- pipeline: the daemon's path: an acquisition thread per camera decodes while
  worker threads detect, colour and IR of a pair concurrently, then the
  tracker and a jsonl output to /dev/null (the contract serialised per pair).

The clips in fakes/ are looped to ``--pairs`` pairs. Each measurement runs
``--repeat`` times and the median is printed, with the CPU the run used (cores
busy on average) and the bound two cores set: 2 / (CPU seconds per pair).
OpenCV's ArUco detector already parallelises its thresholding, so the
sequential loop is not confined to one core.

Per stage, for the pipeline run: the mean and 99th percentile per pair of
every ``StageTimes`` field (``retrocam/result.py``; a step its part does not
time shows 0) and of the output's write, the process's CPU per pair, what two
cameras at 30 fps would keep busy (60 x CPU per pair), and the latency from a
pair being queued to its fused result. It runs once per detection search mode
the configuration offers (``detection.search.mode``: ``full``, today's
full-frame detector, and ``roi``), in the same process.

    python -m bench.pipeline_throughput [--pairs 160] [--workers 2] [--repeat 3]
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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import cv2
import numpy as np

from retrocam.backends.replay import ReplayCamera
from retrocam.config import parse_config
from retrocam.daemon import Daemon
from retrocam.detect import MarkerDetector
from retrocam.detector_config import MarkersConfig
from retrocam.dictionary import load_dictionary
from retrocam.errors import ConfigError
from retrocam.fuse import fuse
from retrocam.outputs.jsonl import JsonlFileOptions, JsonlFileOutput
from retrocam.result import PairResult, StageTimes

T = TypeVar("T")
FAKES = Path(__file__).resolve().parent.parent / "fakes"
MARKERS = MarkersConfig(sizes_m={23: 0.10})
#: What the per-stage table shows, in pipeline order; "output" is the jsonl write.
ROWS = (
    "decode_ms",
    "queued_ms",
    "tone_map_ms",
    "discovery_ms",
    "roi_detect_ms",
    "refine_ms",
    "pnp_ms",
    "detect_color_ms",
    "detect_ir_ms",
    "fuse_ms",
    "process_ms",
    "stages_ms",
    "output_ms",
)


class TimedJsonl(JsonlFileOutput):
    """The jsonl output to /dev/null, keeping each result's times and its own write time."""

    def __init__(self) -> None:
        super().__init__(JsonlFileOptions(Path(os.devnull)))
        self.times: list[StageTimes] = []
        self.output_ms: list[float] = []

    def write(self, result: PairResult) -> None:
        t0 = time.thread_time()
        super().write(result)
        self.output_ms.append((time.thread_time() - t0) * 1000.0)
        self.times.append(result.times)


@dataclass
class Run:
    """One pipeline run: its rate, CPU, per-stage times and latency per camera."""

    pairs_per_s: float
    cpu_s: float
    pairs: int
    stages: dict[str, list[float]] = field(default_factory=dict)
    latency: dict[str, tuple[float | None, float | None]] = field(default_factory=dict)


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
    clips: list[str],
    pairs: int,
    workers: int,
    opencv_threads: int | None = 1,
    search: str | None = None,
) -> Run:
    cameras = {
        Path(c).stem: {"backend": "replay", "source": str(FAKES / c), "speed": 0, "loop": True}
        for c in clips
    }
    raw: dict[str, Any] = {
        "cameras": cameras,
        "markers": {"sizes_m": {23: 0.10}},
        "pipeline": {"workers": workers, "opencv_threads": opencv_threads},
    }
    if search is not None:
        raw["detection"] = {"search": {"mode": search}}
    cfg = parse_config(raw, "bench", FAKES.parent)
    out = TimedJsonl()
    daemon = Daemon(cfg, outputs=[out])
    target = pairs * len(clips)
    done = threading.Event()
    measured: dict[str, float] = {}

    def stop_when_done() -> None:
        # The clock starts at the first result, so that start-up (imports done, the
        # kernels' cache load, opening the recordings) is not charged to the pairs.
        while not out.times:
            time.sleep(0.001)
        c0, w0, n0 = os.times(), time.perf_counter(), len(out.times)
        while len(out.times) < target:
            time.sleep(0.002)
        c1, w1, n1 = os.times(), time.perf_counter(), len(out.times)
        measured.update(
            cpu=(c1.user - c0.user) + (c1.system - c0.system), wall=w1 - w0, pairs=n1 - n0
        )
        daemon.request_stop()
        done.set()

    threading.Thread(target=stop_when_done, daemon=True).start()
    daemon.run()
    done.wait(30)
    assert daemon.pipeline is not None
    n = int(measured["pairs"])
    run = Run(n / measured["wall"], measured["cpu"], n)
    for name in ROWS:
        if name == "output_ms":
            run.stages[name] = out.output_ms
        else:
            run.stages[name] = [getattr(t, name) for t in out.times]
    for name in cameras:
        c = daemon.pipeline.counters(name)
        run.latency[name] = (c.latency_ms.percentile(50), c.latency_ms.percentile(99))
    return run


def measured(fn: Callable[[], T], repeat: int, rate: Callable[[T], float]) -> tuple[T, float]:
    """The median-throughput run of ``fn`` and the cores it kept busy on average."""
    runs = []
    for _ in range(repeat):
        c0, w0 = os.times(), time.perf_counter()
        value = fn()
        c1, w1 = os.times(), time.perf_counter()
        cpu = (c1.user - c0.user) + (c1.system - c0.system)
        runs.append((value, cpu / (w1 - w0)))
    runs.sort(key=lambda r: rate(r[0]))
    return runs[len(runs) // 2]


def stage_table(runs: dict[str, Run]) -> None:
    """Mean / p99 per pair of every stage, one column per search mode."""
    modes = list(runs)
    print(f"  {'ms per pair, mean / p99':24s}" + "".join(f"{m:>20s}" for m in modes))
    for name in ROWS:
        cells = []
        for m in modes:
            v = np.asarray(runs[m].stages[name])
            cells.append(f"{v.mean():8.2f} / {np.percentile(v, 99):7.2f}" if len(v) else "-")
        print(f"  {name.removesuffix('_ms'):24s}" + "".join(f"{c:>20s}" for c in cells))
    cpu = {m: r.cpu_s / r.pairs * 1000 for m, r in runs.items()}
    print(f"  {'CPU per pair (process)':24s}" + "".join(f"{cpu[m]:15.2f} ms  " for m in modes))
    print(
        f"  {'2 cameras x 30 fps':24s}"
        + "".join(f"{cpu[m] * 60 / 1000:12.2f} cores  " for m in modes)
    )
    for cam in runs[modes[0]].latency:
        cells = []
        for m in modes:
            p50, p99 = runs[m].latency[cam]
            cells.append(f"{p50 or float('nan'):6.1f} / {p99 or float('nan'):6.1f} ms")
        print(f"  {'latency p50/p99 ' + cam:24s}" + "".join(f"{c:>20s}" for c in cells))


def search_modes() -> list[str | None]:
    """The detection search modes the configuration offers; [None] before it had any."""
    camera = {"c": {"backend": "replay", "source": str(FAKES / "d435.mcap")}}
    modes: list[str | None] = []
    for mode in ("full", "roi"):
        try:
            raw = {"cameras": camera, "detection": {"search": {"mode": mode}}}
            parse_config(raw, "bench", FAKES.parent)
        except ConfigError:
            continue
        modes.append(mode)
    return modes or [None]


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
        default=1,
        help="OpenCV threads inside the pipeline (default 1, the daemon's; 0: OpenCV's own)",
    )
    args = parser.parse_args()
    args.pipeline_threads = args.pipeline_threads or None  # 0: OpenCV's own pool
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"OpenCV {cv2.__version__}, numpy {np.__version__}; OpenCV threads: sequential "
        f"{args.sequential_threads}, pipeline {args.pipeline_threads or 'default'}; {args.workers} workers; "
        f"load average {os.getloadavg()[0]:.1f}"
    )
    modes = search_modes()
    for clip in ("d435.mcap", "kinect2.mcap"):
        seq, seq_cores = measured(
            lambda c=clip: sequential(c, args.pairs, args.sequential_threads),
            args.repeat,
            lambda v: v["pairs_per_s"],
        )
        runs: dict[str, Run] = {}
        for mode in modes:
            run, _ = measured(
                lambda c=clip, m=mode: pipelined(
                    [c], args.pairs, args.workers, args.pipeline_threads, m
                ),
                args.repeat,
                lambda r: r.pairs_per_s,
            )
            runs[mode or "pipeline"] = run
        cpu_ms = seq_cores / seq["pairs_per_s"] * 1000
        print(f"\n{clip} ({args.pairs} pairs, median of {args.repeat})")
        print(
            f"  sequential: {seq['pairs_per_s']:6.1f} pairs/s, {seq_cores:.2f} cores busy; per pair: read+decode "
            f"{seq['read_ms']:.1f} ms, detect color {seq['detect_color_ms']:.1f} ms, detect ir "
            f"{seq['detect_ir_ms']:.1f} ms, fuse {seq['fuse_ms']:.2f} ms ({cpu_ms:.1f} ms CPU)"
        )
        for mode, run in runs.items():
            print(
                f"  pipeline ({mode}): {run.pairs_per_s:6.1f} pairs/s, "
                f"{run.cpu_s / run.pairs * 1000:.1f} ms CPU per pair "
                f"({run.pairs_per_s / seq['pairs_per_s']:.2f}x sequential)"
            )
        stage_table(runs)
    both = pipelined(
        ["d435.mcap", "kinect2.mcap"], args.pairs, args.workers, args.pipeline_threads, modes[0]
    )
    print(
        f"\nboth clips at once through one daemon ({modes[0] or 'default'}): "
        f"{both.pairs_per_s:.1f} pairs/s in total"
    )
    for name, (p50, p99) in both.latency.items():
        print(
            f"  {name}: pair-in to fused p50 {p50 or float('nan'):.1f} ms, p99 {p99 or float('nan'):.1f} ms"
        )
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"\npeak resident memory: {peak_mb:.0f} MB")


if __name__ == "__main__":
    main()
