"""The configuration file: its schema, loading, and the embedded default.

::

    cameras:
      front:                      # name: letters, digits, underscores
        backend: replay           # replay | synthetic | an entry-point backend
        source: fakes/d435.mcap   # the backend's own options follow
        queue: auto               # auto | drop_oldest | block (auto: drop for live sources)
    markers: {dictionary: DICT_4X4_50, size_m: 0.15, sizes_m: {23: 0.10}}
    detection:
      color: {refinement: subpix}
      ir: {tone_map: {method: percentile}, suppress_dots: false}
    fusion: {weights: covariance}    # or: uncertainty, equal (the paper's plain average)
    pipeline: {workers: 2, queue_size: 4}
    stages: [{filter: {ids: [7, 23]}}]   # per camera, in this order, after fusion
    outputs: [stdout, {zenoh: {ros2: true}}]   # each on its own thread and queue
    robot: {stamp_tolerance_ms: 16}   # with cameras.<name>.mount: one pose per marker in base_link

Relative paths are resolved against the directory of the file that names
them. Every value is checked; the first problem is reported with its key path
(``cameras.front.speed: expected a number, got 'fast'``) and ``retrocam`` exits
with status 2.
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from .backends.registry import load_backend_options
from .detector_config import MarkersConfig, StreamDetectorConfig
from .errors import ConfigError
from .frame_ids import CameraFrames, frame_id_problem
from .fuse import FusionConfig
from .outputs.base import OutputConfig, OutputQueueConfig
from .outputs.registry import OUTPUT_KINDS, parse_outputs
from .pipeline.pipeline import PipelineConfig
from .pipeline.processor import LitIrPolicy
from .robot.config import MountConfig, RobotConfig
from .robot.frames import CameraPlacement, FrameTree
from .schema import check, parse, positive
from .search.options import SearchConfig
from .stages.registry import StageConfig, parse_stages
from .transport.zenoh_config import ZenohOptions, ZenohSection

log = logging.getLogger(__name__)

CAMERA_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,62}")  # whole name: fullmatch
QueuePolicy = Literal["auto", "drop_oldest", "block"]
TOP_LEVEL = (
    "cameras",
    "markers",
    "detection",
    "fusion",
    "pipeline",
    "stages",
    "outputs",
    "daemon",
    "robot",
    "zenoh",
)

DEFAULT_CONFIG = """\
# The embedded default: two fake cameras replaying the recordings in fakes/
# (a D435-like and a Kinect-V2-like clip) once each, in real time as their
# timestamps pace them, printing one JSON line per frame pair.
cameras:
  d435:
    backend: replay
    source: fakes/d435.mcap
  kinect2:
    backend: replay
    source: fakes/kinect2.mcap
markers:
  dictionary: DICT_4X4_50
  size_m: 0.15
  sizes_m: {23: 0.10}
fusion:
  weights: covariance
outputs: [stdout]
"""


@dataclass(frozen=True)
class DetectionConfig:
    """Per-stream detection parameters."""

    color: StreamDetectorConfig = field(default_factory=StreamDetectorConfig)
    ir: StreamDetectorConfig = field(default_factory=StreamDetectorConfig)
    lit_ir_frames: LitIrPolicy = field(
        default="skip",
        metadata={"doc": "interleaved projector: skip the lit IR frames, or detect on them too"},
    )
    search: SearchConfig = field(default_factory=SearchConfig)


@dataclass(frozen=True)
class DaemonConfig:
    """How the daemon supervises its cameras."""

    reconnect_initial_s: float = field(
        default=0.5,
        metadata={**check(positive), "doc": "first wait before reopening a lost camera"},
    )
    reconnect_max_s: float = field(
        default=30.0, metadata={**check(positive), "doc": "the backoff doubles up to this"}
    )
    status_period_s: float = field(
        default=1.0, metadata={**check(positive), "doc": "status snapshots and watchdog pings"}
    )
    stall_after_s: float = field(
        default=5.0,
        metadata={
            **check(positive),
            "doc": "results waiting and no output writing for this long: stalled, and the "
            "systemd watchdog is no longer pinged",
        },
    )


@dataclass(frozen=True)
class CameraConfig:
    """One camera: its backend and that backend's validated options."""

    name: str
    backend: str
    options: Any
    queue: QueuePolicy = "auto"
    enabled: bool = True
    mount: MountConfig | None = None
    frame_prefix: str | None = None  # None: the default, "<name>_"

    @property
    def frames(self) -> CameraFrames:
        """The camera's frame ids (``frame_ids.CameraFrames``)."""
        return CameraFrames.of(self.name, self.frame_prefix)


def _prefix_problem(prefix: str | None) -> str | None:
    if prefix is None or frame_id_problem(f"{prefix}link") is None:
        return None
    return (
        "a frame prefix starts ROS frame ids: letters, digits, '_', '-', '.', '/', "
        "starting with a letter or '_' (no leading slash, no spaces)"
    )


@dataclass(frozen=True)
class _CameraCommon:
    backend: str = field(
        metadata={"doc": "replay, synthetic, realsense, kinect2, or an entry-point backend"}
    )
    queue: QueuePolicy = field(
        default="auto",
        metadata={
            "doc": "the camera's lane when detection falls behind: drop_oldest, block, or auto "
            "(block for a source that can wait: a recording, at any speed, or a synthetic camera "
            "at speed 0)"
        },
    )
    enabled: bool = field(
        default=True, metadata={"doc": "false keeps the section but runs no camera"}
    )
    mount: MountConfig | None = field(
        default=None,
        metadata={
            "doc": "where the camera sits on the robot, T_parent_<prefix>link (REP 103: "
            "metres, radians, x forward, y left, z up); the link is at the colour sensor. "
            "null: poses stay in the camera's colour optical frame"
        },
    )
    frame_prefix: str | None = field(
        default=None,
        metadata={
            **check(_prefix_problem),
            "doc": "what the camera's frame ids start with (<prefix>link, "
            "<prefix>color_optical_frame, <prefix>marker_<id>); null: '<name>_'",
        },
    )


@dataclass(frozen=True)
class Config:
    """A validated configuration."""

    cameras: dict[str, CameraConfig]
    markers: MarkersConfig = field(default_factory=MarkersConfig)
    detection: DetectionConfig = field(default_factory=DetectionConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    pipeline: PipelineConfig = field(default_factory=PipelineConfig)
    stages: tuple[StageConfig, ...] = ()
    outputs: tuple[OutputConfig, ...] = ()
    daemon: DaemonConfig = field(default_factory=DaemonConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    origin: str = "<embedded default>"
    base_dir: Path = field(default_factory=Path.cwd)

    def zenoh(self) -> ZenohOptions | None:
        """The options of the first ``zenoh`` output, None without one (what clients connect to)."""
        return next((o.options for o in self.outputs if o.kind == "zenoh"), None)

    def frame_tree(self) -> FrameTree:
        """The static frame tree of the enabled cameras' mounts and ``robot.transforms``."""
        return frame_tree(self.cameras, self.robot)


def frame_tree(cameras: dict[str, CameraConfig], robot: RobotConfig) -> FrameTree:
    """Check and build the frame tree of ``cameras`` (disabled ones left out); ``ConfigError``."""
    placements = {n: CameraPlacement(c.frames, c.mount) for n, c in cameras.items() if c.enabled}
    _no_disabled_parent(cameras, robot)
    return FrameTree.build(placements, robot)


def _no_disabled_parent(cameras: dict[str, CameraConfig], robot: RobotConfig) -> None:
    """A frame of a disabled camera is published by nobody: nothing may hang off it."""
    disabled = {f: n for n, c in cameras.items() if not c.enabled for f in c.frames.fixed()}
    parents = [
        (f"cameras.{n}.mount.parent", c.mount.parent)
        for n, c in cameras.items()
        if c.enabled and c.mount is not None
    ]
    parents += [(f"robot.transforms[{i}].parent", e.parent) for i, e in enumerate(robot.transforms)]
    for where, parent in parents:
        if parent in disabled:
            msg = (
                f"{where}: {parent!r} is a frame of camera {disabled[parent]!r}, which is "
                "disabled; enable it or mount on a robot frame"
            )
            raise ConfigError(msg)


def _legacy_detection(data: Any) -> Any:
    """``detection.rgb`` of earlier versions is ``detection.color`` now: read it, with a warning."""
    if not isinstance(data, dict) or "rgb" not in data:
        return data
    if "color" in data:
        msg = "detection: both 'rgb' and 'color' are given; 'rgb' is the old name of 'color'"
        raise ConfigError(msg)
    log.warning("detection.rgb: deprecated name; write detection.color (the same options)")
    return {("color" if k == "rgb" else k): v for k, v in data.items()}


def _legacy_zenoh(data: Any, outputs: tuple[OutputConfig, ...]) -> tuple[OutputConfig, ...]:
    """The deprecated top-level ``zenoh:`` section, read as one more output."""
    if data is None:
        return outputs
    section = parse(ZenohSection, data, "zenoh")
    log.warning(
        "zenoh: the top-level section is deprecated; write it as an output instead: "
        "outputs: [..., {zenoh: {...}}] (same options, without 'enabled')"
    )
    if not section.enabled:
        return outputs
    if any(o.kind == "zenoh" for o in outputs):
        msg = "zenoh: a zenoh output is configured in outputs already; remove this section"
        raise ConfigError(msg)
    options = ZenohOptions(**{f: getattr(section, f) for f in ZenohOptions.__dataclass_fields__})
    queue = OutputQueueConfig(policy=OUTPUT_KINDS["zenoh"].policy)
    return (*outputs, OutputConfig("zenoh", options, queue))


def parse_camera(name: str, data: Any, base_dir: Path | None) -> CameraConfig:
    """Validate one ``cameras.<name>`` section against its backend's options.

    Imports only the backend's options (``load_backend_options``), not its
    camera class: a RealSense camera's section is checked without pyrealsense2.
    """
    where = f"cameras.{name}"
    if not CAMERA_NAME.fullmatch(str(name)):
        msg = f"{where}: a camera name has letters, digits and underscores and starts with a letter"
        raise ConfigError(msg)
    if not isinstance(data, dict):
        msg = f"{where}: expected a mapping with at least 'backend', got {data!r}"
        raise ConfigError(msg)
    common_keys = {"backend", "queue", "enabled", "mount", "frame_prefix"}
    common = parse(_CameraCommon, {k: v for k, v in data.items() if k in common_keys}, where)
    try:
        options_cls = load_backend_options(common.backend)
    except ConfigError as exc:
        raise ConfigError(f"{where}.backend: {exc}") from None
    rest = {k: v for k, v in data.items() if k not in common_keys}
    options: Any = parse(options_cls, rest, where, base_dir=base_dir)
    return CameraConfig(
        str(name),
        common.backend,
        options,
        common.queue,
        common.enabled,
        common.mount,
        common.frame_prefix,
    )


def parse_config(data: Any, origin: str, base_dir: Path) -> Config:
    """Validate a whole configuration document."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        msg = f"{origin}: the configuration must be a mapping with a 'cameras' key"
        raise ConfigError(msg)
    for key in data:
        if key not in TOP_LEVEL:
            msg = f"{key}: unknown key (known: {', '.join(TOP_LEVEL)})"
            raise ConfigError(msg)
    cams = data.get("cameras")
    if not isinstance(cams, dict) or not cams:
        msg = "cameras: at least one camera is required"
        raise ConfigError(msg)
    outputs = _legacy_zenoh(
        data.get("zenoh"), parse_outputs(data.get("outputs", ["stdout"]), "outputs", base_dir)
    )
    if not outputs:
        msg = (
            "outputs: at least one output is required; without one the daemon computes "
            "poses nobody receives (for nothing but control, add a zenoh output)"
        )
        raise ConfigError(msg)
    cameras = {str(n): parse_camera(str(n), c, base_dir) for n, c in cams.items()}
    robot = parse(RobotConfig, data.get("robot"), "robot")
    frame_tree(cameras, robot)  # frames that collide, mounts not connected: errors now
    return Config(
        cameras=cameras,
        markers=parse(MarkersConfig, data.get("markers"), "markers"),
        detection=parse(DetectionConfig, _legacy_detection(data.get("detection")), "detection"),
        fusion=parse(FusionConfig, data.get("fusion"), "fusion"),
        pipeline=parse(PipelineConfig, data.get("pipeline"), "pipeline"),
        stages=parse_stages(data.get("stages", ["tracker"]), "stages", base_dir),
        outputs=outputs,
        daemon=parse(DaemonConfig, data.get("daemon"), "daemon"),
        robot=robot,
        origin=origin,
        base_dir=base_dir,
    )


def _yaml(text: str, origin: str) -> Any:
    """``text`` read as YAML the way a user means it (``config_yaml.py``, imported only
    when a configuration is read: PyYAML costs 29 ms of a start that reads none)."""
    from .config_yaml import load_yaml

    return load_yaml(text, origin)


def load_config(path: str | Path) -> Config:
    """Read and validate a configuration file."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        msg = f"{p}: no such configuration file"
        raise ConfigError(msg) from None
    except (OSError, UnicodeDecodeError) as exc:
        msg = f"{p}: cannot read: {exc}"
        raise ConfigError(msg) from None
    return parse_config(_yaml(text, str(p)), str(p), p.resolve().parent)


def checkout_root() -> Path:
    """The source checkout this package runs from (where ``fakes/`` lives)."""
    return Path(__file__).resolve().parent.parent


def default_base_dir() -> Path:
    """Where the embedded default's ``fakes/`` paths are resolved: the current
    directory when it has ``fakes/``, else the source checkout."""
    here = Path.cwd()
    if (here / "fakes").is_dir():
        return here
    root = checkout_root()
    return root if (root / "fakes").is_dir() else here


def default_config() -> Config:
    """The embedded default configuration."""
    return parse_config(
        _yaml(DEFAULT_CONFIG, "<embedded default>"), "<embedded default>", default_base_dir()
    )
