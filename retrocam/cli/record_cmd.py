"""``retrocam record``: write a camera's frame pairs to a retrocam recording."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import signal
import time
from collections.abc import Callable
from pathlib import Path
from types import FrameType

from ..backends.base import Camera
from ..backends.registry import load_backend, open_url
from ..config import load_config
from ..errors import ConfigError, EndOfStreamError, FrameTimeoutError, RetrocamError
from ..frames import FramePair
from ..recording import RecordingWriter, WriterOptions
from .arguments import count, seconds

log = logging.getLogger(__name__)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "record",
        help="record a camera to a rosbag2/MCAP file",
        description="Record frame pairs (images, intrinsics, extrinsics, metadata, ground truth when "
        "known) as a rosbag2 recording with MCAP storage. OUT.mcap gives one file; another path "
        "gives a rosbag2 directory. A RealSense camera recorded to OUT.db3 is recorded by the "
        "RealSense SDK itself (its own format, which realsense-viewer and retrocam replay play).",
    )
    p.add_argument(
        "--camera",
        required=True,
        help="camera URL (synthetic:d435?frames=30, replay:rec.mcap) or, with -c, a camera name",
    )
    p.add_argument("-c", "--config", help="take the camera from this configuration file")
    p.add_argument("-o", "--output", required=True, help="OUT.mcap or a new directory")
    p.add_argument(
        "--name", help="camera name in the recording (default: the config name or backend)"
    )
    p.add_argument("--frames", type=count, help="stop after this many pairs")
    p.add_argument("--duration", type=seconds, help="stop after this many seconds")
    p.add_argument(
        "--compression",
        default="none",
        choices=["none", "png", "jpeg"],
        help="none: raw images; png: lossless; jpeg: colour JPEG + IR PNG (default: none)",
    )
    p.add_argument(
        "--ir-compression",
        choices=["raw", "png", "jpeg"],
        help="override the IR storage (jpeg only for 8-bit IR)",
    )
    p.add_argument("--jpeg-quality", type=int, default=90, help="JPEG quality 1-100 (default 90)")
    p.set_defaults(func=run)


def _camera(args: argparse.Namespace) -> Camera:
    if args.config:
        config = load_config(args.config)
        if args.camera not in config.cameras:
            msg = f"--camera: {args.config} has no camera {args.camera!r} (it has {', '.join(config.cameras)})"
            raise ConfigError(msg)
        cfg = config.cameras[args.camera]
        return load_backend(cfg.backend)(args.name or cfg.name, cfg.options)
    return open_url(args.camera, name=args.name)


def _sdk_recording(camera: Camera, output: Path) -> Camera | None:
    """The camera re-made to record through the RealSense SDK, when that is what was asked."""
    if camera.backend_name != "realsense" or output.suffix not in (".db3", ".bag"):
        return None
    if output.suffix == ".bag":
        msg = (
            f"-o {output}: the RealSense SDK (2.58 and later) records only .db3 (ROS 2) files; "
            "use NAME.db3 for an SDK recording or NAME.mcap for a retrocam recording"
        )
        raise ConfigError(msg)
    if output.exists():
        msg = f"-o {output}: already exists; choose a new name"
        raise ConfigError(msg)
    options = dataclasses.replace(camera.options, record_to=output)
    return type(camera)(camera.name, options)


class _Stop:
    def __init__(self) -> None:
        self.requested = False

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        self.requested = True


def _record(
    camera: Camera, args: argparse.Namespace, stop: _Stop, sink: Callable[[FramePair], None]
) -> tuple[int, int]:
    """Read pairs into ``sink`` until a limit, the end, a signal or a failure: (pairs, status)."""
    written = 0
    t0 = last_log = time.monotonic()
    while not stop.requested:
        if args.frames is not None and written >= args.frames:
            break
        if args.duration is not None and time.monotonic() - t0 >= args.duration:
            break
        try:
            pair = camera.read(0.5)
        except FrameTimeoutError:
            continue
        except EndOfStreamError:
            break
        except RetrocamError as exc:
            log.error("%s: %s; keeping the %d pairs recorded so far", camera.name, exc, written)
            return written, 1
        sink(pair)
        written += 1
        if time.monotonic() - last_log >= 2.0:
            last_log = time.monotonic()
            log.info("recorded %d pairs", written)
    return written, 0


def run(args: argparse.Namespace) -> int:
    if args.frames is not None and args.frames < 1:
        raise ConfigError("--frames: must be at least 1")
    if not 1 <= args.jpeg_quality <= 100:
        raise ConfigError("--jpeg-quality: must be between 1 and 100")
    options = WriterOptions.preset(args.compression, args.jpeg_quality)
    if args.ir_compression:
        options = dataclasses.replace(options, ir=args.ir_compression)
    output = Path(args.output)
    camera = _camera(args)
    sdk_camera = _sdk_recording(camera, output)
    stop = _Stop()
    previous = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        if sdk_camera is not None:
            # The SDK's recorder writes every frame the sensors deliver; reading drives it.
            with sdk_camera:
                written, status = _record(sdk_camera, args, stop, lambda pair: None)
            log.info("wrote %d pairs to %s through the RealSense SDK", written, output)
            return status
        with camera:
            scene = camera.scene_description()
            devices = {camera.name: {k: str(v) for k, v in dataclasses.asdict(camera.info).items()}}
            with RecordingWriter(output, options, scene, devices) as writer:
                written, status = _record(camera, args, stop, writer.write_pair)
            log.info("wrote %d pairs to %s", written, output)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    return status
