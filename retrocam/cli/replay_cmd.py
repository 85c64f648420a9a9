"""``retrocam replay``: run the pipeline over a recording and print the results."""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path
from typing import Any

from ..backends.registry import load_backend
from ..backends.replay import ReplayCamera
from ..config import CameraConfig, Config
from ..daemon import Daemon
from ..detector_config import MarkersConfig
from ..errors import ConfigError
from ..outputs.jsonl import StdoutOutput
from ..outputs.text import TextOutput
from ..pipeline.pipeline import MAX_WORKERS
from ..recording.sdk_files import is_realsense_sdk_recording
from ..schema import parse
from .run_cmd import run_daemon


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "replay",
        help="detect and fuse markers in a recording",
        description="Replay a recording (retrocam, realsense-ros or kinect2_bridge; .mcap, .db3, "
        "rosbag2 directory or ROS 1 .bag) through detection and fusion. A RealSense SDK "
        "recording (realsense-viewer .bag, rs.recorder .db3) is recognised by its topics and "
        "played through pyrealsense2.",
    )
    p.add_argument("path", help="the recording")
    p.add_argument(
        "--dictionary",
        help="ArUco dictionary name or YAML file (default: recorded, else DICT_4X4_50)",
    )
    p.add_argument(
        "--size", type=float, help="marker side in metres (default: recorded sizes, else 0.15)"
    )
    p.add_argument(
        "--topics",
        default="auto",
        choices=["auto", "retrocam", "realsense", "kinect2"],
        help="topic preset (default: auto-detect)",
    )
    p.add_argument("--camera", help="camera of a multi-camera retrocam recording")
    p.add_argument(
        "--speed", type=float, default=0.0, help="1 = real time, 0 = as fast as possible (default)"
    )
    p.add_argument(
        "--json", action="store_true", help="print the output contract (one JSON line per pair)"
    )
    p.add_argument(
        "--search",
        choices=["full", "roi"],
        help="detection.search.mode: full, the whole of every image; roi, regions around "
        "known markers with discovery scans (default: roi)",
    )
    p.add_argument(
        "--opencv-threads",
        type=_threads,
        metavar="N",
        help="OpenCV's thread pool (pipeline.opencv_threads; default: 1; 'default': "
        "OpenCV's own pool, the configuration's null)",
    )
    p.add_argument(
        "--accept-damage",
        action="store_true",
        help="a damaged recording exits 0: replay what is intact and log the pairs lost "
        "(without it, any pair lost makes the exit status 1)",
    )
    p.set_defaults(func=run)


def _sdk_camera(path: Path, speed: float) -> CameraConfig:
    """The camera for a RealSense SDK recording: the ``realsense`` backend plays it."""
    cls = load_backend("realsense")
    options: Any = parse(cls.Options, {"file": str(path), "speed": speed}, "replay")
    return CameraConfig("realsense", "realsense", options)


def _markers(args: argparse.Namespace, scene: dict[str, Any]) -> MarkersConfig:
    markers = MarkersConfig().with_scene(scene)
    if args.dictionary:
        markers = replace(markers, dictionary=args.dictionary)
    if args.size is not None:
        if not args.size > 0:
            raise ConfigError("--size: must be greater than 0")
        markers = replace(markers, size_m=args.size, sizes_m={})
    return markers


def _threads(text: str) -> int | str:
    """``--opencv-threads``: a count, or ``default`` (OpenCV's own pool; not 0, which
    OpenCV's ``setNumThreads`` reads as no threads at all)."""
    if text == "default":
        return text
    try:
        return int(text)
    except ValueError:
        msg = f"not a thread count or 'default': {text!r}"
        raise argparse.ArgumentTypeError(msg) from None


def _tuned(config: Config, args: argparse.Namespace) -> Config:
    """``config`` with the search mode and OpenCV's thread pool of the command line."""
    if args.search is not None:
        search = replace(config.detection.search, mode=args.search)
        config = replace(config, detection=replace(config.detection, search=search))
    if args.opencv_threads is not None:
        threads = None if args.opencv_threads == "default" else args.opencv_threads
        if threads is not None and not 1 <= threads <= MAX_WORKERS:
            raise ConfigError(f"--opencv-threads: must be from 1 to {MAX_WORKERS}, or default")
        pipeline = replace(config.pipeline, opencv_threads=threads)
        config = replace(config, pipeline=pipeline)
    return config


def run(args: argparse.Namespace) -> int:
    path = Path(args.path)
    if is_realsense_sdk_recording(path):
        camera = _sdk_camera(path, args.speed)
        config = Config(
            cameras={camera.name: camera},
            markers=_markers(args, {}),
            origin=f"replay {path}",
            base_dir=Path.cwd(),
        )
        config = _tuned(config, args)
        output = StdoutOutput() if args.json else TextOutput()
        return run_daemon(Daemon(config, outputs=[output]))
    options = parse(
        ReplayCamera.Options,
        {
            "source": str(path),
            "speed": args.speed,
            "topics": args.topics,
            "camera": args.camera,
            "accept_damage": args.accept_damage,
        },
        "replay",
    )
    # A retrocam recording knows its markers; use that unless the user said otherwise.
    # The recording is opened once: the camera that read its scene is the one the
    # daemon replays (its open is then a no-op; it starts from the first pair).
    replay = ReplayCamera("replay", options).open()
    try:
        topics = replay.topics
        if topics is not None and topics.preset == "retrocam":
            replay.name = topics.color.image.strip("/").split("/")[0]
        config = Config(
            cameras={replay.name: CameraConfig(replay.name, "replay", options)},
            markers=_markers(args, replay.scene_description() or {}),
            origin=f"replay {path}",
            base_dir=Path.cwd(),
        )
        config = _tuned(config, args)
        output = StdoutOutput() if args.json else TextOutput()
        return run_daemon(Daemon(config, outputs=[output], cameras={replay.name: replay}))
    finally:
        replay.close()
