"""What the daemon says about its cameras: statistics, status entries and the closing summary.

A camera run in the daemon's own process (a ``CameraRunner``) is described
from its thread's snapshot and the pipeline's counters for it. A camera run in
a process of its own (a ``ProcessRunner``) is described from that process's
last report, which the process assembles from its own daemon
(``camera_process.report``); only its rates are worked out here, from the
counters as this process sees them, so that a silent process shows them fall.

The keys are ``contract.STATUS_CAMERA_KEYS``; the lifetime of each number is
in ``statistics.py``.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from .camera_runner import CameraRunner
from .statistics import CameraStatistics, RateMeter, camera_statistics, percentiles_dict

if TYPE_CHECKING:
    from ..pipeline import Pipeline
    from .process_runner import ProcessRunner

# The closing summary is the daemon's: its lines keep the daemon's logger name
# ("daemon.daemon: camera front: stopped, ..."), which logs are searched for.
log = logging.getLogger("retrocam.daemon.daemon")


def statistics(
    name: str, run: CameraRunner | ProcessRunner, pipe: Pipeline | None
) -> CameraStatistics:
    """The statistics record of camera ``name``."""
    if not isinstance(run, CameraRunner):
        return run.statistics()
    snap = run.snapshot()
    if pipe is None:
        return camera_statistics(snap.counts, 0, 0, 0, 0)
    c = pipe.counters(name)
    return camera_statistics(
        snap.counts, pipe.queue_stats(name).dropped, c.processed, c.failed, c.markers
    )


def camera_status(
    camera: str, run: CameraRunner | ProcessRunner, pipe: Pipeline | None, rates: RateMeter
) -> dict[str, Any]:
    """Health of one camera: state, device, rates, counters, timings, stages and projector."""
    if not isinstance(run, CameraRunner):
        entry = run.status()
        entry.update(fps_in=round(rates.fps_in, 2), fps_out=round(rates.fps_out, 2))
        return entry
    snap = run.snapshot()
    out: dict[str, Any] = {
        "camera": camera,
        "backend": run.config.backend,
        "state": snap.state,
        "error": snap.error,
        "device": {
            "model": snap.info.model,
            "serial": snap.info.serial,
            "connection": snap.info.connection,
        },
        "fps_in": round(rates.fps_in, 2),
        "fps_out": round(rates.fps_out, 2),
        **statistics(camera, run, pipe).as_dict(),
        "processing_error": "",
    }
    if pipe is not None:
        c = pipe.counters(camera)
        out.update(
            processing_error=c.last_error if c.failed else "",
            latency_ms=percentiles_dict(c.latency_ms),
            # The status key keeps the contract's name of the colour stream.
            detect_rgb_ms=percentiles_dict(c.detect_color_ms),
            detect_ir_ms=percentiles_dict(c.detect_ir_ms),
            stages=pipe.stage_counters(camera),
        )
    out["emitter"] = snap.emitter
    return out


def log_summary(runners: Mapping[str, CameraRunner | ProcessRunner], pipe: Pipeline) -> None:
    """One line per camera (state, counters, detection's median times), and one per output
    that dropped or abandoned results."""
    for name, run in runners.items():
        if isinstance(run, CameraRunner):
            c = pipe.counters(name)
            colp = c.detect_color_ms.percentile(50)
            irp = c.detect_ir_ms.percentile(50)
        else:
            st = run.status()
            colp, irp = st["detect_rgb_ms"]["p50"], st["detect_ir_ms"]["p50"]
        timing = (
            f"; detect p50 color {colp:.1f} ms, ir {irp:.1f} ms"
            if colp is not None and irp is not None
            else ""
        )
        counts = statistics(name, run, pipe).summary()
        log.info("camera %s: %s, %s%s", name, run.state, counts, timing)
    for name, s in pipe.output_stats().items():
        if s.dropped or s.abandoned:
            log.warning(
                "output %s: %d written, %d dropped (queue full), %d abandoned at stop",
                name,
                s.written,
                s.dropped,
                s.abandoned,
            )
