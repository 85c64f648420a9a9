"""One stream's image searched where markers are expected, or whole.

``search_stream`` is ``MarkerDetector.detect`` with a choice of where
OpenCV looks:

- **whole** (``whole=True``, or nothing is predicted in this stream: the
  start, after every marker was lost): the full-frame detector, exactly as
  ``MarkerDetector.detect``;
- **regions**: first, each marker predicted to a fraction of a module is
  tracked in place (``track.py``: the refinement started from the prediction,
  the cells read to confirm it); then OpenCV in the crops around the other
  predicted markers (``roi.py``), plus, when ``discover`` is set, the regions a
  reduced-resolution scan found (``discovery.py``) except those about a
  marker tracked in place, merged. A pair without a
  scheduled scan gets one all the same when a predicted marker was not found
  in its region (it jumped, was hidden, the camera jerked), so that it is lost
  for this pair at most rather than until the next scheduled scan. When the merged
  regions cover more than ``max_area_fraction`` of the image (predictions too
  uncertain, or markers filling the view) the image is searched whole, as
  that is then no dearer.

Either way the corners OpenCV found go through the same ``edges`` refinement
on the full image (those tracked in place were refined already), then
``MarkerDetector.finish``'s poses and covariances.

The CPU time of each step (``time.thread_time``, so work on other threads is
not counted) is returned in ``StreamCost``.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from ..detect import Detection, MarkerDetector
from ..frames import Frame
from ..geometry import FloatArray, Transform
from ..small_arrays import rows
from .discovery import discover_markers as discovery_scan
from .predict import Prediction
from .roi import Projected, Region, add_new, detect_in, merge, project_predictions
from .track import can_track, same_place, track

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
            ``discovery_ms``, ``roi_detect_ms`` (tracking in place, and OpenCV in the
            crops), ``refine_ms``, ``pnp_ms``.
        seen: the prepared 8-bit image the detector searched (None when skipped).
        track_ms: refining and verifying the markers tracked in place (``track.py``);
            spent, and counted, also when the image was then searched whole after all
            (regions over ``max_area_fraction``).
        tracked: the markers found in place, without OpenCV's search (0 when the image
            was searched whole).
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
    track_ms: float = 0.0
    tracked: int = 0

    @property
    def cpu_ms(self) -> float:
        """The search's CPU time."""
        return (
            self.prepare_ms
            + self.plan_ms
            + self.track_ms
            + self.discovery_ms
            + self.locate_ms
            + self.finish_ms
        )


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
    in_place: bool = True,
) -> tuple[list[Detection], StreamCost]:
    """Detections in ``frame``; see the module docstring. ``in_place`` False searches
    for every predicted marker in its region, tracked or not."""
    w0, c0 = time.perf_counter(), time.thread_time()
    emitter = frame.metadata.get("emitter_on")
    gray = detector.prepare(frame.image, None if emitter is None else bool(emitter))
    c1 = time.thread_time()
    steps = {"tone_map_ms": (time.perf_counter() - w0) * 1000.0}
    discovery_ms = track_ms = 0.0
    regions = []
    expected: Counter[int] = Counter()  # by id, the copies searched for in regions
    tracked, tracked_ids = np.empty((0, 4, 2)), np.empty(0, np.int64)
    if not whole:
        projected = project_predictions(
            preds, T_stream_color, frame.model, padding_sigmas, detector.stream
        )
        if in_place and can_track(detector):
            t0, tw = time.thread_time(), time.perf_counter()
            tracked, tracked_ids = track(detector, frame.image, gray, frame.model, projected)
            track_ms = (time.thread_time() - t0) * 1000.0
            steps["roi_detect_ms"] = (time.perf_counter() - tw) * 1000.0
        searched = [
            p
            for p in projected
            if p.region is not None and not _tracked(p.id, p.corners, tracked, tracked_ids)
        ]
        regions = [p.region for p in searched if p.region is not None]
        expected = _copies_expected(searched)
        whole = not regions and not len(tracked_ids)

    def scan() -> list[Region]:
        nonlocal discovery_ms
        d0, dw = time.thread_time(), time.perf_counter()
        found = [
            r
            for r, marker_id, quad in discovery_scan(detector, gray, discovery_scale)
            if not _tracked(marker_id, quad, tracked, tracked_ids)
        ]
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
        tracked, tracked_ids = np.empty((0, 4, 2)), np.empty(0, np.int64)  # all found again
        how: How = "whole"
        fraction, count = 1.0, 0
    else:
        corners, ids = detect_in(detector, gray, regions)
        how, count = "regions", len(regions)
        steps["roi_detect_ms"] = (
            steps.get("roi_detect_ms", 0.0) + (time.perf_counter() - w2) * 1000.0
        )
        if not discover and expected - Counter(ids.tolist()):
            # A predicted marker is not where it was expected (it jumped, was hidden, or the
            # camera jerked): scan now rather than lose it until the next scheduled scan.
            more = merge(scan())
            w3 = time.perf_counter()
            corners, ids = add_new(corners, ids, *detect_in(detector, gray, more))
            steps["roi_detect_ms"] += (time.perf_counter() - w3) * 1000.0
            count += len(more)
    c3, w4 = time.thread_time(), time.perf_counter()
    refined = detector.refine(frame.image, gray, corners, ids, frame.model)
    steps["refine_ms"] = steps.get("refine_ms", 0.0) + (time.perf_counter() - w4) * 1000.0
    refined, ids = _without(refined, ids, tracked, tracked_ids)
    dets = detector.finish(
        frame.image,
        gray,
        np.concatenate([tracked, refined]),
        np.concatenate([tracked_ids, ids]),
        frame.model,
        steps,
        refined=True,
    )
    c4 = time.thread_time()
    cost = StreamCost(
        how,
        count,
        fraction,
        (c1 - c0) * 1000.0,
        max(0.0, (c2 - c1) * 1000.0 - planned_scan_ms - track_ms),
        discovery_ms,
        max(0.0, (c3 - c2) * 1000.0 - (discovery_ms - planned_scan_ms)),
        (c4 - c3) * 1000.0,
        (time.perf_counter() - w0) * 1000.0,
        steps,
        gray,
        track_ms,
        len(tracked_ids),
    )
    return dets, cost


def _copies_expected(searched: Sequence[Projected]) -> Counter[int]:
    """By id, how many markers the regions of ``searched`` are for: predictions of one id
    at one place count once (under ``guide: ir_first`` each of IR's detections gives
    one per pose solution), copies of an id at two places twice."""
    places: dict[int, list[FloatArray]] = {}
    for p in searched:
        seen = places.setdefault(p.id, [])
        if not any(same_place(p.corners, q) for q in seen):
            seen.append(p.corners)
    return Counter({marker_id: len(quads) for marker_id, quads in places.items()})


def _tracked(
    marker_id: int, quad: FloatArray, tracked: FloatArray, tracked_ids: NDArray[np.int64]
) -> bool:
    """Whether the marker ``marker_id`` expected or seen at ``quad`` is one tracked in place
    (the same id at the same place): its region need not be searched."""
    return any(
        tracked_ids[k] == marker_id and same_place(quad, tracked[k])
        for k in range(len(tracked_ids))
    )


def _without(
    corners: FloatArray,
    ids: NDArray[np.int64],
    tracked: FloatArray,
    tracked_ids: NDArray[np.int64],
) -> tuple[FloatArray, NDArray[np.int64]]:
    """``corners``/``ids`` less the markers already tracked in place (a crop for another
    marker can hold a tracked one whole)."""
    if not len(tracked_ids) or not len(ids):
        return corners, ids
    keep = [
        k for k in range(len(ids)) if not _tracked(int(ids[k]), corners[k], tracked, tracked_ids)
    ]
    return rows(corners, keep), ids[keep]
