"""Latency from a frame pair to its robot-frame ROS 2 message, with one and with two cameras.

The whole daemon runs: mounted synthetic D435-like cameras (paced, ``--fps``),
the detection workers, fusion, the tracker, the robot-frame fuser, and the
zenoh output as a native rmw_zenoh node on loopback. A subscriber in this
process, on its own Zenoh session, takes the fused ``/marker_poses``
(``geometry_msgs/PoseArray`` in ``base_link``) and each camera's
``/<camera>/marker_poses`` from their rmw_zenoh data keys and decodes them.

Rendering a D435 frame costs more than detecting it, and on a small machine
it would hold the cameras far below ``--fps``. So each camera's first
``--loop`` frames are rendered once, before the daemon starts, and replayed
in a loop with fresh stamps (``CachedRender``): the camera stays a paced live
source whose host stamps follow real time, and the figures are the
pipeline's, not the renderer's.

Latency of a message: the host time it was decoded by the subscriber minus
the host time its pair was handed to the pipeline (the camera thread's
submit, after the frame was rendered). A fused message is matched to its pair
by its header stamp, which is the latest contributing pair's host stamp.
With two cameras the fuser waits, per marker, for the other camera's pair of
the same instant (``robot.wait_ms``), so its figure includes that wait.

It first times building and CDR-encoding each message of one pair (thread
CPU time, median), which is what a topic without subscribers saves. Then it
splits a fused message's way into its two steps, without images or
detection (``ros2_part``, on ``bench/robot_latency.measure``): the fuser's
(a camera's result -> its robot result written) and the ROS 2 step's (the
zenoh output takes the robot result -> a subscriber has decoded it).

Only messages with at least one pose are counted (the synthetic marker
leaves the view at times), so a topic's message rate may be below the pair rate.

    python bench/ros2_latency.py [--seconds 15] [--fps 15] [--warmup 3] [--loop 30]
"""

from __future__ import annotations

import argparse
import os
import platform
import socket
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from retrocam.backends.synthetic import SyntheticCamera
from retrocam.config import parse_config
from retrocam.daemon import Daemon
from retrocam.recording.messages import time_to_ns, typestore

POSES = "geometry_msgs/msg/PoseArray"
SEED = 7


class CachedRender:
    """``SyntheticCamera.render`` from frames rendered once, restamped for frame ``n``."""

    def __init__(self, names: list[str], fps: float, loop: int) -> None:
        self.loop = loop
        self.frames: dict[tuple[str, int], Any] = {}
        self.original = SyntheticCamera.render
        for name in names:
            cam = SyntheticCamera(name, preset="d435", fps=fps, speed=0, seed=SEED)
            for k in range(loop):
                self.frames[(name, k)] = self.original(cam, k)

    def __call__(self, cam: SyntheticCamera, n: int) -> Any:
        base = self.frames[(cam.name, n % self.loop)]
        shift = round(n * 1e9 / cam.fps) - round((n % self.loop) * 1e9 / cam.fps)
        now = cam.now_ns()
        return replace(
            base,
            color=replace(base.color, stamp_ns=base.color.stamp_ns + shift, host_stamp_ns=now),
            ir=replace(base.ir, stamp_ns=base.ir.stamp_ns + shift, host_stamp_ns=now),
            host_stamp=base.host_stamp + shift,
        )


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def config(cameras: list[str], fps: float, port: int) -> Any:
    # The same scene (seed) and mount for every camera, so the fuser's gate keeps them together.
    cams = {
        name: {
            "backend": "synthetic",
            "preset": "d435",
            "fps": fps,
            "seed": SEED,
            "mount": {"xyz": [0.2, 0.0, 0.5], "rpy": [0.0, 0.2, 0.0]},
        }
        for name in cameras
    }
    return parse_config(
        {
            "cameras": cams,
            "markers": {"sizes_m": {23: 0.10}},
            "outputs": [{"zenoh": {"listen": [f"tcp/127.0.0.1:{port}"], "connect": []}}],
        },
        "bench",
        Path.cwd(),
    )


def run(cameras: list[str], args: argparse.Namespace) -> None:
    render = CachedRender(cameras, args.fps, args.loop)

    def patched(cam: SyntheticCamera, n: int) -> Any:  # a function binds as a method; render not
        return render(cam, n)

    SyntheticCamera.render = patched  # type: ignore[method-assign,assignment]
    port = free_port()
    daemon = Daemon(config(cameras, args.fps, port))
    submitted: dict[int, int] = {}  # host stamp -> host time the pair entered the pipeline
    original = daemon._submitter

    def stamping(name: str) -> Any:
        submit = original(name)

        def wrapped(pair: Any, stop: Any) -> Any:
            submitted[pair.host_stamp_ns] = time.time_ns()
            return submit(pair, stop)

        return wrapped

    daemon._submitter = stamping  # type: ignore[method-assign]
    received: dict[str, list[tuple[int, int]]] = {}  # topic -> (header stamp, decoded at)
    lock = threading.Lock()
    store = typestore()

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", f'["tcp/127.0.0.1:{port}"]')
    conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    conf.insert_json5("scouting/multicast/enabled", "false")

    def on_sample(sample: Any) -> None:
        msg = store.deserialize_cdr(sample.payload.to_bytes(), POSES)
        now = time.time_ns()
        topic = "/" + str(sample.key_expr).split("/geometry_msgs::")[0].split("/", 1)[1]
        if msg.poses:
            with lock:
                received.setdefault(topic, []).append((time_to_ns(msg.header.stamp), now))

    thread = threading.Thread(target=daemon.run, daemon=True)
    thread.start()
    assert daemon.ready.wait(60), "the daemon did not start"
    session = zenoh.open(conf)
    subs = [
        session.declare_subscriber("*/marker_poses/**", on_sample),
        session.declare_subscriber("*/*/marker_poses/**", on_sample),
    ]
    time.sleep(args.warmup)
    with lock:
        received.clear()
    pairs0 = {n: daemon.statistics(n).processed for n in cameras}
    time.sleep(args.seconds)
    with lock:
        got = {k: list(v) for k, v in received.items()}
    rates = {n: (daemon.statistics(n).processed - pairs0[n]) / args.seconds for n in cameras}
    for s in subs:
        s.undeclare()
    session.close()
    daemon.request_stop()
    thread.join(15)
    SyntheticCamera.render = render.original  # type: ignore[method-assign]
    print(
        f"{len(cameras)} camera(s) at {args.fps:g} fps, {args.seconds:g} s measured; pairs "
        "processed per second: " + ", ".join(f"{n} {r:.1f}" for n, r in rates.items())
    )
    for topic in sorted(got):
        ms = np.array([(t - submitted[s]) / 1e6 for s, t in got[topic] if s in submitted])
        if len(ms) == 0:
            print(f"  {topic:22s} no message matched a pair")
            continue
        p50, p99 = np.percentile(ms, [50, 99])
        print(
            f"  {topic:22s} {len(ms) / args.seconds:5.1f} msgs/s  pair -> decoded "
            f"p50 {p50:6.1f} ms  p99 {p99:6.1f} ms  max {ms.max():6.1f} ms"
        )


def message_cost(repeat: int) -> None:
    """CPU time to build and CDR-encode each message of one pair with two markers."""
    from retrocam.camera_model import CameraModel
    from retrocam.detect import Detection
    from retrocam.frames import Frame, FramePair
    from retrocam.fuse import MarkerPose, StreamPose
    from retrocam.geometry import Transform
    from retrocam.result import PairResult
    from retrocam.ros2 import diagnostics, markers, messages, tf

    model = CameraModel.pinhole(8, 6, 5.0)
    color = Frame(np.zeros((6, 8, 3), np.uint8), 1, 1, 0, model, "front_color_optical_frame")
    ir = Frame(np.zeros((6, 8), np.uint8), 1, 1, 0, model, "front_ir_optical_frame")
    marks = []
    for i, z in ((7, 0.8), (23, 1.4)):
        T = Transform.from_quat((1.0, 0.0, 0.0, 0.0), (0.1, -0.05, z))
        det = Detection(i, "color", np.zeros((4, 2)), 0.1)
        stream = StreamPose(T, 0.1, 50.0, 1.0, False, det, np.eye(6) * 1e-6)
        marks.append(MarkerPose(i, ("color", "ir"), T, color=stream, cov=np.eye(6) * 1e-6))
    result = PairResult(FramePair(color, ir, Transform.identity(), "front"), (), (), tuple(marks))
    ms = messages.pair_markers(result)
    static = tf.StaticTf()
    static.update("front", Transform.identity())

    def the_set() -> Any:
        fresh = messages.pair_markers(result)
        for m in fresh.markers:
            _ = m.quat  # computed once per marker and pair, shared by every message
        return []

    cases = {
        "the set (once: quaternions)": (the_set, messages.POSE_ARRAY),
        "PoseArray": (lambda: messages.pose_array(ms), messages.POSE_ARRAY),
        "PointCloud2 (ids)": (lambda: messages.marker_points(ms), messages.MARKER_POINTS),
        "Int32MultiArray": (lambda: messages.marker_ids(ms), messages.MARKER_IDS),
        "PoseWithCovarianceStamped x2": (
            lambda: [messages.pose_with_covariance(ms, m) for m in ms.markers],
            messages.POSE_WITH_COVARIANCE,
        ),
        "MarkerArray": (lambda: markers.marker_array(ms, "front"), messages.MARKER_ARRAY),
        "TFMessage (/tf)": (
            lambda: tf.marker_transforms(ms, lambda i: f"front_marker_{i}"),
            messages.TF_MESSAGE,
        ),
    }
    print(f"build + CDR encode per pair with 2 markers (median of {repeat}):")
    total = 0.0
    for name, (build, msgtype) in cases.items():
        times = []
        for _ in range(repeat):
            t0 = time.thread_time_ns()
            built = build()
            for msg in built if isinstance(built, list) else [built]:
                messages.encode(msg, msgtype)
            times.append((time.thread_time_ns() - t0) / 1e3)
        med = float(np.median(times))
        total += med
        print(f"  {name:30s} {med:7.1f} us")
    print(f"  {'all of them':30s} {total:7.1f} us")
    d = diagnostics.Diagnostics()
    cam = {"state": "streaming", "pairs_in": 1, "device": {"serial": "1"}}
    snap = {"cameras": {"front": cam, "rear": cam}, "outputs": {}}
    t0 = time.thread_time_ns()
    for _ in range(repeat):
        messages.encode(d.message(snap, 1), messages.DIAGNOSTIC_ARRAY)
    print(
        f"  DiagnosticArray, 2 cameras       {(time.thread_time_ns() - t0) / 1e3 / repeat:7.1f} us"
    )


def ros2_part(scenario: str, seconds: float, fps: float) -> None:
    """The ROS 2 step alone: a robot result taken by the zenoh output -> decoded by a subscriber.

    ``bench/robot_latency.measure`` plays the cameras' deliveries into the
    robot-frame fuser (no images, no detection) with this output attached;
    its own figure is the fuser's part (camera result -> robot result written).
    """
    from bench.robot_latency import measure
    from retrocam.outputs.zenoh import ZenohOutput
    from retrocam.transport.zenoh_config import ZenohOptions

    port = free_port()
    taken: dict[int, int] = {}

    class Timed(ZenohOutput):
        def write_robot(self, result: Any) -> None:
            taken[result.stamp_ns] = time.time_ns()
            super().write_robot(result)

    out = Timed(ZenohOptions(listen=(f"tcp/127.0.0.1:{port}",), connect=(), ros2="rmw_zenoh"))
    store = typestore()
    decoded: list[tuple[int, int]] = []
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", f'["tcp/127.0.0.1:{port}"]')
    conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)

    def on_sample(sample: Any) -> None:
        msg = store.deserialize_cdr(sample.payload.to_bytes(), POSES)
        decoded.append((time_to_ns(msg.header.stamp), time.time_ns()))

    sub = session.declare_subscriber("*/marker_poses/**", on_sample)
    time.sleep(0.5)  # the publisher learns of the subscriber
    figures = measure(scenario, seconds, fps, extra=[out])
    time.sleep(0.2)
    sub.undeclare()
    session.close()
    out.close()
    ms = np.array([(t - taken[s]) / 1e6 for s, t in decoded if s in taken])
    fuser = figures["latency_ms"]
    p50, p99 = np.percentile(ms, [50, 99]) if len(ms) else (float("nan"),) * 2
    print(
        f"  {scenario:12s} fuser (camera result -> robot result) p50 {fuser['p50']:6.2f} ms "
        f"p99 {fuser['p99']:6.2f} ms | ROS 2 (robot result -> decoded, {len(ms)} msgs) "
        f"p50 {p50:5.2f} ms p99 {p99:5.2f} ms"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=15.0)
    ap.add_argument("--fps", type=float, default=15.0)
    ap.add_argument("--loop", type=int, default=30, help="frames rendered once per camera")
    ap.add_argument("--repeat", type=int, default=2000, help="rounds of the message-cost timing")
    ap.add_argument("--warmup", type=float, default=3.0, help="seconds left out of the figures")
    args = ap.parse_args()
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, Python "
        f"{platform.python_version()}, load average {os.getloadavg()[0]:.1f}"
    )
    message_cost(args.repeat)
    print(f"the robot stage and the ROS 2 step alone, {args.fps:g} fps, {args.seconds:g} s:")
    for scenario in ("one", "two_shared"):
        ros2_part(scenario, args.seconds, args.fps)
    run(["front"], args)
    run(["front", "rear"], args)


if __name__ == "__main__":
    main()
