"""Two cameras in real time through the daemon: drops and end-to-end latency.

A D435-like camera (1280x720 colour + 848x480 IR) and a Kinect-like camera
(1920x1080 colour + 512x424 16-bit IR) replay at 30 fps each, looping, for
``--seconds``, through the whole daemon: replay (decoding), the shared
detection workers, fusion, and publishing on Zenoh (loopback). Latency is
measured per pair from the moment its camera thread submits it to the moment
the Zenoh put for it returned on the output's own thread ("pair in -> published").
Per camera it also prints the mean per pair of every ``StageTimes`` step
(``retrocam/result.py``; 0 where a step's part does not time it), and for the
whole process the CPU per pair and the cores both cameras keep busy.

The clips are rendered once with the synthetic cameras at 30 fps (--frames
pairs each, compressed like fakes/: JPEG colour, lossless IR) into --cache.

    python bench/daemon_realtime.py [--seconds 20] [--frames 30] [--cache /tmp/retrocam-bench]
        [--search full|roi] [--opencv-threads N] [--color-decode auto|bgr|grey]

The defaults are the daemon's: ``roi``, OpenCV on one thread (``0``: its own
pool), ``color_decode: auto`` (grey here, as no output takes colour images).
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import threading
import time
from pathlib import Path
from typing import Literal

import numpy as np

from retrocam.backends.synthetic import SyntheticCamera
from retrocam.config import parse_config
from retrocam.daemon import Daemon
from retrocam.outputs.zenoh import ZenohOutput
from retrocam.recording import RecordingWriter, WriterOptions
from retrocam.result import PairResult, StageTimes
from retrocam.transport.zenoh_config import ZenohOptions


def clip(cache: Path, preset: str, frames: int) -> Path:
    path = cache / f"{preset}-{frames}.mcap"
    if path.exists():
        return path
    cache.mkdir(parents=True, exist_ok=True)
    print(f"rendering {frames} {preset} pairs into {path} ...", flush=True)
    ir: Literal["jpeg", "png"] = "jpeg" if preset == "d435" else "png"
    with SyntheticCamera(preset, preset=preset, frames=frames, fps=30, speed=0, seed=7) as cam:
        scene = cam.scene_description()
        with RecordingWriter(path, WriterOptions("jpeg", ir, 85), scene) as w:
            for pair in cam.pairs():
                w.write_pair(pair)
    return path


class TimedZenoh(ZenohOutput):
    """The Zenoh output, noting when each result's put has returned."""

    def __init__(self, options: ZenohOptions, submitted: dict[tuple[str, int], float]) -> None:
        super().__init__(options)
        self.submitted = submitted
        self.ms: dict[str, list[float]] = {}
        self.times: dict[str, list[StageTimes]] = {}

    def write(self, result: PairResult) -> None:
        super().write(result)
        key = (result.pair.camera_name, result.pair.seq)
        t0 = self.submitted.pop(key, None)
        if t0 is not None:
            self.ms.setdefault(key[0], []).append((time.perf_counter() - t0) * 1000.0)
            self.times.setdefault(key[0], []).append(result.times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--warmup", type=float, default=2.0, help="seconds left out of the figures")
    ap.add_argument("--cache", type=Path, default=Path("/tmp/retrocam-bench"))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument(
        "--search", choices=["full", "roi"], default="roi", help="detection.search.mode"
    )
    ap.add_argument(
        "--opencv-threads",
        type=int,
        default=1,
        help="pipeline.opencv_threads (default 1, the daemon's; 0: OpenCV's own pool)",
    )
    ap.add_argument(
        "--color-decode",
        choices=["auto", "bgr", "grey"],
        default="auto",
        help="the replay cameras' color_decode (auto, the default, is grey here: the Zenoh "
        "output takes no colour images)",
    )
    ap.add_argument(
        "--cameras",
        nargs="+",
        choices=["d435", "kinect2"],
        default=["d435", "kinect2"],
        help="the cameras this daemon runs (one each in two processes: no shared interpreter lock)",
    )
    args = ap.parse_args()
    cameras = {
        name: {
            "backend": "replay",
            "source": str(clip(args.cache, name, args.frames)),
            "loop": True,
            "queue": "drop_oldest",
            "color_decode": args.color_decode,
        }
        for name in args.cameras
    }
    cfg = parse_config(
        {
            "cameras": cameras,
            "markers": {"sizes_m": {23: 0.10}},
            "detection": {"search": {"mode": args.search}},
            "pipeline": {"workers": args.workers, "opencv_threads": args.opencv_threads or None},
            "outputs": [{"jsonl": "/dev/null"}],  # replaced by the timed Zenoh output below
        },
        "bench",
        Path.cwd(),
    )
    submitted: dict[tuple[str, int], float] = {}
    latency = TimedZenoh(ZenohOptions(listen=("tcp/127.0.0.1:0",)), submitted)
    daemon = Daemon(cfg, outputs=[latency])
    original = daemon._submitter

    def stamping(name: str):  # type: ignore[no-untyped-def]
        submit = original(name)

        def wrapped(pair, stop):  # type: ignore[no-untyped-def]
            submitted[(name, pair.seq)] = time.perf_counter()
            return submit(pair, stop)

        return wrapped

    daemon._submitter = stamping  # type: ignore[method-assign]
    t = threading.Thread(target=daemon.run, daemon=True)
    cpu0 = os.times()
    t.start()
    time.sleep(args.warmup)
    base = {k: len(v) for k, v in latency.ms.items()}
    stats0 = {n: daemon.statistics(n) for n in daemon.runners}
    wall0 = time.perf_counter()
    time.sleep(args.seconds)
    wall = time.perf_counter() - wall0
    stats1 = {n: daemon.statistics(n) for n in daemon.runners}
    out_dropped = daemon.pipeline.output_stats()[latency.name].dropped  # type: ignore[union-attr]
    daemon.request_stop()
    t.join(10)
    cpu1 = os.times()
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    )
    print(
        f"{args.seconds:.0f} s measured after {args.warmup:.0f} s warm-up, {args.workers} workers, "
        f"search {args.search}, OpenCV threads {args.opencv_threads or 'default'}, "
        f"colour decoded to {args.color_decode}"
    )
    for name in daemon.runners:
        pairs = stats1[name].pairs_in - stats0[name].pairs_in
        dropped = stats1[name].dropped - stats0[name].dropped
        ms = np.array(latency.ms.get(name, [])[base.get(name, 0) :])
        p50, p90, p99 = np.percentile(ms, [50, 90, 99]) if len(ms) else (float("nan"),) * 3
        print(
            f"{name:8s} in {pairs / wall:5.1f} pairs/s, dropped {dropped}, "
            f"latency pair in -> published p50 {p50:.1f} ms, p90 {p90:.1f} ms, p99 {p99:.1f} ms, max {ms.max():.1f} ms"
        )
    print(f"zenoh output queue: {out_dropped} results dropped")
    steps = ("queued_ms", "detect_color_ms", "detect_ir_ms", "process_ms", *StageTimes.STEPS)
    for name in daemon.runners:
        kept = latency.times.get(name, [])[base.get(name, 0) :]
        if kept:
            means = ", ".join(
                f"{s.removesuffix('_ms')} {np.mean([getattr(t, s) for t in kept]):.2f}"
                for s in steps
            )
            print(f"{name:8s} ms per pair, mean: {means}")
    cpu = (cpu1.user - cpu0.user) + (cpu1.system - cpu0.system)
    processed = sum(s.pairs_in for s in stats1.values())
    print(f"CPU {cpu / (args.seconds + args.warmup):.2f} cores busy on average")
    print(
        f"CPU per pair {cpu / max(processed, 1) * 1000:.1f} ms (whole run, start-up included, "
        f"{processed} pairs)"
    )
    print(f"peak memory {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")


if __name__ == "__main__":
    main()
