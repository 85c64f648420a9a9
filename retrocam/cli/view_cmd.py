"""``retrocam view``: pictures of a recording, annotated, without a viewer.

The recording goes through the daemon as ``retrocam replay`` sends it (the
same replay camera, detection, fusion and stage chain, as fast as it
decodes), with one output, ``view.output.ViewOutput``, that draws: a contact
sheet (``view/sheet.py``) and, with ``--video``, an annotated video
(``view/video.py``).

Configuration: the markers (dictionary, sizes) are the ones the recording
describes, as for ``replay``; ``-c FILE`` takes the markers, detection,
fusion, pipeline and stage sections from a configuration file instead (its
outputs and robot sections are not used: the output is the pictures; of its
cameras, only a replay camera's calibrations, for a bag without them).

Everything a user can get wrong is checked before the recording is read:
``--every`` and ``--rows`` (argparse), the sheet's and the video's paths
(writable, a known extension, not the recording or inside it), the
configuration file.

How a run ends, and what the pictures then say:

- the recording ends: exit 0 (1 when it was damaged, unless ``--accept-damage``);
  the damage is also written in the sheet's header;
- SIGINT or SIGTERM: the pairs read so far are drawn and written, the sheet's
  header and the command's line say the run was stopped early, and the exit
  status is 130. A signal while the files are written does not cut them short;
- a pair cannot be drawn: the sheet of the pairs before it is written, saying
  so, then one error line, exit 1; the video cannot be written: the sheet (of
  every pair) is written, then one error line, exit 1.

Files appear whole or not at all (``view/files.py``); an existing file of the
same name is replaced.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path
from typing import Any

from ..backends.registry import load_backend
from ..backends.replay import ReplayCamera
from ..config import CameraConfig, Config, load_config
from ..daemon import Daemon
from ..detector_config import MarkersConfig
from ..errors import ConfigError, RecordingError, RetrocamError
from ..pipeline import OutputSpec
from ..recording.sdk_files import is_realsense_sdk_recording
from ..robot.config import RobotConfig
from ..schema import parse
from ..view.output import ViewOutput
from ..view.sheet import ContactSheet, counted
from ..view.video import VideoOut, codec_for
from .arguments import count
from .run_cmd import Signals
from .view_paths import outside_recording, sheet_path, writable_file

#: Results queued for the drawing: each holds its pair's images.
VIEW_QUEUE = 4
#: The exit status of a run stopped by SIGINT or SIGTERM (as for Ctrl-C elsewhere).
INTERRUPTED = 130
#: How long the drawing may take to finish once the daemon has returned (an output it
#: abandoned at a stop still finishes its write and closes; a video's close encodes the
#: frames held back and reads the file back).
FINISH_WAIT_S = 120.0
MAX_ROWS = 48  # 48 rows of 270 px: a sheet about 13 000 pixels tall at most


def _bounded(lo: int, hi: int) -> Any:
    def parse_int(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"expected {lo} to {hi}, got {text!r}")
        return value

    return parse_int


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "view",
        help="draw a recording's detections: a contact sheet PNG, optionally a video",
        description="Run a recording (what `retrocam replay` accepts) through detection and "
        "fusion and draw the results: a contact sheet of colour and IR images with the "
        "detected corners, ids and pose axes drawn and each marker's pose written beside "
        "them, and with --video an annotated video of every pair. The IR shown is the image "
        "the detector searched (16-bit IR tone-mapped), with its tone map named on it.",
    )
    p.add_argument("path", metavar="REC", help="the recording")
    p.add_argument(
        "-o",
        "--output",
        type=Path,
        metavar="SHEET.png",
        help="the contact sheet, a .png, or a directory for the default name "
        "(default: REC's name with -sheet.png, in the current directory)",
    )
    p.add_argument(
        "--every",
        type=count,
        metavar="N",
        help="rows of every N-th pair (default 1); the sheet widens the step when more "
        "would not fit. The video takes every N-th pair too (default: every pair)",
    )
    p.add_argument(
        "--rows",
        type=_bounded(2, MAX_ROWS),
        metavar="R",
        default=16,
        help=f"the most rows a sheet holds (default 16, at most {MAX_ROWS})",
    )
    p.add_argument(
        "--tile-width",
        type=_bounded(160, 1920),
        metavar="PX",
        default=480,
        help="the colour image's width in the sheet, pixels (default 480); IR gets the same height",
    )
    p.add_argument(
        "--video", type=Path, metavar="OUT.mp4", help="also write an annotated video (.mp4 or .avi)"
    )
    p.add_argument(
        "-c",
        "--config",
        metavar="CONFIG",
        help="take markers, detection, fusion and stages from this file",
    )
    p.add_argument("--camera", metavar="NAME", help="camera of a multi-camera retrocam recording")
    p.add_argument(
        "--topics",
        default="auto",
        choices=["auto", "retrocam", "realsense", "kinect2"],
        help="topic preset (default: auto-detect)",
    )
    p.add_argument(
        "--accept-damage",
        action="store_true",
        help="a damaged recording exits 0 (the pictures show what is intact either way)",
    )
    p.set_defaults(func=run)


#: How replay's error for a multi-camera recording ends (it names the camera option).
CAMERA_OPTION = "the camera option"
#: What a replay camera of ``-c CONFIG`` gives a recording that lacks it.
CALIBRATION = ("color_calibration", "ir_calibration", "T_color_ir")


def _calibration(args: argparse.Namespace, path: Path) -> dict[str, Any]:
    """The calibration options (``CALIBRATION``) of ``-c``'s replay camera: the one whose
    source is this recording, else the only one. A recording without camera_info or
    transforms is viewed with them, as ``retrocam run`` would replay it."""
    if not args.config:
        return {}
    replays = [c for c in load_config(args.config).cameras.values() if c.backend == "replay"]
    same = [c for c in replays if Path(c.options.source).resolve() == path.resolve()]
    chosen = same or (replays if len(replays) == 1 else [])
    if not chosen:
        return {}
    options = chosen[0].options
    return {k: getattr(options, k) for k in CALIBRATION if getattr(options, k) is not None}


def _config(args: argparse.Namespace, camera: CameraConfig, scene: dict[str, Any]) -> Config:
    """The configuration ``view`` runs: one camera, the recording; see the module docstring."""
    cameras = {camera.name: camera}
    origin = f"view {args.path}"
    if args.config:
        base = load_config(args.config)
        return replace(base, cameras=cameras, outputs=(), robot=RobotConfig(), origin=origin)
    return Config(
        cameras=cameras,
        markers=MarkersConfig().with_scene(scene),
        origin=origin,
        base_dir=Path.cwd(),
    )


def run(args: argparse.Namespace) -> int:
    path = Path(args.path)
    sheet_file = outside_recording(writable_file(sheet_path(args), "-o"), path, "-o")
    video: VideoOut | None = None
    if args.video is not None:
        codec_for(args.video)
        outside_recording(writable_file(args.video, "--video"), path, "--video")
        video = VideoOut(args.video, args.every or 1)
    with Signals() as signals:
        try:
            return _run(args, path, sheet_file, video, signals)
        except BaseException:
            if video is not None and not video.written:
                video.discard()  # no partial video left behind
            raise


def _run(
    args: argparse.Namespace,
    path: Path,
    sheet_file: Path,
    video: VideoOut | None,
    signals: Signals,
) -> int:
    """``run`` with SIGINT and SIGTERM asking the daemon to stop (see the module
    docstring); ``signals`` stays installed while the files are written."""
    if args.config:
        load_config(args.config)  # a bad file is reported before the recording is read
    title = path.name
    if is_realsense_sdk_recording(path):
        cls = load_backend("realsense")
        options: Any = parse(cls.Options, {"file": str(path), "speed": 0.0}, "view")
        camera = CameraConfig("realsense", "realsense", options)
        status, output = _view(args, _config(args, camera, {}), {}, title, video, signals)
        damage = None
    else:
        replay_options = parse(
            ReplayCamera.Options,
            {
                "source": str(path),
                "speed": 0.0,
                "topics": args.topics,
                "camera": args.camera,
                "accept_damage": args.accept_damage,
            },
            "view",
        )
        replay_options = replace(replay_options, **_calibration(args, path))
        try:
            replay = ReplayCamera("replay", replay_options).open()
        except RecordingError as exc:
            text = str(exc)
            if not text.endswith(CAMERA_OPTION):  # the option of a replay camera; here a flag
                raise
            raise RecordingError(
                f"{path}: {text.removesuffix(CAMERA_OPTION)}--camera NAME"
            ) from None
        except ConfigError as exc:
            if "; give " not in str(exc):
                raise
            msg = f"{exc}; for retrocam view, in a replay camera of a -c CONFIG file"
            raise ConfigError(msg) from None
        try:
            topics = replay.topics
            if topics is not None and topics.preset == "retrocam":
                replay.name = topics.color.image.strip("/").split("/")[0]
            title = f"{path.name} | camera {replay.name} | {replay.info.model}"
            camera = CameraConfig(replay.name, "replay", replay_options)
            config = _config(args, camera, replay.scene_description() or {})
            damage_reports = _remember_damage(replay)
            status, output = _view(args, config, {replay.name: replay}, title, video, signals)
            damage = damage_reports[0] if damage_reports else None
        finally:
            replay.close()
    # A signal that comes once the daemon has ended (while the files are written) cuts
    # nothing short: the exit status says it came, the pictures are whole.
    interrupted = signals.stop
    sheet = output.sheet
    if damage is not None:
        sheet.notes.append(damage.removeprefix(f"{args.path}: "))
    stopped = ""
    if output.failed_at is not None:  # a pair failed; not the video's close (the sheet is whole)
        stopped = f"stopped after {counted(output.failed_at, 'pair')}: {output.failure}"
    elif interrupted:
        stopped = f"stopped by a signal after {counted(sheet.pairs, 'pair')}"
    if stopped:
        sheet.notes.append(f"{stopped}; the rest of the recording is not shown")
    sheet.write(sheet_file)
    print(f"{sheet_file}: {sheet.summary()}" + (f" ({stopped})" if interrupted else ""))
    if video is not None and video.written:
        fps, measured = video.fps or 1.0, video.rate_fps
        rate = f"{fps:.1f} fps"
        if measured is not None and abs(fps - measured) > 0.01 * measured:
            rate += f", not the recording's {measured:.3g}: it does not play in real time"
        print(f"{video.path} ({counted(video.frames, 'frame')}, {rate})")
    output.raise_failure()
    return INTERRUPTED if signals.stop else status


def _remember_damage(replay: ReplayCamera) -> list[str]:
    """The reports of the damage ``replay`` finds, as it finds them: the daemon closes
    the camera (and its reader, which the report needs) before the sheet is written."""
    reports: list[str] = []
    report = replay.damage_report

    def remembered() -> str | None:
        text = report()
        if text is not None and not reports:
            reports.append(text)
        return text

    setattr(replay, "damage_report", remembered)  # noqa: B010 (on this instance only)
    return reports


def _view(
    args: argparse.Namespace,
    config: Config,
    cameras: dict[str, Any],
    title: str,
    video: VideoOut | None,
    signals: Signals,
) -> tuple[int, ViewOutput]:
    sheet = ContactSheet(title, args.every or 1, args.rows, args.tile_width)
    output = ViewOutput(sheet, video)
    # A short queue: every queued result holds its pair's images (a 1080p pair is 8 MB), and
    # the drawing may fall behind the detection; ``block`` keeps the replay lossless.
    spec = OutputSpec(output, "block", VIEW_QUEUE)
    status = signals.run(Daemon(config, outputs=[spec], cameras=cameras))
    # See ViewOutput.done. An output that took no pair has nothing to finish (and is never
    # closed when the daemon ended before its pipeline started).
    if output.pairs and not output.done.wait(FINISH_WAIT_S):
        msg = f"the drawing did not finish within {FINISH_WAIT_S:.0f} s of the run's end"
        raise RetrocamError(msg)
    return status, output
