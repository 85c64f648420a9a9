"""Running detection over frames and turning each frame into a ``FrameOutcome``."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from ..backends.replay import ReplayCamera
from ..detect import MarkerDetector
from ..detector_config import MarkersConfig
from ..dictionary import load_dictionary
from ..frames import FramePair
from ..pipeline import PairProcessor
from ..result import PairResult
from ..search.options import SearchConfig
from ..small_arrays import norm
from .distance import interpolate, load_csv
from .probability import FrameOutcome


def processor(markers: MarkersConfig) -> PairProcessor:
    """Colour and IR detectors with default parameters for ``markers``, searching the
    whole of every image (``mode: full``).

    The evaluation measures the detector's probability of finding a marker in one
    frame at a distance. The daemon's default, ``mode: roi``, carries what one pair
    found into where the next is searched, so a frame's outcome would depend on the
    frames before it (and a missed discovery scan would count as a miss of the
    detector): each frame is detected on its own here, as in the paper.
    """
    d = load_dictionary(markers.dictionary)
    return PairProcessor(
        MarkerDetector(d, markers, stream="color"),
        MarkerDetector(d, markers, stream="ir"),
        search=SearchConfig(mode="full"),
    )


def outcome(result: PairResult, marker_id: int | None) -> FrameOutcome:
    """Detection of ``marker_id`` (any marker when None) in one result, with poses and truth."""

    def wanted(i: int) -> bool:
        return marker_id is None or i == marker_id

    fused = next((m for m in result.markers if wanted(m.id)), None)
    detected = {
        "rgb": any(wanted(d.id) for d in result.color),
        "ir": any(wanted(d.id) for d in result.ir),
    }
    detected["fused"] = detected["rgb"] or detected["ir"]
    poses = {
        "rgb": fused.color.T_color_marker
        if fused is not None and fused.color is not None
        else None,
        "ir": fused.ir.T_color_marker if fused is not None and fused.ir is not None else None,
        "fused": fused.T_color_marker if fused is not None else None,
    }
    truth = next((m for m in result.pair.truth if wanted(m.id)), None)
    return FrameOutcome(
        result.pair.stamp_ns,
        truth.distance_m if truth is not None else None,
        detected,
        poses,
        truth.T_color_marker if truth is not None else None,
    )


def outcomes_of(result: PairResult, marker_id: int | None) -> list[FrameOutcome]:
    """The outcomes one result contributes.

    With ``marker_id`` given, that marker's. Without it, one per marker the
    ground truth knows (each binned at its own distance, counted detected only
    when that id was found), or, with no ground truth, one for "any marker".
    """
    if marker_id is not None or not result.pair.truth:
        return [outcome(result, marker_id)]
    return [outcome(result, m.id) for m in result.pair.truth]


def evaluate_pairs(
    pairs: Iterable[FramePair],
    markers: MarkersConfig,
    marker_id: int | None = None,
    progress: Callable[[int], None] | None = None,
) -> list[FrameOutcome]:
    """Detect and fuse every pair; the outcomes of each (see ``outcomes_of``)."""
    proc = processor(markers)
    out = []
    for i, pair in enumerate(pairs, start=1):
        out += outcomes_of(proc.process(pair), marker_id)
        if progress is not None:
            progress(i)
    return out


def recording_pairs(path: Path) -> tuple[Iterator[FramePair], MarkersConfig]:
    """The pairs of a recording as fast as they decode, and its markers."""
    cam = ReplayCamera("eval", source=path, speed=0)
    cam.open()
    markers = MarkersConfig().with_scene(cam.scene_description())

    def gen() -> Iterator[FramePair]:
        try:
            yield from cam.pairs(timeout=5.0)
        finally:
            cam.close()

    return gen(), markers


def with_distances(
    outcomes: list[FrameOutcome], source: str, csv_path: Path | None
) -> list[FrameOutcome]:
    """Outcomes with distances from ``source`` (``truth`` keeps them as they are)."""
    if source == "truth":
        return outcomes
    stamps = np.array([o.stamp_ns for o in outcomes], dtype=np.float64)
    if source == "csv":
        assert csv_path is not None
        t, d = load_csv(csv_path)
        dists = interpolate(stamps, t, d)
    else:  # estimated from the fused poses
        known = [(o.stamp_ns, p) for o in outcomes if (p := o.poses.get("fused")) is not None]
        kt = np.array([k[0] for k in known], dtype=np.float64)
        kd = np.array([norm(k[1].t) for k in known], dtype=np.float64)
        dists = interpolate(stamps, kt, kd)
    return [replace(o, distance_m=d) for o, d in zip(outcomes, dists, strict=True)]


def describe(doc: dict[str, Any]) -> str:
    """The bins as a text table."""
    lines = [f"{'bin (m)':<12} {'frames':>6}  {'RGB':>6} {'IR':>6} {'fused':>6}"]
    for b in doc["bins"]:
        lines.append(
            f"{b['lo']:.2f}-{b['hi']:.2f}    {b['captured']:>6}  "
            f"{b['rgb']['p']:>6.2f} {b['ir']['p']:>6.2f} {b['fused']['p']:>6.2f}"
        )
    f = doc.get("fusion_vs_better", {})
    if f.get("n"):
        rms = f["rms_m"]
        ratio = "-" if f["ratio"] is None else f"{f['ratio']:.2f}"
        lines.append(
            f"frames where both streams detected: {f['n']}; translation RMS RGB "
            f"{1000 * rms['rgb']:.1f} mm, IR {1000 * rms['ir']:.1f} mm, fused "
            f"{1000 * rms['fused']:.1f} mm (fused / better {ratio}); fused worse than both "
            f"in {f['worse_than_both']}"
        )
    return "\n".join(lines)
