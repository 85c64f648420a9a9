"""What the pipeline produces for one frame pair."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from .detect import Detection
from .frames import FramePair
from .fuse import MarkerPose


@dataclass(frozen=True)
class StageTimes:
    """Where the time of one pair went, in milliseconds of wall time.

    The first five are filled for every pair. The per-step ones below them are
    filled by the part that runs the step and stay 0.0 where a step did not run
    or its part does not time it. They overlap the first five: colour and IR
    detection include their own tone map, discovery, ROI detection, refinement
    and PnP, and IR and colour run at the same time, so the steps sum to more
    than ``process_ms`` but never more than ``detect_color_ms + detect_ir_ms +
    fuse_ms`` (``tests/test_stage_times.py``). Outputs are not here: they run on
    their own threads after the result has been handed on (``bench/`` times
    them from outside).

    Attributes:
        queued_ms: waiting in the camera's queue for a worker.
        detect_color_ms: colour detection and poses.
        detect_ir_ms: IR preprocessing, detection and poses.
        fuse_ms: fusion.
        process_ms: from a worker taking the pair to the fused result (RGB and IR overlap).
        decode_ms: decoding both images from their messages (replay); 0 from a device.
            It happens on the camera's thread, before ``queued_ms``.
        tone_map_ms: IR's tone map and dot suppression (and colour's grey conversion).
        discovery_ms: scans of whole images for markers not yet tracked, both streams.
        roi_detect_ms: detection inside predicted regions of interest, both streams:
            markers tracked in place (their refinement and cells included), then
            OpenCV in the crops.
        refine_ms: corner refinement (``edges``) of the markers OpenCV found, both
            streams.
        pnp_ms: poses and their covariances, both streams.
        stages_ms: the camera's stage chain (the tracker by default), on its
            delivery thread after fusion.
    """

    queued_ms: float = 0.0
    detect_color_ms: float = 0.0
    detect_ir_ms: float = 0.0
    fuse_ms: float = 0.0
    process_ms: float = 0.0
    decode_ms: float = 0.0
    tone_map_ms: float = 0.0
    discovery_ms: float = 0.0
    roi_detect_ms: float = 0.0
    refine_ms: float = 0.0
    pnp_ms: float = 0.0
    stages_ms: float = 0.0

    #: The per-step fields, in pipeline order (what benchmarks tabulate).
    STEPS: ClassVar[tuple[str, ...]] = (
        "decode_ms",
        "tone_map_ms",
        "discovery_ms",
        "roi_detect_ms",
        "refine_ms",
        "pnp_ms",
        "fuse_ms",
        "stages_ms",
    )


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
        ir_seen: the 8-bit IR image the detector searched (tone-mapped, dots removed;
            the raw image itself when it needed neither), None when IR was skipped.
            Viewers show this: raw 16-bit IR looks black in most of them.
        ir_seen_as: how ``ir_seen`` was made from the raw image (``percentile 1-99.99 %``).
        submitted_s: ``time.monotonic()`` when the camera handed the pair to the
            pipeline (0.0 where no pipeline did). Linux's monotonic clock is the
            whole computer's, so an output in another process than the camera
            (``pipeline.camera_processes``) can still tell a pair's age from it.
    """

    pair: FramePair
    color: tuple[Detection, ...]
    ir: tuple[Detection, ...]
    markers: tuple[MarkerPose, ...]
    times: StageTimes = StageTimes()
    ir_skipped: bool = False
    annotations: Mapping[str, Any] = field(default_factory=dict)
    ir_seen: NDArray[np.uint8] | None = field(default=None, repr=False)
    ir_seen_as: str = ""
    submitted_s: float = 0.0
