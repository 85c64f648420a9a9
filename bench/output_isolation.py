"""A stalled output must not slow another: stdout at full rate while a FIFO output drops.

Two cameras replay at 30 fps each (a D435-like and a Kinect-like clip, looping,
with live-camera lanes that drop rather than wait) through ``retrocam run`` in
a subprocess, with two outputs:

- ``stdout``: read by this script as fast as it comes;
- ``jsonl`` into a FIFO that this script drains at one line per 100 ms, so
  that output falls behind by about 50 results a second.

Printed: pairs per second per camera on stdout, lines per second through the
FIFO, the FIFO output's drop count from the daemon's end-of-run log, and how
long the daemon took to stop after SIGTERM.

    python bench/output_isolation.py [--seconds 20] [--frames 30] [--cache /tmp/retrocam-bench]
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

from bench.daemon_realtime import clip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--warmup", type=float, default=3.0, help="seconds left out of the figures")
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--cache", type=Path, default=Path("/tmp/retrocam-bench"))
    ap.add_argument("--drain-s", type=float, default=0.1, help="the FIFO reader's pause per line")
    args = ap.parse_args()
    d435, kinect = clip(args.cache, "d435", args.frames), clip(args.cache, "kinect2", args.frames)
    work = Path(tempfile.mkdtemp(prefix="retrocam-isolation-"))
    fifo = work / "slow.fifo"
    os.mkfifo(fifo)
    cfg = work / "bench.yaml"
    cameras = {
        name: {"backend": "replay", "source": str(src), "loop": True, "queue": "drop_oldest"}
        for name, src in (("d435", d435), ("kinect2", kinect))
    }
    cfg.write_text(
        json.dumps(
            {
                "cameras": cameras,
                "markers": {"sizes_m": {"23": 0.10}},
                "outputs": ["stdout", {"jsonl": {"path": str(fifo), "queue": {"size": 16}}}],
            }
        )
    )
    fifo_lines: list[float] = []
    stop = threading.Event()

    def drain() -> None:
        with fifo.open("rb") as f:  # opening first lets the daemon's open for writing return
            while not stop.is_set():
                line = f.readline()
                if not line:
                    return
                fifo_lines.append(time.monotonic())
                time.sleep(args.drain_s)

    drainer = threading.Thread(target=drain, daemon=True)
    drainer.start()
    proc = subprocess.Popen(
        [sys.executable, "-m", "retrocam", "run", "-c", str(cfg)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None and proc.stderr is not None
    stdout_lines: list[tuple[float, str]] = []

    def read_stdout() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            stdout_lines.append((time.monotonic(), json.loads(line)["camera"]))

    reader = threading.Thread(target=read_stdout, daemon=True)
    reader.start()
    t_start = time.monotonic()
    time.sleep(args.warmup + args.seconds)
    t0, t1 = t_start + args.warmup, time.monotonic()
    sent = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=30)
    stop_s = time.monotonic() - sent
    stop.set()
    span = t1 - t0
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    )
    print(
        f"{args.seconds:.0f} s measured after {args.warmup:.0f} s warm-up; "
        f"FIFO drained every {args.drain_s * 1000:.0f} ms"
    )
    for name in cameras:
        n = sum(1 for t, cam in stdout_lines if cam == name and t0 <= t < t1)
        print(f"stdout  {name:8s} {n / span:5.1f} pairs/s")
    n = sum(1 for t in fifo_lines if t0 <= t < t1)
    print(f"fifo    both     {n / span:5.1f} lines/s")
    for line in stderr.splitlines():
        if re.search(r"output .*(dropped|abandoned)|camera \w+: (stopped|ended)", line):
            print("daemon:", line.split(": ", 1)[-1] if "INFO" in line else line)
    print(f"stopped {stop_s:.2f} s after SIGTERM, exit status {proc.returncode}")


if __name__ == "__main__":
    main()
