"""Live cameras at 30 fps through the daemon: what a pair costs when nothing is decoded.

The other benchmarks replay recordings, so every pair pays for reading and
decoding its images. A live camera's driver hands over raw frames instead.
Without a camera, the nearest thing is the test suite's stand-ins at the one
boundary that needs the device, feeding rendered frames of the synthetic
scene at 30 fps:

- ``--camera d435`` (the default): the software D435
  (``tests/backends/realsense_device.py``: ``rs.software_device``) feeds
  1280x720 colour (YUYV, see below) and 848x480 Y8 IR into the real
  pyrealsense2 SDK, from a thread of its own;
- ``--camera kinect2``: the OpenNI2 stream stand-in
  (``tests/backends/kinect2_device.py``) serves 1920x1080 RGB888 colour and
  512x424 GRAY16 IR to the real ``kinect2`` backend's reading threads, from
  frames converted once (so that the stand-in costs nothing per frame).

``--camera d435 kinect2`` runs both at once in one daemon (two cameras at 30
fps, as on a robot with one of each); ``--camera d435 d435`` two software
D435s. The stand-ins are objects of this process, so the cameras run in the
daemon's process, not in processes of their own.

From there on everything is what runs on a robot: the backend, the daemon,
detection, fusion, the tracker and the Zenoh output (to a subscriber in the
same process; ``--unread``: none; ``--ros2``: every ROS 2 topic as well, as RViz
and a robot's nodes would read them), with the daemon's defaults.

It prints the pairs in and dropped, the latency from a pair's submission to
its Zenoh put returning, the mean of every ``StageTimes`` step (each per
camera), how many of each stream's markers were tracked in place (counted by
a wrapper around the search of one stream, a few microseconds a call), and
the CPU per pair, by thread and in all, less the D435's feeding
thread (the part that
stands in for the camera and its USB transfer). librealsense's syncer runs on
the feeding thread, so about 0.2 ms of its work a pair is left out with it.
The software D435 offers colour in YUYV, a D435's own format, besides BGR8;
as no output here takes colour images, the daemon opens YUYV and detection
reads its luma (the realsense backend's ``color_format: auto``), as it would
on a D435. Had an output taken colour, a real D435's BGR8 would cost
librealsense about 0.46 ms a frame on the host (its ``yuy2_converter``),
which the stand-in's BGR8 would leave out. The scene cycles through four
rendered pairs, as in ``bench/daemon_realtime.py``, so after the first pairs
the markers are tracked; in a loop, the moving marker jumps back every fourth
pair, which no prediction foresees. ``--renders N --back-and-forth`` renders
N pairs (N/30 s of the scene) and plays them back and forth, so that the
markers move on without a jump and turn round at each end, as markers in
front of a robot do.

    python -m bench.live_camera [--camera d435|kinect2 [d435|kinect2]] [--seconds 20]
        [--warmup 5] [--search roi|full] [--unread] [--ros2] [--renders 4] [--back-and-forth]
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bench.daemon_realtime import (
    TimedZenoh,
    cpu_s,
    latency_line,
    stage_means_line,
    stat_cpu_s,
)
from retrocam.backends.base import Camera
from retrocam.config import parse_config
from retrocam.daemon import Daemon
from retrocam.transport.zenoh_config import ZenohOptions


def thread_cpu_s(native_id: int) -> float:
    """User + system CPU seconds of this process's thread ``native_id``."""
    return stat_cpu_s(Path(f"/proc/self/task/{native_id}/stat"))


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


def feeding_s(sources: list[Source]) -> float:
    """CPU seconds of the threads feeding the stand-in devices (0 for those without one)."""
    return sum(
        thread_cpu_s(s.feeder.native_id)
        for s in sources
        if s.feeder is not None and s.feeder.native_id is not None
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--camera",
        choices=["d435", "kinect2"],
        nargs="+",
        default=["d435"],
        help="one camera, or two at once in one daemon",
    )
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
    ap.add_argument(
        "--ros2",
        action="store_true",
        help="a subscriber to every ROS 2 topic too (the output then builds every message)",
    )
    ap.add_argument(
        "--renders", type=int, default=4, help="rendered pairs the stand-ins cycle through"
    )
    ap.add_argument(
        "--back-and-forth",
        action="store_true",
        help="play the renders back and forth rather than in a loop",
    )
    args = ap.parse_args()
    if args.renders < 1:
        ap.error("--renders: at least 1")
    if len(args.camera) > 2:
        ap.error("--camera: one or two cameras")
    names = [k if args.camera.count(k) == 1 else f"{k}_{n}" for n, k in enumerate(args.camera)]

    with tempfile.TemporaryDirectory() as tmp:
        sources: list[Source] = []
        try:
            for name, kind in zip(names, args.camera, strict=True):
                make = d435 if kind == "d435" else kinect2
                sources.append(make(name, Path(tmp) / name, args.renders, args.back_and_forth))
            run(args, sources)
        finally:
            for source in sources:
                source.stop()


@dataclass
class Source:
    """A camera on a stand-in device, its configuration entry, and what feeds it."""

    name: str
    camera: Camera
    entry: dict[str, Any]
    what: str
    feeder: threading.Thread | None = None
    stop: Callable[[], None] = lambda: None


def d435(name: str, _: Path, renders: int, back_and_forth: bool) -> Source:
    """A realsense camera on a software D435 fed at 30 fps from a thread of its own."""
    from retrocam.backends.realsense import RealSenseCamera
    from tests.backends.realsense_device import SoftwareD435

    sw = SoftwareD435(cycle=renders, back_and_forth=back_and_forth)
    for n in range(sw.renders.cycle):  # rendered before the clock starts, not while feeding
        sw.renders.get(n, False)
    sw.start(fps=30)
    camera = RealSenseCamera(name, device=sw.device, emitter="off")
    entry = {"backend": "realsense", "emitter": "off"}
    what = "a software D435 (1280x720 YUYV + 848x480 Y8)"
    return Source(name, camera, entry, what, sw._thread, sw.stop)


def kinect2(name: str, tmp: Path, renders: int, back_and_forth: bool) -> Source:
    """A kinect2 camera on OpenNI2 stream stand-ins paced at 30 fps (no thread of their own)."""
    from retrocam.backends.kinect2 import Kinect2Camera
    from tests.backends.kinect2_device import FakeOniStream, kinect_pair, write_iai_calibration
    from tests.backends.scene_cycle import scene_of

    class ConvertedOnce(FakeOniStream):
        """The stream stand-in with each of its images converted for the driver once."""

        def __init__(self, stream: str) -> None:
            super().__init__(stream, cycle=renders, back_and_forth=back_and_forth)
            self._images: dict[int, Any] = {}

        def image(self, n: int) -> Any:
            key = scene_of(n, self.cycle, self.back_and_forth)
            if key not in self._images:
                self._images[key] = np.ascontiguousarray(super().image(n))
            return self._images[key]

    tmp.mkdir(parents=True, exist_ok=True)
    calib = write_iai_calibration(tmp / "calib", kinect_pair(0))
    streams = {"color": ConvertedOnce("color"), "ir": ConvertedOnce("ir")}
    for s in streams.values():
        for n in range(renders):  # rendered and converted before the clock starts
            s.image(n)
    camera = Kinect2Camera(name, uri="Dummy", calibration=calib, streams=streams)
    entry = {"backend": "kinect2", "calibration": str(calib)}
    what = "Kinect V2 stream stand-ins (1920x1080 RGB888 + 512x424 GRAY16)"
    return Source(name, camera, entry, what)


class TrackedCount:
    """Markers found, and found by tracking in place, by stream optical frame: counted
    around ``search_stream`` where the pair search calls it."""

    def __init__(self) -> None:
        from retrocam.search import guide

        self._lock = threading.Lock()
        self.counts: dict[str, list[int]] = {}
        search = guide.search_stream

        def counted(*args: Any, **kwargs: Any) -> Any:
            dets, cost = search(*args, **kwargs)
            with self._lock:
                c = self.counts.setdefault(args[1].frame_id, [0, 0])
                c[0] += len(dets)
                c[1] += cost.tracked
            return dets, cost

        guide.search_stream = counted  # type: ignore[assignment]

    def snapshot(self) -> dict[str, tuple[int, int]]:
        with self._lock:
            return {k: (v[0], v[1]) for k, v in self.counts.items()}


def run(args: argparse.Namespace, sources: list[Source]) -> None:
    names = [s.name for s in sources]
    tracked = TrackedCount()
    cfg = parse_config(
        {
            "cameras": {s.name: s.entry for s in sources},
            "markers": {"sizes_m": {23: 0.10}},
            "detection": {"search": {"mode": args.search}},
            "outputs": [{"jsonl": "/dev/null"}],  # replaced by the timed Zenoh output below
        },
        "bench",
        Path.cwd(),
    )
    latency = TimedZenoh(
        ZenohOptions(listen=("tcp/127.0.0.1:0",)), unread=args.unread, ros2_read=args.ros2
    )
    daemon = Daemon(cfg, outputs=[latency], cameras={s.name: s.camera for s in sources})
    t = threading.Thread(target=daemon.run, daemon=True)
    t.start()
    try:
        time.sleep(args.warmup)
        # A camera that did not open would be measured as 0 pairs (the daemon goes on
        # without it, reopening it): the figures would be of the other camera alone.
        deadline = time.monotonic() + 10.0  # a short --warmup: wait for the first pairs

        def without_pairs() -> list[str]:
            return [
                n for n in names if n not in daemon.runners or not daemon.statistics(n).pairs_in
            ]

        while (idle := without_pairs()) and time.monotonic() < deadline:
            time.sleep(0.1)
        if idle:
            raise SystemExit(
                f"live_camera: no pairs from {', '.join(idle)} after the warm-up; see the log above"
            )
        base = {n: len(latency.ms.get(n, [])) for n in names}
        stats0 = {n: daemon.statistics(n) for n in names}
        cpu0, feed0, threads0 = cpu_s([]), feeding_s(sources), threads_cpu_s()
        tracked0 = tracked.snapshot()
        wall0 = time.perf_counter()
        time.sleep(args.seconds)
        wall = time.perf_counter() - wall0
        cpu1, feed1, threads1 = cpu_s([]), feeding_s(sources), threads_cpu_s()
        tracked1 = tracked.snapshot()
        stats1 = {n: daemon.statistics(n) for n in names}
        end = {n: len(latency.ms.get(n, [])) for n in names}  # the measured window only
    finally:
        daemon.request_stop()
        t.join(10)
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    )
    print(
        f"{args.seconds:.0f} s measured after {args.warmup:.0f} s warm-up, search {args.search}, "
        + " and ".join(s.what for s in sources)
        + f" at 30 fps, {args.renders} rendered pairs "
        + ("back and forth" if args.back_and_forth else "in a loop")
    )
    pairs = 0
    for n in names:
        got = stats1[n].pairs_in - stats0[n].pairs_in
        pairs += got
        ms = np.array(latency.ms.get(n, [])[base[n] : end[n]])
        dropped = stats1[n].dropped - stats0[n].dropped
        print(latency_line(n, got / wall, dropped, ms, with_max=False))
        means = stage_means_line(n, latency.times.get(n, [])[base[n] : end[n]])
        if means:
            print(means)
    in_place = []
    for frame_id, (found, by_tracking) in sorted(tracked1.items()):
        f0, t0 = tracked0.get(frame_id, (0, 0))
        in_place.append(f"{frame_id} {by_tracking - t0} of {found - f0}")
    print("markers found by tracking in place: " + ", ".join(in_place))
    per_thread = {n: v - threads0.get(n, 0.0) for n, v in threads1.items()}
    shown = sorted(per_thread.items(), key=lambda kv: -kv[1])
    print(
        "CPU per pair by thread: "
        + ", ".join(f"{n} {v / max(pairs, 1) * 1000:.1f} ms" for n, v in shown if v > 0.0)
    )
    feed = feed1 - feed0
    cpu = cpu1 - cpu0 - feed
    if any(s.feeder is not None for s in sources):
        print(f"feeding the stand-ins: {feed / max(pairs, 1) * 1000:.1f} ms of CPU per pair")
    line = (
        f"CPU per pair {cpu / max(pairs, 1) * 1000:.1f} ms, the feeding left out ({pairs} pairs "
        f"in); {cpu / wall:.2f} cores busy"
    )
    if len(sources) == 1:
        line += f"; two such cameras at 30 fps: {2 * 30 * cpu / max(pairs, 1):.2f} cores"
    print(line)


if __name__ == "__main__":
    main()
