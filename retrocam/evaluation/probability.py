"""The paper's measure: detection probability per distance bin, for RGB, IR and fused.

For bin i, ``p_i = F_detected,i / F_captured,i``: frames captured with the
marker's distance in the bin, and of those, frames where the stream detected
the marker. Fused counts a frame when either stream detected it (the paper's
definition). Pose errors against ground truth are reported per bin and stream
when the distance source is ``truth``: translation error (metres, and percent
of distance) and rotation error (degrees), medians.

``fusion_vs_better`` compares the fused pose with the single streams frame by
frame, on the frames where both streams detected the marker and gave a pose
(the only frames where fusion combines anything): the RMS translation error of
colour, IR and fused over those ``n`` frames, ``ratio`` = fused RMS / the
smaller of the two single-stream RMS (below 1: fusion beats the better
stream), and how many of the frames have a fused error larger than both
single-stream errors (``worse_than_both``) or larger than the smaller of them
(``worse_than_better``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..geometry import Transform, rotation_angle
from ..small_arrays import norm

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


def _errors(pose: Transform, truth: Transform) -> tuple[float, float]:
    """Translation error (m) and rotation error (degrees) of ``pose``."""
    return norm(pose.t - truth.t), math.degrees(rotation_angle(pose.R, truth.R))


def _rms(values: Sequence[float]) -> float:
    return float(np.sqrt(np.mean(np.square(values))))


def fusion_vs_better(pairs: Sequence[dict[str, tuple[float, float]]]) -> dict[str, Any]:
    """Fused against the better single stream, over frames with poses from both streams.

    ``pairs`` holds, per frame, ``(translation_m, rotation_deg)`` errors for
    ``rgb``, ``ir`` and ``fused``. See the module docstring for the fields.
    """
    n = len(pairs)
    out: dict[str, Any] = {"n": n}
    if n == 0:
        return out
    t = {s: [e[s][0] for e in pairs] for s in STREAMS}
    r = {s: [e[s][1] for e in pairs] for s in STREAMS}
    rms = {s: _rms(t[s]) for s in STREAMS}
    better = "rgb" if rms["rgb"] <= rms["ir"] else "ir"
    worse_both = sum(f > max(c, i) for f, c, i in zip(t["fused"], t["rgb"], t["ir"], strict=True))
    worse_better = sum(f > min(c, i) for f, c, i in zip(t["fused"], t["rgb"], t["ir"], strict=True))
    out.update(
        {
            "rms_m": {s: round(rms[s], 6) for s in STREAMS},
            "rms_rotation_deg": {s: round(_rms(r[s]), 4) for s in STREAMS},
            "better": better,
            "ratio": round(rms["fused"] / rms[better], 4) if rms[better] > 0 else None,
            "worse_than_both": worse_both,
            "worse_than_better": worse_better,
        }
    )
    return out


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
    paired: list[dict[str, tuple[float, float]]] = []
    for o in outcomes:
        if o.distance_m is None or not 0 <= o.distance_m < n * bin_m:
            skipped += 1
            continue
        b = bins[int(o.distance_m // bin_m)]
        b.captured += 1
        frame: dict[str, tuple[float, float]] = {}
        for s in STREAMS:
            if o.detected.get(s):
                b.detected[s] += 1
                pose = o.poses.get(s)
                if pose is not None and o.truth is not None:
                    frame[s] = _errors(pose, o.truth)
                    b.t_err[s].append(frame[s][0])
                    b.r_err[s].append(frame[s][1])
        if len(frame) == len(STREAMS):
            paired.append(frame)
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
        "fusion_vs_better": fusion_vs_better(paired),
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
