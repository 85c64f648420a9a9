"""The fuser's bookkeeping: what it knows of each mounted camera, and the instants it fills.

An *instant* (``Instant``) gathers the results of different mounted cameras
whose stamps lie within ``robot.stamp_tolerance_ms`` of its first one; each
camera's part is a ``CameraView``. ``CameraState`` keeps what decides whom
an instant waits for: a camera's recent frame interval (from its stamps), the
pace its results arrive at, and which markers it saw lately. The rules that
use them are in ``multi_camera.py``.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from ..stats import Percentiles
from .combine import Seen

#: The frame interval assumed for a camera until two of its results have been seen.
DEFAULT_INTERVAL_S = 1.0 / 30.0
#: Stamp differences kept per camera for its observed frame interval (a median).
INTERVAL_WINDOW = 15


@dataclass(frozen=True, eq=False)
class CameraView:
    """One mounted camera's result in the output frame: its markers by id."""

    camera: str
    seq: int
    stamp_ns: int
    markers: dict[int, Seen]
    arrived: float
    lossless: bool


@dataclass
class CameraState:
    """What the fuser knows of one camera's recent results."""

    results: int = 0
    last_arrival: float = -1e9
    last_stamp_ns: int | None = None
    intervals: deque[float] = field(default_factory=lambda: deque(maxlen=INTERVAL_WINDOW))
    arrivals: deque[float] = field(default_factory=lambda: deque(maxlen=INTERVAL_WINDOW))
    last_seen: dict[int, int] = field(default_factory=dict)  # marker id -> result number

    def interval_s(self) -> float:
        """The frame interval, from the stamps (a median)."""
        return median(self.intervals, DEFAULT_INTERVAL_S)

    def pace_s(self) -> float:
        """How often its results arrive here: the frame interval, or longer when
        processing falls behind (a recording replayed as fast as it goes)."""
        return max(self.interval_s(), median(self.arrivals, 0.0))


def median(values: deque[float], default: float) -> float:
    if not values:
        return default
    ordered = sorted(values)
    return ordered[len(ordered) // 2]


@dataclass
class Instant:
    stamp_ns: int
    started: float
    views: dict[str, CameraView] = field(default_factory=dict)
    moved_on: set[str] = field(default_factory=set)  # cameras whose later results arrived
    awaited: dict[int, set[str]] = field(default_factory=dict)  # marker id -> cameras
    emitted: set[int] = field(default_factory=set)
    deadline: float | None = None  # set when the instant first waits for someone
    recordings: set[str] = field(default_factory=set)  # recordings it waits for, unbounded
    published: bool = False
    timed_out: bool = False

    def reported(self, camera: str) -> bool:
        return camera in self.views or camera in self.moved_on

    def markers(self) -> set[int]:
        return {i for v in self.views.values() for i in v.markers}


@dataclass
class RobotCounters:
    """The fuser's counters since it started (see the module docstring)."""

    results_in: int = 0
    dropped: int = 0
    waits: int = 0
    timeouts: int = 0
    fused: int = 0
    single: int = 0
    inconsistent: int = 0
    late: int = 0
    results_out: int = 0
    unmounted: int = 0
    bad_covariance: int = 0
    errors: int = 0
    latency_ms: Percentiles = field(default_factory=Percentiles)
