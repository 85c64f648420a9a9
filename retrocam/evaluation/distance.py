"""Where the marker was, per frame: from ground truth, from a CSV, or estimated from the poses.

- ``truth``: the recording's ground truth (simulation, or a motion-capture
  system written into the recording).
- ``csv:FILE``: a laser scanner or motion-capture log with ``timestamp,
  distance`` rows. Timestamps are seconds or nanoseconds (told apart by size),
  on the same clock as the frames' stamps; distances in metres. Frames are
  given the linearly interpolated distance; frames outside the log's time
  range have none.
- ``estimated``: the fused pose's distance where the marker was detected,
  interpolated in time over the frames where it was not (the rail moves
  smoothly). This needs detections on both sides of a gap, so it
  overestimates probabilities where detection fails for long stretches; use
  it only when nothing else is available.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from ..errors import ConfigError


def parse_source(text: str) -> tuple[str, Path | None]:
    """``truth``, ``estimated`` or ``csv:FILE``."""
    if text in ("truth", "estimated"):
        return text, None
    if text.startswith("csv:") and len(text) > 4:
        return "csv", Path(text[4:])
    msg = f"--distance: expected truth, estimated or csv:FILE, got {text!r}"
    raise ConfigError(msg)


def load_csv(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(stamps in ns, distances in m), sorted by time."""
    try:
        with path.open(newline="") as f:
            rows = list(csv.reader(f))
    except OSError as exc:
        msg = f"{path}: cannot read the distance log: {exc.strerror or exc}"
        raise ConfigError(msg) from None
    stamps, dists = [], []
    for i, row in enumerate(rows, start=1):
        if not row or row[0].strip().startswith("#"):
            continue
        try:
            t, d = float(row[0]), float(row[1])
        except (ValueError, IndexError):
            if i == 1:
                continue  # a header line
            msg = f"{path}:{i}: expected 'timestamp,distance', got {','.join(row)!r}"
            raise ConfigError(msg) from None
        stamps.append(t)
        dists.append(d)
    if len(stamps) < 2:
        msg = f"{path}: needs at least two rows of timestamp,distance"
        raise ConfigError(msg)
    t_arr = np.asarray(stamps, dtype=np.float64)
    if np.median(np.abs(t_arr)) < 1e12:  # seconds
        t_arr = t_arr * 1e9
    order = np.argsort(t_arr)
    return t_arr[order], np.asarray(dists)[order]


def interpolate(
    stamps_ns: np.ndarray, known_t: np.ndarray, known_d: np.ndarray
) -> list[float | None]:
    """Distances at ``stamps_ns``; None outside the known time range."""
    out: list[float | None] = []
    if len(known_t) == 0:
        return [None] * len(stamps_ns)
    for t in stamps_ns:
        if t < known_t[0] or t > known_t[-1]:
            out.append(None)
        else:
            out.append(float(np.interp(t, known_t, known_d)))
    return out
