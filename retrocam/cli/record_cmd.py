"""``retrocam record``: write a camera's frame pairs to a retrocam recording."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import signal
import time
from pathlib import Path
from types import FrameType

from ..backends.base import Camera
from ..backends.registry import load_backend, open_url
from ..config import load_config
from ..errors import ConfigError, EndOfStreamError, FrameTimeoutError, RetrocamError
from ..recording import RecordingWriter, WriterOptions

log = logging.getLogger(__name__)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "record",
        help="record a camera to a rosbag2/MCAP file",
        description="Record frame pairs (images, intrinsics, extrinsics, metadata, ground truth when "
        "known) as a rosbag2 recording with MCAP storage. OUT.mcap gives one file; another path "
        "gives a rosbag2 directory.",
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
    p.add_argument("--frames", type=int, help="stop after this many pairs")
    p.add_argument("--duration", type=float, help="stop after this many seconds")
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


def run(args: argparse.Namespace) -> int:
    if args.frames is not None and args.frames < 1:
        raise ConfigError("--frames: must be at least 1")
    if not 1 <= args.jpeg_quality <= 100:
        raise ConfigError("--jpeg-quality: must be between 1 and 100")
    options = WriterOptions.preset(args.compression, args.jpeg_quality)
    if args.ir_compression:
        options = dataclasses.replace(options, ir=args.ir_compression)
    camera = _camera(args)
    stop = False

    def on_signal(signum: int, frame: FrameType | None) -> None:
        nonlocal stop
        stop = True

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    status = 0
    try:
        with camera:
            scene = camera.scene_description()
            devices = {camera.name: {k: str(v) for k, v in dataclasses.asdict(camera.info).items()}}
            with RecordingWriter(Path(args.output), options, scene, devices) as writer:
                t0 = last_log = time.monotonic()
                while not stop:
                    if args.frames is not None and writer.pairs_written >= args.frames:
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
                        log.error(
                            "%s: %s; keeping the %d pairs recorded so far",
                            camera.name,
                            exc,
                            writer.pairs_written,
                        )
                        status = 1
                        break
                    writer.write_pair(pair)
                    if time.monotonic() - last_log >= 2.0:
                        last_log = time.monotonic()
                        log.info("recorded %d pairs", writer.pairs_written)
            log.info("wrote %d pairs to %s", writer.pairs_written, args.output)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    return status
