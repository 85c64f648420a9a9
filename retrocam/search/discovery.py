"""Discovery: a cheap whole-image scan for markers no prediction covers.

The prepared grey image is scaled by ``discovery_scale`` (area averaging,
``cv2.INTER_AREA``, which keeps a marker's edges as edges) and OpenCV's
detector runs on it without corner refinement: the scan only says where a
marker is. Each marker found gets a region around its corners, scaled back
to full resolution (pixel centres: ``x_full = (x + 0.5) / s - 0.5``), and is
then detected in that region at full resolution like a predicted one, so a
discovered marker's corners and pose are those of a full-frame search.

At half scale a marker's side halves: a 4x4 marker (6 cells across, border
included) then needs about 20 px of side at full resolution to decode; what
that costs in range is measured in docs/performance-and-accuracy.md.

The scan's adaptive-threshold windows are the stream's, scaled with the image
(``scan_windows``): OpenCV thresholds the image once per window, and that is
most of a scan's cost. At half scale the default windows 3, 13 and 23 px
become 3 and 13 px (6 and 26 px of the full image), which still span the
largest full-resolution window: on the simulated moving-marker sequences
(D435 and Kinect V2, 240 scans) they found the same markers as the three
windows at 0.55x the CPU of a scan.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import NDArray

from ..detect import MarkerDetector
from ..geometry import FloatArray
from .roi import Region, region_around

#: Extra padding (full-resolution pixels) for corners found at reduced scale: a
#: coarse corner is off by up to a pixel of the small image.
_COARSE_PAD = 2.0


def scan_windows(detector: MarkerDetector, scale: float) -> dict[str, int]:
    """``DetectorParameters`` overrides for a scan at ``scale``: two threshold windows,
    the stream's smallest and its largest scaled with the image (rounded up to odd), or
    the smallest alone when the scaled one is no larger; nothing when the windows are
    left as they are (no scaling, or no more windows than configured)."""
    lo = int(detector.aruco_parameter("adaptiveThreshWinSizeMin"))
    hi = int(detector.aruco_parameter("adaptiveThreshWinSizeMax"))
    step = int(detector.aruco_parameter("adaptiveThreshWinSizeStep"))
    scaled = max(lo, math.ceil(hi * scale))
    scaled += 1 - scaled % 2
    if scaled >= hi or (hi - lo) // max(step, 1) + 1 <= 2:
        return {}
    if scaled == lo:
        return {"adaptiveThreshWinSizeMax": lo}
    return {"adaptiveThreshWinSizeMax": scaled, "adaptiveThreshWinSizeStep": scaled - lo}


def discover(detector: MarkerDetector, gray: NDArray[np.uint8], scale: float) -> list[Region]:
    """Regions (full-resolution pixels) around every marker found in ``gray`` scaled by ``scale``."""
    return [region for region, _, _ in discover_markers(detector, gray, scale)]


def discover_markers(
    detector: MarkerDetector, gray: NDArray[np.uint8], scale: float
) -> list[tuple[Region, int, FloatArray]]:
    """``discover``'s regions, each with the id and the coarse corners (full-resolution
    pixels, off by up to a pixel of the small image) of the marker it was made for."""
    h, w = gray.shape[:2]
    if scale >= 1.0:
        small = gray
    else:
        size = (max(1, round(w * scale)), max(1, round(h * scale)))
        # Into an array made here: one OpenCV allocates takes the interpreter lock back
        # once more (retrocam/small_arrays.py). What it returns is kept, as OpenCV makes
        # an array of its own for an image that is not 2-D uint8.
        small = np.asarray(
            cv2.resize(
                gray, size, dst=np.empty((size[1], size[0]), np.uint8), interpolation=cv2.INTER_AREA
            )
        )
    sx, sy = w / small.shape[1], h / small.shape[0]
    corners, ids = detector.find_corners(
        small, refine=False, overrides=scan_windows(detector, min(scale, 1.0))
    )
    out = []
    for quad, marker_id in zip(corners, ids.tolist(), strict=True):
        full = np.empty_like(quad)
        full[:, 0] = (quad[:, 0] + 0.5) * sx - 0.5
        full[:, 1] = (quad[:, 1] + 0.5) * sy - 0.5
        region = region_around(full, _COARSE_PAD * max(sx, sy), (w, h))
        if region is not None:
            out.append((region, int(marker_id), full))
    return out
