"""What the robot frame adds to a result's latency: from a camera's result to its robot result.

Cameras are simulated at their frame rate by threads that play the cameras'
delivery threads: each hands a result (one marker with a covariance, posed
consistently from its mount) to a ``RobotFuser`` when the pair's processing
would have finished, ``delay_ms`` after its stamp plus a uniform jitter. A
capture output notes when each robot result is written on its own thread. The
latency of a camera's result is the time from its ``submit`` to the write of
the robot result that carries it; for a fused marker the first camera's
result waits for the second, the second's does not.

Scenarios (``SCENARIOS``):

- ``one``: one mounted camera: no waiting, the fuser's own cost;
- ``two_shared``: two cameras see the same marker, stamps 5 ms apart: the
  first result of each instant waits for the second;
- ``two_disjoint``: two cameras, each its own marker: nobody waits;
- ``two_one_stops``: two cameras share a marker, one stops half-way: the
  other waits for at most ``wait_ms`` a few times, then not at all.

``measure(scenario, ...)`` returns the figures as a dict, so another
benchmark can run the same load with further outputs attached (``extra``:
outputs that take robot results, e.g. a ROS 2 publisher).

Run: ``python -m bench.robot_latency [--seconds 5] [--fps 30]``.
"""

from __future__ import annotations

import argparse
import math
import threading
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from retrocam.camera_model import CameraModel
from retrocam.frame_ids import CameraFrames
from retrocam.frames import Frame, FramePair
from retrocam.fuse import MarkerPose
from retrocam.geometry import Transform
from retrocam.outputs.base import Output
from retrocam.outputs.worker import OutputWorker
from retrocam.result import PairResult
from retrocam.robot.config import MountConfig, RobotConfig
from retrocam.robot.frames import CameraPlacement, FrameTree
from retrocam.robot.multi_camera import RobotFuser
from retrocam.robot.result import RobotResult

SCENARIOS = ("one", "two_shared", "two_disjoint", "two_one_stops")
START_NS = 1_700_000_000_000_000_000
_TINY = CameraModel.pinhole(8, 6, 5.0)
_MOUNTS = {
    "left": MountConfig(xyz=(0.0, 0.3, 0.4), rpy=(0.0, 0.0, -0.2)),
    "right": MountConfig(xyz=(0.0, -0.3, 0.4), rpy=(0.0, 0.0, 0.2)),
}
_T_BASE_MARKER = Transform.from_euler_xyz((0.0, -math.pi / 2, 0.0), (1.5, 0.0, 0.4))
_COV = np.diag([0.002, 0.002, 0.008, 0.01, 0.01, 0.004]) ** 2


class _Capture(Output):
    takes_robot = True

    def __init__(self) -> None:
        self.name = "capture"
        self.written: list[tuple[float, RobotResult]] = []

    def write(self, result: PairResult) -> None:
        pass

    def write_robot(self, result: RobotResult) -> None:
        self.written.append((time.perf_counter(), result))


def _result(tree: FrameTree, camera: str, seq: int, stamp: int, marker_id: int) -> PairResult:
    color = Frame(np.zeros((6, 8, 3), np.uint8), stamp, stamp, seq, _TINY)
    ir = Frame(np.zeros((6, 8), np.uint8), stamp, stamp, seq, _TINY)
    pair = FramePair(color, ir, Transform.identity(), camera, seq, host_stamp=stamp)
    T_out = tree.T_output_color_optical(camera)
    assert T_out is not None
    marker = MarkerPose(marker_id, ("color",), T_out.inverse() @ _T_BASE_MARKER, cov=_COV)
    return PairResult(pair, (), (), (marker,))


def _percentiles(values: Sequence[float]) -> dict[str, float | None]:
    if not values:
        return {"n": 0, "p50": None, "p99": None, "max": None}
    a = np.asarray(values) * 1000.0
    return {
        "n": len(a),
        "p50": round(float(np.percentile(a, 50)), 3),
        "p99": round(float(np.percentile(a, 99)), 3),
        "max": round(float(a.max()), 3),
    }


def measure(
    scenario: str = "two_shared",
    seconds: float = 5.0,
    fps: float = 30.0,
    delay_ms: float = 25.0,
    jitter_ms: float = 5.0,
    robot: RobotConfig | None = None,
    extra: Sequence[Output] = (),
    seed: int = 0,
) -> dict[str, Any]:
    """Run ``scenario`` for ``seconds`` and return its latency figures (ms).

    Returns ``{"scenario", "latency_ms": {"n", "p50", "p99", "max"}, "first_ms",
    "second_ms", "counters"}``: ``latency_ms`` over every camera result that
    reached a robot result, ``first_ms`` / ``second_ms`` over the earlier and the
    later contribution of fused markers, ``counters`` the fuser's.
    """
    if scenario not in SCENARIOS:
        msg = f"unknown scenario {scenario!r} (known: {', '.join(SCENARIOS)})"
        raise ValueError(msg)
    names = ("left",) if scenario == "one" else ("left", "right")
    tree = FrameTree.build({n: CameraPlacement(CameraFrames.of(n), _MOUNTS[n]) for n in names})
    capture = _Capture()
    workers = [OutputWorker(o, "drop_oldest", 256) for o in (capture, *extra)]
    for w in workers:
        w.start()
    fuser = RobotFuser(tree, robot or RobotConfig(), workers, lambda i: 0.15)
    fuser.start()
    submitted: dict[tuple[str, int], float] = {}
    lock = threading.Lock()
    frames = int(seconds * fps)
    period_ns = round(1e9 / fps)
    t0 = time.perf_counter() + 0.05

    def camera(index: int, name: str) -> None:
        rng = np.random.default_rng([seed, index])
        offset_ns = index * 5_000_000  # the second camera's stamps lag by 5 ms
        marker_id = 7 if scenario != "two_disjoint" else 7 + index
        last = frames // 2 if scenario == "two_one_stops" and index == 1 else frames
        for k in range(last):
            due = (
                t0
                + (k * period_ns + offset_ns) / 1e9
                + (delay_ms + rng.uniform(0, jitter_ms)) / 1e3
            )
            time.sleep(max(0.0, due - time.perf_counter()))
            result = _result(tree, name, k, START_NS + k * period_ns + offset_ns, marker_id)
            with lock:
                submitted[(name, k)] = time.perf_counter()
            fuser.submit(result)

    threads = [threading.Thread(target=camera, args=(i, n)) for i, n in enumerate(names)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    time.sleep(0.2)
    fuser.close()
    fuser.join(2.0)
    for w in workers:
        w.close(2.0)
    latency, first, second = [], [], []
    for written, r in capture.written:
        for m in r.markers:
            waits = sorted(written - submitted[(c.camera, c.seq)] for c in m.contributions)
            latency += waits
            if len(waits) == 2:
                first.append(waits[1])
                second.append(waits[0])
    return {
        "scenario": scenario,
        "latency_ms": _percentiles(latency),
        "first_ms": _percentiles(first),
        "second_ms": _percentiles(second),
        "counters": fuser.counters(),
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--scenario", choices=SCENARIOS, action="append")
    args = parser.parse_args(argv)
    print(
        f"{'scenario':<15} {'results':>7} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8}"
        f" {'first p50':>9} {'first p99':>9} {'timeouts':>8} {'fused':>6} {'single':>6}"
    )
    for scenario in args.scenario or SCENARIOS:
        r = measure(scenario, args.seconds, args.fps)
        lat, first, c = r["latency_ms"], r["first_ms"], r["counters"]
        print(
            f"{scenario:<15} {lat['n']:>7} {lat['p50']!s:>8} {lat['p99']!s:>8} {lat['max']!s:>8}"
            f" {first['p50']!s:>9} {first['p99']!s:>9} {c['timeouts']:>8} {c['fused']:>6}"
            f" {c['single']:>6}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
