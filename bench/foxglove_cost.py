"""What the live view costs: the foxglove output's write, and the pipeline beside it.

**Part 1, the output alone** (in this process). Processed synthetic pairs of a
D435 (1280x720 colour, 848x480 IR) and a Kinect V2 (1920x1080 colour, 512x424
16-bit IR) are written to a ``FoxgloveOutput`` at 30 pairs per second, as a
camera would deliver them, in three cases:

- **none**: no client connected;
- **reader**: one client, in another process, subscribed to every topic and
  reading everything (images at the default 10 Hz per stream);
- **stalled**: that client, plus one that subscribed to every topic and never
  reads (a 4 KiB receive buffer: its TCP window fills after a few frames).

Printed per case: the writer thread's CPU time per write (``thread_time``;
the SDK's sending threads are not in it) and its wall time, p50 and p99, and
the process's whole CPU per second (the SDK's threads included, the reading
client's process not).

**Part 2, the pipeline beside it.** ``retrocam run`` replaying ``fakes/d435.mcap``
(1280x720, looping) at half speed, 7.5 pairs per second, as a live
camera (``queue: drop_oldest``), with a ``jsonl`` output and a ``foxglove``
output, through the same three cases one after the other: pairs per second
through jsonl, and each pair's latency from its release by the replay to its
line being readable, p50 and p99. A replay's stamps are the recording's, so
the latency is given above that of the fastest pair of the whole run (the
release time is known only up to a constant: stamp / speed).

``--camera kinect2 --worst`` replays the Kinect fake (1920x1080 colour) with
every pair's images sent at full size and JPEG quality 100, the most the
output can be asked to encode: the pairs per second through jsonl must stay
the camera's, since encoding runs on the output's own thread.

    python bench/foxglove_cost.py [--writes 150] [--seconds 8] [--camera kinect2] [--worst]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from retrocam.outputs.foxglove import FoxgloveOptions, FoxgloveOutput
from tests.conftest import REPO, fusing_processor, synthetic_pairs
from tests.foxglove.client import FoxgloveClient
from tests.foxglove.raw import StalledClient

READER = """
import sys, time
from tests.foxglove.client import FoxgloveClient
c = FoxgloveClient(sys.argv[1])
c.wait_for_topics({"/tf_static"})
c.pump(0.5)
c.subscribe(*c.topics())
print("subscribed", flush=True)
end = time.monotonic() + float(sys.argv[2])
while time.monotonic() < end:
    c.pump(0.2)
    c.received.clear()  # decoded and dropped: the client keeps up, as Foxglove does
"""


def _pct(values: list[float]) -> str:
    a = np.asarray(values)
    return f"{np.percentile(a, 50):8.0f} {np.percentile(a, 99):8.0f}"


def _reader(url: str, seconds: float) -> subprocess.Popen[str]:
    proc = subprocess.Popen(
        [sys.executable, "-c", READER, url, str(seconds)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )
    assert proc.stdout is not None
    assert proc.stdout.readline().strip() == "subscribed"
    return proc


def _channel_ids(url: str) -> list[int]:
    with FoxgloveClient(url) as c:
        c.wait_for_topics({"/tf_static"})
        c.pump(0.5)
        return [ch.id for ch in c.channels.values()]


def _paced(fn: Any, items: list[Any], n: int) -> tuple[list[float], list[float]]:
    """``fn(item)`` ``n`` times at 30 per second: CPU and wall microseconds of each call."""
    cpu, wall = [], []
    t_start = time.monotonic()
    for i in range(n):
        time.sleep(max(0.0, t_start + i / 30.0 - time.monotonic()))
        c0, w0 = time.thread_time_ns(), time.perf_counter_ns()
        fn(items[i % len(items)])
        cpu.append((time.thread_time_ns() - c0) / 1000)
        wall.append((time.perf_counter_ns() - w0) / 1000)
    return cpu, wall


def part1(writes: int) -> None:
    print(f"part 1: the output's write at 30 pairs/s, {writes} writes per case (microseconds)")
    print(
        f"{'camera':8} {'case':8} {'cpu p50':>8} {'cpu p99':>8} {'wall p50':>8} {'wall p99':>8}"
        f" {'proc cpu %':>10}  sent"
    )
    # The measurement's own floor: the same timers around a call that does nothing, at the
    # same pace (waking from a sleep costs the next few microseconds their caches).
    cpu, wall = _paced(lambda _: None, [None], writes)
    print(f"{'-':8} {'no-op':8} {_pct(cpu)} {_pct(wall)} {'':>10}  (a call doing nothing)")
    for preset in ("d435", "kinect2"):
        results = [fusing_processor().process(p) for p in synthetic_pairs(preset, 6)]
        for case in ("none", "reader", "stalled"):
            out = FoxgloveOutput(FoxgloveOptions(port=0))
            reader = stalled = None
            try:
                out.write(results[0])  # advertises the camera's topics
                if case != "none":
                    reader = _reader(out.url, writes / 30.0 + 10)
                if case == "stalled":
                    stalled = StalledClient(out.port, _channel_ids(out.url))
                time.sleep(0.5)
                p0, t_start = time.process_time(), time.monotonic()
                cpu, wall = _paced(out.write, results, writes)
                proc_cpu = 100 * (time.process_time() - p0) / (time.monotonic() - t_start)
            finally:
                if stalled is not None:
                    stalled.close()
                if reader is not None:
                    reader.kill()
                    reader.wait()
                out.close()
            sent = ",".join(f"{k}={v}" for k, v in sorted(out.sent.items()))
            print(f"{preset:8} {case:8} {_pct(cpu)} {_pct(wall)} {proc_cpu:10.1f}  {sent or '-'}")


CONFIG = """\
cameras:
  front: {{backend: replay, source: {source}, loop: true, speed: {speed}, queue: drop_oldest}}
markers: {{sizes_m: {{23: 0.10}}}}
outputs:
  - jsonl: {out}
  - foxglove: {fox}
"""


#: Replay speed: the D435 fake is 15 fps, so 0.5 gives 7.5 pairs/s, which two shared cores
#: sustain (the Kinect fake is 10 fps: 5 pairs/s).
SPEED = 0.5
#: The foxglove output's options: the defaults, or the most work per pair (``--worst``):
#: every pair's images sent, full size, at JPEG quality 100.
FOXGLOVE = "{port: 0}"
WORST = "{port: 0, image_rate_hz: 1000, image_scale: 1.0, max_width: 0, jpeg_quality: 100}"


def part2(seconds: float, camera: str = "d435", speed: float = SPEED, worst: bool = False) -> None:
    work = Path(tempfile.mkdtemp(prefix="retrocam-foxglove-bench-"))
    out = work / "poses.jsonl"
    cfg = work / "bench.yaml"
    source = REPO / "fakes" / f"{camera}.mcap"
    fox = WORST if worst else FOXGLOVE
    cfg.write_text(CONFIG.format(out=out, source=source, speed=speed, fox=fox))
    proc = subprocess.Popen(
        [sys.executable, "-m", "retrocam", "run", "-c", str(cfg)],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    port: list[int] = []

    def read_stderr() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            if m := re.search(r"listening on ws://127\.0\.0\.1:(\d+)", line):
                port.append(int(m.group(1)))

    threading.Thread(target=read_stderr, daemon=True).start()
    arrivals: list[tuple[int, int]] = []  # (host stamp, when readable)
    stop = threading.Event()

    def tail() -> None:
        while not out.exists():
            time.sleep(0.01)
        with out.open() as f:
            buf = ""
            while not stop.is_set():
                chunk = f.read()
                now = time.time_ns()
                if not chunk:
                    time.sleep(0.002)
                    continue
                buf += chunk
                *lines, buf = buf.split("\n")
                arrivals.extend((json.loads(s)["host_stamp_ns"], now) for s in lines if s)

    threading.Thread(target=tail, daemon=True).start()
    try:
        deadline = time.monotonic() + 60
        while not (port and len(arrivals) > 20) and time.monotonic() < deadline:
            time.sleep(0.1)
        url = f"ws://127.0.0.1:{port[0]}"
        print(
            f"\npart 2: retrocam run, the {camera} fake replayed at speed {speed:g} as a live "
            f"camera, jsonl + foxglove {fox}, {seconds:g} s per case"
        )
        print(
            f"{'case':8} {'pairs/s':>8} {'lat p50 ms':>10} {'lat p99 ms':>10}  (above the fastest)"
        )
        reader = stalled = None
        rows: list[tuple[str, float, list[float]]] = []
        for case in ("none", "reader", "stalled"):
            if case == "reader":
                reader = _reader(url, 3 * seconds + 20)
            if case == "stalled":
                stalled = StalledClient(port[0], _channel_ids(url))
            time.sleep(1.0)
            n0, t0 = len(arrivals), time.monotonic()
            time.sleep(seconds)
            got = arrivals[n0:]
            rate = len(got) / (time.monotonic() - t0)
            # A replayed pair is released at (its stamp - the first's) / SPEED after the
            # start, so arrival - stamp / SPEED is a constant plus the pair's latency.
            lat = [(a - s / speed) / 1e6 for s, a in got]
            rows.append((case, rate, lat))
        floor = min(min(lat) for _, _, lat in rows)
        for case, rate, lat in rows:
            rel = np.asarray(lat) - floor
            p50, p99 = np.percentile(rel, 50), np.percentile(rel, 99)
            print(f"{case:8} {rate:8.1f} {p50:10.1f} {p99:10.1f}")
        if stalled is not None:
            stalled.close()
        if reader is not None:
            reader.kill()
    finally:
        stop.set()
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--writes", type=int, default=150)
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--camera", choices=("d435", "kinect2"), default="d435", help="part 2's fake")
    ap.add_argument("--speed", type=float, default=SPEED, help="part 2's replay speed")
    ap.add_argument(
        "--worst", action="store_true", help="part 2: every pair's images, full size, quality 100"
    )
    args = ap.parse_args()
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
        f"Python {platform.python_version()}"
    )
    if args.writes:
        part1(args.writes)
    part2(args.seconds, args.camera, args.speed, args.worst)


if __name__ == "__main__":
    main()
