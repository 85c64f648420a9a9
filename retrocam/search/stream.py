"""One stream's image searched where markers are expected, or whole.

``search_stream`` is ``MarkerDetector.detect`` with a choice of where
OpenCV looks:

- **whole** (``whole=True``, or nothing is predicted in this stream: the
  start, after every marker was lost): the full-frame detector, exactly as
  ``MarkerDetector.detect``;
- **regions**: OpenCV in the crops around the predicted markers
  (``roi.py``), plus, when ``discover`` is set, the regions a
  reduced-resolution scan found (``discovery.py``), merged. A pair without a
  scheduled scan gets one all the same when a predicted marker was not found
  in its region (it jumped, was hidden, the camera jerked), so that it is lost
  for this pair at most rather than until the next scheduled scan. When the merged
  regions cover more than ``max_area_fraction`` of the image (predictions too
  uncertain, or markers filling the view) the image is searched whole, as
  that is then no dearer.

Either way the corners found go through ``MarkerDetector.finish`` on the full
image: the same ``edges`` refinement, poses and covariances.

The CPU time of each step (``time.thread_time``, so work on other threads is
not counted) is returned in ``StreamCost``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from ..detect import Detection, MarkerDetector
from ..frames import Frame
from ..geometry import Transform
from .discovery import discover as discovery_scan
from .predict import Prediction
from .roi import Region, add_new, detect_in, merge, regions_by_id

How = Literal["whole", "regions", "skipped"]


@dataclass(frozen=True)
class StreamCost:
    """What one stream's search did and the CPU time of each step, in milliseconds.

    Attributes:
        how: ``whole`` image, ``regions`` of interest, or ``skipped`` (not detected).
        regions: crops searched (0 for a whole image).
        area_fraction: the share of the image the crops covered (1.0 for a whole image).
        prepare_ms: grey conversion, tone map, dot suppression.
        plan_ms: projecting the predictions into regions and merging them.
        discovery_ms: the reduced-resolution scan (0 when none ran).
        locate_ms: OpenCV's detector, on the crops or on the whole image.
        finish_ms: the corner refinement, poses and covariances.
        wall_ms: the whole search, wall-clock.
        steps: wall milliseconds by ``StageTimes`` field: ``tone_map_ms``,
            ``discovery_ms``, ``roi_detect_ms`` (OpenCV in the crops), ``refine_ms``,
            ``pnp_ms``.
        seen: the prepared 8-bit image the detector searched (None when skipped).
    """

    how: How = "skipped"
    regions: int = 0
    area_fraction: float = 0.0
    prepare_ms: float = 0.0
    plan_ms: float = 0.0
    discovery_ms: float = 0.0
    locate_ms: float = 0.0
    finish_ms: float = 0.0
    wall_ms: float = 0.0
    steps: dict[str, float] = field(default_factory=dict)
    seen: NDArray[np.uint8] | None = field(default=None, repr=False)

    @property
    def cpu_ms(self) -> float:
        """The search's CPU time."""
        return self.prepare_ms + self.plan_ms + self.discovery_ms + self.locate_ms + self.finish_ms


def search_stream(
    detector: MarkerDetector,
    frame: Frame,
    preds: Sequence[Prediction],
    T_stream_color: Transform,
    *,
    whole: bool,
    discover: bool,
    padding_sigmas: float,
    discovery_scale: float,
    max_area_fraction: float,
) -> tuple[list[Detection], StreamCost]:
    """Detections in ``frame``; see the module docstring."""
    w0, c0 = time.perf_counter(), time.thread_time()
    emitter = frame.metadata.get("emitter_on")
    gray = detector.prepare(frame.image, None if emitter is None else bool(emitter))
    c1 = time.thread_time()
    steps = {"tone_map_ms": (time.perf_counter() - w0) * 1000.0}
    discovery_ms = 0.0
    regions = []
    expected: set[int] = set()
    if not whole:
        by_id = regions_by_id(preds, T_stream_color, frame.model, padding_sigmas)
        regions = [r for _, r in by_id]
        expected = {i for i, _ in by_id}
        whole = not regions

    def scan() -> list[Region]:
        nonlocal discovery_ms
        d0, dw = time.thread_time(), time.perf_counter()
        found = discovery_scan(detector, gray, discovery_scale)
        discovery_ms += (time.thread_time() - d0) * 1000.0
        steps["discovery_ms"] = steps.get("discovery_ms", 0.0) + (time.perf_counter() - dw) * 1000.0
        return found

    if not whole and discover:
        regions += scan()
    if not whole:
        regions = merge(regions)
        fraction = sum(r.area for r in regions) / float(gray.shape[0] * gray.shape[1])
        whole = fraction > max_area_fraction
    c2, w2 = time.thread_time(), time.perf_counter()
    planned_scan_ms = discovery_ms
    if whole:
        corners, ids = detector.find_corners(gray)
        how: How = "whole"
        fraction, count = 1.0, 0
    else:
        corners, ids = detect_in(detector, gray, regions)
        how, count = "regions", len(regions)
        steps["roi_detect_ms"] = (time.perf_counter() - w2) * 1000.0
        if not discover and expected - set(ids.tolist()):
            # A predicted marker is not where it was expected (it jumped, was hidden, or the
            # camera jerked): scan now rather than lose it until the next scheduled scan.
            more = merge(scan())
            w3 = time.perf_counter()
            corners, ids = add_new(corners, ids, *detect_in(detector, gray, more))
            steps["roi_detect_ms"] += (time.perf_counter() - w3) * 1000.0
            count += len(more)
    c3 = time.thread_time()
    dets = detector.finish(frame.image, gray, corners, ids, frame.model, steps)
    c4 = time.thread_time()
    cost = StreamCost(
        how,
        count,
        fraction,
        (c1 - c0) * 1000.0,
        max(0.0, (c2 - c1) * 1000.0 - planned_scan_ms),
        discovery_ms,
        max(0.0, (c3 - c2) * 1000.0 - (discovery_ms - planned_scan_ms)),
        (c4 - c3) * 1000.0,
        (time.perf_counter() - w0) * 1000.0,
        steps,
        gray,
    )
    return dets, cost
