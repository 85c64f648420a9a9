"""What the pipeline produces for one frame pair."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from .detect import Detection
from .frames import FramePair
from .fuse import MarkerPose


@dataclass(frozen=True)
class StageTimes:
    """Where the time of one pair went, in milliseconds.

    Attributes:
        queued_ms: waiting in the camera's queue for a worker.
        detect_color_ms: colour detection and poses.
        detect_ir_ms: IR preprocessing, detection and poses.
        fuse_ms: fusion.
        process_ms: from a worker taking the pair to the fused result (RGB and IR overlap).
    """

    queued_ms: float = 0.0
    detect_color_ms: float = 0.0
    detect_ir_ms: float = 0.0
    fuse_ms: float = 0.0
    process_ms: float = 0.0


@dataclass(frozen=True, eq=False)
class PairResult:
    """Detections and fused poses of one frame pair.

    Attributes:
        pair: the input pair (its images stay referenced until outputs are done with it).
        color: colour detections (poses in the colour frame).
        ir: IR detections (poses in the IR frame).
        markers: fused poses, one per marker, in the colour frame.
        times: stage timings.
        ir_skipped: True when IR detection was skipped for this pair.
        annotations: what stages added, by stage name (empty without stages).
    """

    pair: FramePair
    color: tuple[Detection, ...]
    ir: tuple[Detection, ...]
    markers: tuple[MarkerPose, ...]
    times: StageTimes = StageTimes()
    ir_skipped: bool = False
    annotations: Mapping[str, Any] = field(default_factory=dict)
