"""One live D435 at 30 fps through the daemon: what a pair costs when nothing is decoded.

The other benchmarks replay recordings, so every pair pays for reading and
decoding its images. A live camera's driver hands over raw frames instead.
Without a camera, the nearest thing is ``rs.software_device``: the test suite's
software D435 (``tests/backends/realsense_device.py``, the one place that
stands in for the device's firmware) feeds 1280x720 BGR colour and 848x480 Y8
IR frames of the synthetic scene at 30 fps into the real pyrealsense2 SDK.
From there on everything is what runs on a robot: the ``realsense`` backend,
the daemon, detection, fusion, the tracker and the Zenoh output (to a
subscriber in the same process; ``--unread``: none), with the daemon's
defaults.

It prints the pairs in and dropped, the latency from a pair's submission to
its Zenoh put returning, the mean of every ``StageTimes`` step, and the CPU
per pair: the whole process's, less the feeding thread's (the part that stands
in for the camera and its USB transfer). Two things differ from a real D435,
both small against a pair's total: librealsense's syncer runs on the feeding
thread, so about 0.2 ms of its work a pair is left out with it; and a real
D435 sends colour as YUYV, which librealsense converts to BGR on the host,
while the software device is fed BGR (OpenCV's conversion of a 1280x720 YUYV
frame takes about 0.7 ms here, for scale). The scene is static, as in
``bench/daemon_realtime.py``, so after the first pairs the markers are tracked.

    python -m bench.live_d435 [--seconds 20] [--warmup 5] [--search roi|full] [--unread]
"""

from __future__ import annotations

import argparse
import os
import platform
import threading
import time
from pathlib import Path

import numpy as np

from bench.daemon_realtime import TimedZenoh, cpu_s
from retrocam.backends.realsense import RealSenseCamera
from retrocam.config import parse_config
from retrocam.daemon import Daemon
from retrocam.result import StageTimes
from retrocam.transport.zenoh_config import ZenohOptions
from tests.backends.realsense_device import SoftwareD435


def thread_cpu_s(native_id: int) -> float:
    """User + system CPU seconds of this process's thread ``native_id``."""
    text = Path(f"/proc/self/task/{native_id}/stat").read_text()
    fields = text.rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def threads_cpu_s() -> dict[str, float]:
    """CPU seconds of each of this process's threads, by name: Python's thread names
    where a thread is Python's, else the kernel's (librealsense's, Zenoh's, OpenCV's)."""
    names = {t.native_id: t.name for t in threading.enumerate()}
    out: dict[str, float] = {}
    for task in Path("/proc/self/task").iterdir():
        tid = int(task.name)
        try:
            comm = (task / "comm").read_text().strip()
            cpu = thread_cpu_s(tid)
        except OSError:  # the thread ended meanwhile
            continue
        name = names.get(tid, f"[{comm}]")
        out[name] = out.get(name, 0.0) + cpu
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--warmup", type=float, default=5.0, help="seconds left out of the figures")
    ap.add_argument(
        "--search", choices=["full", "roi"], default="roi", help="detection.search.mode"
    )
    ap.add_argument(
        "--unread",
        action="store_true",
        help="no subscriber to the JSON keys (the output then serialises only each key's first)",
    )
    args = ap.parse_args()

    sw = SoftwareD435()
    for n in range(sw.renders.cycle):  # rendered before the clock starts, not while feeding
        sw.renders.get(n, False)
    sw.start(fps=30)
    feeder = sw._thread
    assert feeder is not None and feeder.native_id is not None
    cfg = parse_config(
        {
            "cameras": {"front": {"backend": "realsense", "emitter": "off"}},
            "markers": {"sizes_m": {23: 0.10}},
            "detection": {"search": {"mode": args.search}},
            "outputs": [{"jsonl": "/dev/null"}],  # replaced by the timed Zenoh output below
        },
        "bench",
        Path.cwd(),
    )
    camera = RealSenseCamera("front", device=sw.device, emitter="off")
    latency = TimedZenoh(ZenohOptions(listen=("tcp/127.0.0.1:0",)), unread=args.unread)
    daemon = Daemon(cfg, outputs=[latency], cameras={"front": camera})
    t = threading.Thread(target=daemon.run, daemon=True)
    t.start()
    try:
        time.sleep(args.warmup)
        base = len(latency.ms.get("front", []))
        stats0 = daemon.statistics("front")
        cpu0, feed0, threads0 = cpu_s([]), thread_cpu_s(feeder.native_id), threads_cpu_s()
        wall0 = time.perf_counter()
        time.sleep(args.seconds)
        wall = time.perf_counter() - wall0
        cpu1, feed1, threads1 = cpu_s([]), thread_cpu_s(feeder.native_id), threads_cpu_s()
        stats1 = daemon.statistics("front")
        end = len(latency.ms.get("front", []))  # the measured window's results only
    finally:
        daemon.request_stop()
        t.join(10)
        sw.stop()
    pairs = stats1.pairs_in - stats0.pairs_in
    ms = np.array(latency.ms.get("front", [])[base:end])
    p50, p90, p99 = np.percentile(ms, [50, 90, 99]) if len(ms) else (float("nan"),) * 3
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    )
    print(
        f"{args.seconds:.0f} s measured after {args.warmup:.0f} s warm-up, search {args.search}, "
        "a software D435 (1280x720 BGR + 848x480 Y8) at 30 fps"
    )
    print(
        f"front    in {pairs / wall:5.1f} pairs/s, dropped {stats1.dropped - stats0.dropped}, "
        f"latency pair in -> published p50 {p50:.1f} ms, p90 {p90:.1f} ms, p99 {p99:.1f} ms"
    )
    kept = latency.times.get("front", [])[base:end]
    if kept:
        steps = ("queued_ms", "detect_color_ms", "detect_ir_ms", "process_ms", *StageTimes.STEPS)
        means = ", ".join(
            f"{s.removesuffix('_ms')} {np.mean([getattr(t, s) for t in kept]):.2f}" for s in steps
        )
        print(f"front    ms per pair, mean: {means}")
    per_thread = {n: v - threads0.get(n, 0.0) for n, v in threads1.items()}
    shown = sorted(per_thread.items(), key=lambda kv: -kv[1])
    print(
        "CPU per pair by thread: "
        + ", ".join(f"{n} {v / max(pairs, 1) * 1000:.1f} ms" for n, v in shown if v > 0.0)
    )
    feed = feed1 - feed0
    cpu = cpu1 - cpu0 - feed
    print(f"feeding the software device: {feed / max(pairs, 1) * 1000:.1f} ms of CPU per pair")
    print(
        f"CPU per pair {cpu / max(pairs, 1) * 1000:.1f} ms, the feeding left out ({pairs} pairs in); "
        f"{cpu / wall:.2f} cores busy; two such cameras at 30 fps: "
        f"{2 * 30 * cpu / max(pairs, 1):.2f} cores"
    )


if __name__ == "__main__":
    main()
