"""The ``detection.search`` options: where in each image the detector looks."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from ..schema import check, in_range, positive

SearchMode = Literal["roi", "full"]
Guide = Literal["ir_first", "none"]


@dataclass(frozen=True)
class SearchConfig:
    """Detection in regions of interest around predicted markers (see docs/detection.md)."""

    mode: SearchMode = field(
        default="roi",
        metadata={
            "doc": "roi: search around each known marker's predicted corners, with periodic "
            "reduced-resolution discovery scans; full: the whole of every image, every pair"
        },
    )
    in_place: bool = field(
        default=True,
        metadata={
            "doc": "roi: a marker predicted to a fraction of a module is refined where it is "
            "predicted and confirmed by reading its cells, without OpenCV's search (false: "
            "every predicted marker is searched for in its region)",
        },
    )
    discovery_every: int = field(
        default=2,
        metadata={
            **check(in_range(1, 1000)),
            "doc": "roi: a discovery scan for new markers every this many pairs (by sequence "
            "number): a marker is found at most this many pairs after it becomes detectable",
        },
    )
    discovery_scale: float = field(
        default=0.5,
        metadata={
            **check(in_range(0.1, 1.0)),
            "doc": "roi: discovery scans run on the image scaled by this factor",
        },
    )
    padding_sigmas: float = field(
        default=3.0,
        metadata={
            **check(in_range(0.5, 20)),
            "doc": "roi: a region covers the predicted corners this many standard deviations out",
        },
    )
    accel_m_s2: float = field(
        default=5.0,
        metadata={
            **check(positive),
            "doc": "roi: a marker's unforeseen linear acceleration (1 sigma), widening regions "
            "with the time since it was last seen",
        },
    )
    spin_accel_rad_s2: float = field(
        default=20.0,
        metadata={**check(positive), "doc": "roi: the same for its angular acceleration"},
    )
    lost_after_s: float = field(
        default=0.25,
        metadata={
            **check(positive),
            "doc": "roi: a marker not seen for this long is no longer predicted (discovery "
            "finds it again)",
        },
    )
    max_area_fraction: float = field(
        default=0.5,
        metadata={
            **check(in_range(0.01, 1.0)),
            "doc": "roi: when the regions cover more of an image than this, it is searched whole",
        },
    )
    guide: Guide = field(
        default="none",
        metadata={
            "doc": "none: both streams at once, each around its own predictions with its own "
            "discovery scans; ir_first: IR first, then colour where IR's markers project "
            "(colour waits for IR; only for a camera whose IR view covers its colour view)"
        },
    )
    full_color_every: int = field(
        default=15,
        metadata={
            **check(in_range(1, 10000)),
            "doc": "ir_first: a whole colour image is searched every this many pairs, for "
            "markers IR does not see",
        },
    )
