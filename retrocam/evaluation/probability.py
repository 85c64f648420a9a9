"""The paper's measure: detection probability per distance bin, for RGB, IR and fused.

For bin i, ``p_i = F_detected,i / F_captured,i``: frames captured with the
marker's distance in the bin, and of those, frames where the stream detected
the marker. Fused counts a frame when either stream detected it (the paper's
definition). Pose errors against ground truth are reported per bin and stream
when the distance source is ``truth``: translation error (metres, and percent
of distance) and rotation error (degrees), medians.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..geometry import Transform, rotation_angle

STREAMS = ("rgb", "ir", "fused")


@dataclass(frozen=True)
class FrameOutcome:
    """What one frame pair gave for the marker under evaluation."""

    stamp_ns: int
    distance_m: float | None
    detected: dict[str, bool]
    poses: dict[str, Transform | None] = field(default_factory=dict)
    truth: Transform | None = None


@dataclass
class _Bin:
    lo: float
    hi: float
    captured: int = 0
    detected: dict[str, int] = field(default_factory=lambda: dict.fromkeys(STREAMS, 0))
    t_err: dict[str, list[float]] = field(default_factory=lambda: {s: [] for s in STREAMS})
    r_err: dict[str, list[float]] = field(default_factory=lambda: {s: [] for s in STREAMS})


def _median(values: Sequence[float]) -> float | None:
    return float(np.median(values)) if values else None


def bin_outcomes(
    outcomes: Iterable[FrameOutcome], bin_m: float = 0.1, max_m: float = 2.5
) -> dict[str, Any]:
    """Per-bin counts, probabilities and pose errors (the ``retrocam eval --json`` document)."""
    if bin_m <= 0 or max_m <= 0:
        raise ValueError("bin and max must be positive")
    n = math.ceil(max_m / bin_m - 1e-9)
    bins = [_Bin(round(i * bin_m, 6), round((i + 1) * bin_m, 6)) for i in range(n)]
    skipped = 0
    for o in outcomes:
        if o.distance_m is None or not 0 <= o.distance_m < n * bin_m:
            skipped += 1
            continue
        b = bins[int(o.distance_m // bin_m)]
        b.captured += 1
        for s in STREAMS:
            if o.detected.get(s):
                b.detected[s] += 1
                pose = o.poses.get(s)
                if pose is not None and o.truth is not None:
                    b.t_err[s].append(float(np.linalg.norm(pose.t - o.truth.t)))
                    b.r_err[s].append(math.degrees(rotation_angle(pose.R, o.truth.R)))
    out_bins = []
    errors: dict[str, list[dict[str, Any]]] = {s: [] for s in STREAMS}
    for b in bins:
        if b.captured == 0:
            continue
        entry: dict[str, Any] = {"lo": b.lo, "hi": b.hi, "captured": b.captured}
        for s in STREAMS:
            entry[s] = {"detected": b.detected[s], "p": round(b.detected[s] / b.captured, 4)}
            if b.t_err[s]:
                mid = (b.lo + b.hi) / 2
                t_med = _median(b.t_err[s]) or 0.0
                errors[s].append(
                    {
                        "lo": b.lo,
                        "hi": b.hi,
                        "n": len(b.t_err[s]),
                        "translation_m": round(t_med, 5),
                        "translation_pct": round(100 * t_med / mid, 3),
                        "rotation_deg": round(_median(b.r_err[s]) or 0.0, 3),
                    }
                )
        out_bins.append(entry)
    return {
        "bin_m": bin_m,
        "max_m": max_m,
        "frames_outside": skipped,
        "bins": out_bins,
        "pose_error": errors,
    }


def overall(doc: dict[str, Any]) -> dict[str, float]:
    """Detection probability over all bins, per stream."""
    captured = sum(b["captured"] for b in doc["bins"])
    return {
        s: (sum(b[s]["detected"] for b in doc["bins"]) / captured if captured else 0.0)
        for s in STREAMS
    }


def farthest(doc: dict[str, Any], stream: str, threshold: float = 0.5) -> float:
    """The far edge of the farthest bin where ``stream`` detects with at least ``threshold``."""
    ok = [b["hi"] for b in doc["bins"] if b[stream]["p"] >= threshold]
    return max(ok) if ok else 0.0
