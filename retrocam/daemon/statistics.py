"""One statistics record per camera, with the lifetime of every number stated.

Two lifetimes:

- **run**: since this daemon (this configuration) started. Run numbers never
  go down, whatever the camera does: a reconnect adds the new open's counts
  to those of the opens before it.
- **open**: since the camera last opened; reset by every reconnect. They sit
  under ``since_open`` and describe the current connection (skew, pairs).

The same record is what the status snapshot shows per camera, what the
end-of-run summary logs, and what ``contract.STATUS_CAMERA_KEYS`` lists.

=====================  ====  ===========================================================
key                    life  meaning
=====================  ====  ===========================================================
``pairs_in``           run   pairs the camera delivered
``timeouts``           run   reads that found no pair in time
``unpaired``           run   frames that found no partner of the other stream
``dropped_frames``     run   frames the device or SDK reported lost
``device_errors``      run   reads that failed with a device error
``reconnects``         run   successful reopens after the first open
``dropped``            run   pairs the camera's lane discarded because detection fell behind,
                             and, with ``pipeline.camera_processes``, results its process
                             discarded because the hand-over to the daemon fell behind
``processed``          run   pairs detected and fused
``failed``             run   pairs whose processing raised
``markers``            run   markers in processed pairs
``lost``               run   pairs a camera's process (``pipeline.camera_processes``) had read
                             when it died, whose results never reached the daemon; counted
                             from its last report, at most 0.25 s old, so what it read,
                             dropped or failed after that report is not in the count; 0 in
                             the daemon's process
``since_open``         open  ``pairs``, ``timeouts``, ``unpaired``, ``dropped_frames``,
                             ``last_skew_ns``, ``max_abs_skew_ns`` of the current open
``clock``              open  how stamps are put on the host clock
                             (``host_time.ClockState``): ``source``, ``offset_ms``,
                             ``drift_ppm``, ``residual_p99_ms``, ``settled``,
                             ``latency_ms``; ``resets`` counts over the run
=====================  ====  ===========================================================
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from ..backends.base import CameraStats
from ..stats import Percentiles


@dataclass(frozen=True)
class DeviceCounts:
    """What the camera thread counted: run totals and the current open's ``CameraStats``."""

    pairs: int = 0
    timeouts: int = 0
    errors: int = 0
    unpaired: int = 0
    dropped_frames: int = 0
    reconnects: int = 0
    since_open: CameraStats = field(default_factory=CameraStats)
    clock: Mapping[str, Any] | None = None


@dataclass(frozen=True)
class CameraStatistics:
    """The per-camera record; see the module docstring for each field's lifetime."""

    pairs_in: int
    timeouts: int
    unpaired: int
    dropped_frames: int
    device_errors: int
    reconnects: int
    dropped: int
    processed: int
    failed: int
    markers: int
    since_open: CameraStats
    clock: Mapping[str, Any] | None = None
    lost: int = 0

    def as_dict(self) -> dict[str, Any]:
        """The record as status JSON."""
        o = self.since_open
        return {
            "pairs_in": self.pairs_in,
            "timeouts": self.timeouts,
            "unpaired": self.unpaired,
            "dropped_frames": self.dropped_frames,
            "device_errors": self.device_errors,
            "reconnects": self.reconnects,
            "dropped": self.dropped,
            "processed": self.processed,
            "failed": self.failed,
            "markers": self.markers,
            "lost": self.lost,
            "since_open": {
                "pairs": o.pairs,
                "timeouts": o.timeouts,
                "unpaired": o.unpaired_color + o.unpaired_ir,
                "dropped_frames": o.dropped_frames,
                "last_skew_ns": o.last_skew_ns,
                "max_abs_skew_ns": o.max_abs_skew_ns,
            },
            "clock": None if self.clock is None else dict(self.clock),
        }

    def summary(self) -> str:
        """One line for the end-of-run log."""
        reconnects = f", {self.reconnects} reconnects" if self.reconnects else ""
        failed = f", {self.failed} failed" if self.failed else ""
        lost = f", {self.lost} lost with a dead process" if self.lost else ""
        return (
            f"{self.pairs_in} pairs read, {self.processed} processed, {self.dropped} dropped, "
            f"{self.unpaired} unpaired, {self.markers} markers{failed}{lost}{reconnects}"
        )


def camera_statistics(
    counts: DeviceCounts, dropped: int, processed: int, failed: int, markers: int
) -> CameraStatistics:
    """The record from the camera thread's counts and the pipeline's."""
    return CameraStatistics(
        pairs_in=counts.pairs,
        timeouts=counts.timeouts,
        unpaired=counts.unpaired,
        dropped_frames=counts.dropped_frames,
        device_errors=counts.errors,
        reconnects=counts.reconnects,
        dropped=dropped,
        processed=processed,
        failed=failed,
        markers=markers,
        since_open=counts.since_open,
        clock=counts.clock,
    )


@dataclass
class RateMeter:
    """A camera's pairs in and out per second, between two status ticks."""

    t: float = field(default_factory=time.monotonic)
    pairs_in: int = 0
    pairs_out: int = 0
    fps_in: float = 0.0
    fps_out: float = 0.0

    def update(self, pairs_in: int, pairs_out: int) -> None:
        """Rates since the last update, from the run's counts now."""
        now = time.monotonic()
        dt = now - self.t
        if dt <= 0:
            return
        self.fps_in = (pairs_in - self.pairs_in) / dt
        self.fps_out = (pairs_out - self.pairs_out) / dt
        self.t, self.pairs_in, self.pairs_out = now, pairs_in, pairs_out


def percentiles_dict(p: Percentiles) -> dict[str, float | None]:
    """``{"p50": ..., "p90": ..., "p99": ...}`` in milliseconds to 0.01 (None before a value)."""
    return {
        f"p{q}": (None if (v := p.percentile(q)) is None else round(v, 2)) for q in (50, 90, 99)
    }
