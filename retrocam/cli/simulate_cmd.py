"""``retrocam simulate``: render the paper's experiment (or the fakes' scene) into a recording."""

from __future__ import annotations

import argparse
from dataclasses import asdict, replace
from pathlib import Path

from ..backends.synthetic import SyntheticCamera
from ..errors import ConfigError
from ..recording import RecordingWriter, WriterOptions
from ..sim.experiment import Setup, render_pair
from ..sim.lighting import LIGHTS
from ..sim.materials import MATERIALS
from .progress import Progress


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "simulate",
        help="render the paper's rail experiment into a recording with ground truth",
        description="The marker moves from --near to --far along the rail over --frames pairs. "
        "--scene default renders the synthetic camera's two-marker scene instead (what fakes/ hold).",
    )
    p.add_argument("--camera", choices=["kinect2", "d435"], default="kinect2")
    p.add_argument("--material", choices=sorted(MATERIALS), default="retro1")
    p.add_argument("--light", choices=sorted(LIGHTS), default="daylight")
    p.add_argument("--tilt", type=float, default=30.0, help="marker tilt in degrees (0, 15, 30)")
    p.add_argument("--frames", type=int, default=100)
    p.add_argument("--near", type=float, default=0.3, help="first distance in metres")
    p.add_argument("--far", type=float, default=2.5, help="last distance in metres")
    p.add_argument("--emitter", choices=["on", "off"], default="on", help="the D435's projector")
    p.add_argument("--size", type=float, default=0.15, help="marker side in metres")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--fps", type=float, default=30.0)
    p.add_argument("--scene", choices=["rail", "default"], default="rail")
    p.add_argument("--name", help="camera name in the recording (default: the camera)")
    p.add_argument("--compression", choices=["none", "png", "jpeg"], default="png")
    p.add_argument("--ir-compression", choices=["raw", "png", "jpeg"])
    p.add_argument("--jpeg-quality", type=int, default=90)
    p.add_argument("-o", "--output", required=True, help="OUT.mcap")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.frames < 1:
        raise ConfigError("--frames: must be at least 1")
    if not 0 < args.near < args.far:
        raise ConfigError("--near and --far: need 0 < near < far")
    options = WriterOptions.preset(args.compression, args.jpeg_quality)
    if args.ir_compression:
        options = replace(options, ir=args.ir_compression)
    name = args.name or args.camera
    progress = Progress(args.frames, "rendering")
    if args.scene == "default":
        with SyntheticCamera(
            name, preset=args.camera, frames=args.frames, fps=args.fps, speed=0, seed=args.seed
        ) as cam:
            devices = {name: {k: str(v) for k, v in asdict(cam.info).items()}}
            scene = {
                **cam.scene_description(),
                "generator": f"retrocam simulate --scene default --camera {args.camera} "
                f"--seed {args.seed}",
            }
            with RecordingWriter(Path(args.output), options, scene, devices) as w:
                for i, pair in enumerate(cam.pairs(), start=1):
                    w.write_pair(pair)
                    progress(i)
        print(args.output)
        return 0
    setup = Setup(
        args.camera,
        args.material,
        args.light,
        tilt_deg=args.tilt,
        emitter=args.emitter == "on",
        size_m=args.size,
        seed=args.seed,
    )
    scene = {
        "dictionary": setup.dictionary,
        "sizes_m": {str(setup.marker_id): setup.size_m},
        "generator": f"retrocam simulate: {setup.label()}",
    }
    step = (args.far - args.near) / max(args.frames - 1, 1)
    with RecordingWriter(
        Path(args.output), options, scene, {name: {"model": f"simulated {args.camera}"}}
    ) as w:
        for i in range(args.frames):
            pair = render_pair(setup, args.near + i * step, i, args.fps)
            w.write_pair(replace(pair, camera_name=name))
            progress(i + 1)
    print(args.output)
    return 0
