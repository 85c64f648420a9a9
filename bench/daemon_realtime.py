"""Two cameras in real time through the daemon: drops and end-to-end latency.

A D435-like camera (1280x720 colour + 848x480 IR) and a Kinect-like camera
(1920x1080 colour + 512x424 16-bit IR) replay at 30 fps each, looping, for
``--seconds``, through the whole daemon: replay (decoding), the shared
detection workers, fusion, and publishing on Zenoh (to a subscriber in the
same process: ``TimedZenoh``). Latency is
measured per pair from the moment its camera thread submits it
(``PairResult.submitted_s``) to the moment the Zenoh put for it returned on the
output's own thread ("pair in -> published").
Per camera it also prints the mean per pair of every ``StageTimes`` step
(``retrocam/result.py``; 0 where a step's part does not time it), and for the
whole process the CPU per pair and the cores both cameras keep busy, over the
measured seconds (after the warm-up), the cameras' processes included with
``--camera-processes`` (``pipeline.camera_processes``: each camera, its
detection and fusion in a process of its own).

The clips are rendered once with the synthetic cameras at 30 fps (--frames
pairs each, compressed like fakes/: JPEG colour, lossless IR) into --cache.

    python bench/daemon_realtime.py [--seconds 20] [--frames 30] [--cache /tmp/retrocam-bench]
        [--search full|roi] [--opencv-threads N] [--color-decode auto|bgr|grey]
        [--camera-processes] [--busy N] [--storage compressed|raw]

``--storage raw`` records the clips uncompressed (``sensor_msgs/Image``), so
that no pair is decoded. Reading one still deserialises and copies its 6 MB
from the recording, which costs about what decoding a JPEG does: this is not
the path of a live camera (``bench/live_camera.py`` measures that).

``--busy N`` runs N busy loops beside it for the whole run (other work on the
robot, a planner: each keeps one core busy when it gets it); their CPU is not
counted.

The defaults are the daemon's: ``roi``, OpenCV on one thread (``0``: its own
pool), ``color_decode: auto`` (grey here, as no output takes colour images).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import platform
import resource
import subprocess
import sys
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
from retrocam.ros2.domain import resolve_domain_id
from retrocam.transport.zenoh_config import ZenohOptions


def clip(cache: Path, preset: str, frames: int, raw: bool = False) -> Path:
    """The clip of ``frames`` pairs of ``preset``: compressed as fakes/ are, or ``raw``
    (``sensor_msgs/Image`` in uncompressed chunks: nothing to decode)."""
    path = cache / f"{preset}-{frames}{'-raw' if raw else ''}.mcap"
    if path.exists():
        return path
    cache.mkdir(parents=True, exist_ok=True)
    print(f"rendering {frames} {preset} pairs into {path} ...", flush=True)
    ir: Literal["jpeg", "png"] = "jpeg" if preset == "d435" else "png"
    options = (
        WriterOptions("raw", "raw", chunk_compression="none")
        if raw
        else WriterOptions("jpeg", ir, 85)
    )
    with SyntheticCamera(preset, preset=preset, frames=frames, fps=30, speed=0, seed=7) as cam:
        scene = cam.scene_description()
        with RecordingWriter(path, options, scene) as w:
            for pair in cam.pairs():
                w.write_pair(pair)
    return path


class TimedZenoh(ZenohOutput):
    """The Zenoh output, noting when each result's put has returned.

    The output serialises and puts only what someone subscribes to, so a subscriber
    reads the JSON keys (``<prefix>/**``), as a user's would (``unread`` undeclares
    it). It is declared on the output's own session: its samples are delivered within
    the process, not sent over loopback. No ROS 2 topic has a subscriber, so no ROS 2
    message is built, unless ``ros2_read``: then a second subscriber reads every ROS 2
    topic of the domain (rmw_zenoh's data keys, ``<domain>/**``), as RViz and a
    robot's nodes together would.
    """

    def __init__(
        self, options: ZenohOptions, unread: bool = False, ros2_read: bool = False
    ) -> None:
        super().__init__(options)
        self.reader = self.session.declare_subscriber(f"{self.prefix}/**", lambda sample: None)
        if unread:
            self.reader.undeclare()
        self.ros2_reader = (
            self.session.declare_subscriber(
                f"{resolve_domain_id(options.domain_id)}/**", lambda sample: None
            )
            if ros2_read
            else None
        )
        self.ms: dict[str, list[float]] = {}
        self.times: dict[str, list[StageTimes]] = {}

    def write(self, result: PairResult) -> None:
        super().write(result)
        name = result.pair.camera_name
        self.ms.setdefault(name, []).append((time.monotonic() - result.submitted_s) * 1000.0)
        self.times.setdefault(name, []).append(result.times)


def peak_mb(pid: int) -> float:
    """The peak resident memory of live process ``pid`` in MB (0 when it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return 0.0


def stat_cpu_s(stat: Path) -> float:
    """User + system CPU seconds from a ``/proc`` ``stat`` file (a process's or a thread's)."""
    fields = stat.read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime, stime


def cpu_s(pids: list[int]) -> float:
    """User + system CPU seconds of this process and of the live processes ``pids``."""
    t = os.times()
    total = t.user + t.system
    for pid in pids:
        with contextlib.suppress(OSError):  # gone meanwhile
            total += stat_cpu_s(Path(f"/proc/{pid}/stat"))
    return total


def latency_line(name: str, rate: float, dropped: int, ms: np.ndarray, with_max: bool) -> str:
    """A camera's rate, drops and latency percentiles (``ms``, one per published result)."""
    p50, p90, p99, top = np.percentile(ms, [50, 90, 99, 100]) if len(ms) else (float("nan"),) * 4
    line = (
        f"{name:8s} in {rate:5.1f} pairs/s, dropped {dropped}, "
        f"latency pair in -> published p50 {p50:.1f} ms, p90 {p90:.1f} ms, p99 {p99:.1f} ms"
    )
    return line + (f", max {top:.1f} ms" if with_max else "")


def stage_means_line(name: str, kept: list[StageTimes]) -> str | None:
    """The mean of every ``StageTimes`` step over a camera's results (None without any)."""
    if not kept:
        return None
    steps = ("queued_ms", "detect_color_ms", "detect_ir_ms", "process_ms", *StageTimes.STEPS)
    means = ", ".join(
        f"{s.removesuffix('_ms')} {np.mean([getattr(t, s) for t in kept]):.2f}" for s in steps
    )
    return f"{name:8s} ms per pair, mean: {means}"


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
    ap.add_argument(
        "--camera-processes",
        action="store_true",
        help="pipeline.camera_processes: each camera, its detection and fusion in its own process",
    )
    ap.add_argument(
        "--storage",
        choices=["compressed", "raw"],
        default="compressed",
        help="the clips' images: compressed (JPEG colour, JPEG/PNG IR, decoded per pair) or raw "
        "(uncompressed sensor_msgs/Image: nothing to decode, but each read copies the frame)",
    )
    ap.add_argument(
        "--busy", type=int, default=0, help="busy loops beside the daemon (the robot's other work)"
    )
    args = ap.parse_args()
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.busy)]
    try:
        run(args)
    finally:
        for p in busy:
            p.kill()
            p.wait()


def run(args: argparse.Namespace) -> None:
    cameras = {
        name: {
            "backend": "replay",
            "source": str(clip(args.cache, name, args.frames, args.storage == "raw")),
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
            "pipeline": {
                "workers": args.workers,
                "opencv_threads": args.opencv_threads or None,
                "camera_processes": args.camera_processes,
            },
            "outputs": [{"jsonl": "/dev/null"}],  # replaced by the timed Zenoh output below
        },
        "bench",
        Path.cwd(),
    )
    latency = TimedZenoh(ZenohOptions(listen=("tcp/127.0.0.1:0",)))
    daemon = Daemon(cfg, outputs=[latency])
    t = threading.Thread(target=daemon.run, daemon=True)
    t.start()
    time.sleep(args.warmup)
    pids = [p for r in daemon.runners.values() if (p := getattr(r, "pid", None))]
    base = {k: len(v) for k, v in latency.ms.items()}
    stats0 = {n: daemon.statistics(n) for n in daemon.runners}
    cpu0 = cpu_s(pids)
    wall0 = time.perf_counter()
    time.sleep(args.seconds)
    wall = time.perf_counter() - wall0
    cpu1 = cpu_s(pids)
    # The results of the measured window only (not those published while stopping).
    end = {k: len(v) for k, v in latency.ms.items()}
    child_mb = sum(peak_mb(p) for p in pids)
    stats1 = {n: daemon.statistics(n) for n in daemon.runners}
    out_dropped = daemon.pipeline.output_stats()[latency.name].dropped  # type: ignore[union-attr]
    daemon.request_stop()
    t.join(10)
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    )
    print(
        f"{args.seconds:.0f} s measured after {args.warmup:.0f} s warm-up, {args.workers} workers, "
        f"search {args.search}, OpenCV threads {args.opencv_threads or 'default'}, "
        f"colour decoded to {args.color_decode}, "
        f"{'a process per camera' if args.camera_processes else 'one process'}, "
        f"{args.busy} busy loops beside, {args.storage} clips"
    )
    for name in daemon.runners:
        pairs = stats1[name].pairs_in - stats0[name].pairs_in
        dropped = stats1[name].dropped - stats0[name].dropped
        ms = np.array(latency.ms.get(name, [])[base.get(name, 0) : end.get(name, 0)])
        print(latency_line(name, pairs / wall, dropped, ms, with_max=True))
    print(f"zenoh output queue: {out_dropped} results dropped")
    for name in daemon.runners:
        means = stage_means_line(
            name, latency.times.get(name, [])[base.get(name, 0) : end.get(name, 0)]
        )
        if means:
            print(means)
    cpu = cpu1 - cpu0
    pairs = sum(stats1[n].pairs_in - stats0[n].pairs_in for n in stats1)
    print(f"CPU {cpu / wall:.2f} cores busy on average over the measured {wall:.0f} s")
    print(f"CPU per pair {cpu / max(pairs, 1) * 1000:.1f} ms ({pairs} pairs in)")
    own_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    extra = f" (+ {child_mb:.0f} MB in the cameras' processes)" if pids else ""
    print(f"peak memory {own_mb:.0f} MB{extra}")


if __name__ == "__main__":
    main()
