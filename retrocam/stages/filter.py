"""The ``filter`` stage: pass on only the markers a user asked for.

::

    stages:
      - filter: {ids: [7, 23], max_distance_m: 3.0, max_reproj_px: 2.0}

Like aruco_ros's single-marker mode, but for any set of ids, and with limits
that reject poses a robot should not act on: markers further than
``max_distance_m`` (their pose is noisy), and markers none of whose streams
reprojects within ``max_reproj_px``. A pair whose markers are all dropped is
still passed on, with no markers, so outputs keep their rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from ..fuse import MarkerPose
from ..result import PairResult
from ..schema import check, positive


@dataclass(frozen=True)
class FilterOptions:
    """Options of the ``filter`` stage."""

    ids: tuple[int, ...] | None = field(
        default=None, metadata={"doc": "keep only these marker ids; null keeps every id"}
    )
    max_distance_m: float | None = field(
        default=None, metadata={**check(positive), "doc": "drop markers further than this"}
    )
    max_reproj_px: float | None = field(
        default=None,
        metadata={**check(positive), "doc": "drop markers whose best stream reprojects worse"},
    )


class FilterStage:
    """Drops markers by id, distance and reprojection error; see the module docstring."""

    name = "filter"

    def __init__(self, options: FilterOptions, camera: str) -> None:
        self.options = options
        self.camera = camera
        self._ids = None if options.ids is None else frozenset(options.ids)
        self._kept = 0
        self._dropped = 0

    def _keep(self, m: MarkerPose) -> bool:
        o = self.options
        if self._ids is not None and m.id not in self._ids:
            return False
        if o.max_distance_m is not None and m.distance_m > o.max_distance_m:
            return False
        if o.max_reproj_px is not None:
            reproj = min((s.reproj_px for s in (m.color, m.ir) if s is not None), default=math.inf)
            if reproj > o.max_reproj_px:
                return False
        return True

    def process(self, result: PairResult) -> PairResult:
        """Keep the markers that pass every limit."""
        kept = tuple(m for m in result.markers if self._keep(m))
        self._kept += len(kept)
        self._dropped += len(result.markers) - len(kept)
        return result if len(kept) == len(result.markers) else replace(result, markers=kept)

    def counters(self) -> dict[str, int]:
        """Markers kept and dropped so far."""
        return {"kept": self._kept, "dropped": self._dropped}
