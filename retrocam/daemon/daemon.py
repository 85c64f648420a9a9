"""The acquisition daemon: cameras -> pipeline -> outputs, until the sources end or a signal.

Each camera has a ``CameraRunner``: its own acquisition thread, which reads
pairs, submits them to the shared pipeline and reopens the device with
exponential backoff when it is lost (see ``camera_runner``). A live camera's
lane drops its oldest pair when detection falls behind (and counts it); a
recording's lane makes the reader wait, so a replay is lossless. Cameras are
independent: one that fails or reconnects never stalls the others.

The daemon ends when every camera is in a final state (every finite source
has ended, or the remaining ones failed for good) or when ``request_stop`` is
called (the command line calls it on SIGINT and SIGTERM). On the way out it
drains what is queued, flushes every output and closes every camera.

Once a second (``daemon.status_period_s``) it builds a status snapshot
(``status()``), hands it to outputs that take status (Zenoh) and pings the
systemd watchdog while every camera is healthy.

Exit status of ``run``: 0 when every camera ran to its end or until the stop
request; 1 when a camera failed for good or an output failed (a full disk).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from . import systemd
from .backends.base import Camera
from .backends.capabilities import EmitterControl, EmitterMode
from .backends.registry import load_backend
from .camera_runner import Backoff, CameraRunner, wait_all
from .config import Config
from .detect import MarkerDetector
from .dictionary import load_dictionary
from .errors import RetrocamError
from .frames import FramePair
from .outputs import Output, build_outputs
from .pipeline import Pipeline, lit_ir_gate
from .queues import Policy

log = logging.getLogger(__name__)

__all__ = ["Daemon", "DaemonError"]


class DaemonError(RetrocamError):
    """A control request the daemon cannot carry out (unknown camera, no emitter)."""


@dataclass
class _Rates:
    t: float = field(default_factory=time.monotonic)
    pairs_in: int = 0
    pairs_out: int = 0
    fps_in: float = 0.0
    fps_out: float = 0.0


def _pct(p: Any) -> dict[str, float | None]:
    return {
        f"p{q}": (None if (v := p.percentile(q)) is None else round(v, 2)) for q in (50, 90, 99)
    }


class Daemon:
    """Runs a configuration; see the module docstring."""

    def __init__(self, config: Config, outputs: Sequence[Output] | None = None) -> None:
        self.config = config
        self._given_outputs = list(outputs) if outputs is not None else None
        self._stop = threading.Event()
        self.reload_requested = False
        self.runners: dict[str, CameraRunner] = {}
        self.pipeline: Pipeline | None = None
        self._outputs: list[Output] = []
        self._rates: dict[str, _Rates] = {}
        self._started = time.time()
        self.ready = threading.Event()

    # -- control ------------------------------------------------------------------------------

    def request_stop(self, reload: bool = False) -> None:
        """Ask the daemon to finish (safe to call from a signal handler)."""
        self.reload_requested = self.reload_requested or reload
        self._stop.set()

    def _emitter(self, camera: str) -> EmitterControl:
        run = self.runners.get(camera)
        if run is None:
            msg = f"no camera {camera!r} (cameras: {', '.join(self.runners) or 'none'})"
            raise DaemonError(msg)
        control = run.camera.capability(EmitterControl) if run.camera.is_open else None
        if control is None:
            why = "is not streaming" if not run.camera.is_open else "has no switchable IR projector"
            msg = f"camera {camera!r} {why}"
            raise DaemonError(msg)
        return control

    def get_emitter(self, camera: str) -> dict[str, Any]:
        """The projector state of ``camera`` as the device reports it."""
        state = self._emitter(camera).get_emitter()
        return {"camera": camera, "mode": state.mode, "laser_power_mw": state.laser_power_mw}

    def set_emitter(
        self, camera: str, mode: EmitterMode, laser_power_mw: float | None = None
    ) -> dict[str, Any]:
        """Switch the projector of ``camera``; returns the state the device then reports.

        Raises:
            DaemonError: no such camera, or it has no projector.
            UnsupportedError: the device refuses the request (with the reason).
        """
        state = self._emitter(camera).set_emitter(mode, laser_power_mw)
        return {"camera": camera, "mode": state.mode, "laser_power_mw": state.laser_power_mw}

    # -- status -------------------------------------------------------------------------------

    def camera_status(self, name: str) -> dict[str, Any]:
        """Health of one camera: state, rates, drops, latencies, device, emitter."""
        run = self.runners[name]
        cam = run.camera
        pipe = self.pipeline
        rates = self._rates.setdefault(name, _Rates())
        out: dict[str, Any] = {
            "camera": name,
            "backend": run.config.backend,
            "state": run.state,
            "error": run.error,
            "reconnects": run.reconnects,
            "device": {
                "model": cam.info.model,
                "serial": cam.info.serial,
                "connection": cam.info.connection,
            },
            "pairs_in": run.pairs_total,
            "fps_in": round(rates.fps_in, 2),
            "fps_out": round(rates.fps_out, 2),
            "timeouts": run.timeouts,
            "unpaired": cam.stats.unpaired_color + cam.stats.unpaired_ir,
            "dropped_frames": cam.stats.dropped_frames,
        }
        if pipe is not None:
            c = pipe.counters(name)
            q = pipe.queue_stats(name)
            out.update(
                processed=c.processed,
                dropped=q.dropped,
                failed=c.failed,
                markers=c.markers,
                latency_ms=_pct(c.latency_ms),
                detect_rgb_ms=_pct(c.detect_rgb_ms),
                detect_ir_ms=_pct(c.detect_ir_ms),
            )
        emitter: dict[str, Any] | None = None
        try:
            control = cam.capability(EmitterControl) if cam.is_open else None
            if control is not None:
                st = control.get_emitter()
                emitter = {"mode": st.mode, "laser_power_mw": st.laser_power_mw}
        except RetrocamError as exc:
            emitter = {"error": str(exc)}
        out["emitter"] = emitter
        return out

    def status(self) -> dict[str, Any]:
        """The whole daemon's health (what ``retrocam status`` shows)."""
        return {
            "time": time.time(),
            "uptime_s": round(time.time() - self._started, 1),
            "config": self.config.origin,
            "cameras": {name: self.camera_status(name) for name in self.runners},
            "output_errors": self.pipeline.output_errors if self.pipeline is not None else {},
        }

    def _update_rates(self) -> None:
        now = time.monotonic()
        for name, run in self.runners.items():
            r = self._rates.setdefault(name, _Rates())
            dt = now - r.t
            if dt <= 0:
                continue
            processed = self.pipeline.counters(name).processed if self.pipeline else 0
            r.fps_in = (run.pairs_total - r.pairs_in) / dt
            r.fps_out = (processed - r.pairs_out) / dt
            r.t, r.pairs_in, r.pairs_out = now, run.pairs_total, processed

    def _publish_status(self) -> None:
        snapshot = self.status()
        for out in self._outputs:
            publish = getattr(out, "publish_status", None)
            if publish is None:
                continue
            try:
                publish(snapshot)
            except Exception:
                log.exception("output %s: publishing status failed", getattr(out, "name", out))

    # -- running ------------------------------------------------------------------------------

    def _policy(self, queue: str, camera: Camera) -> Policy:
        if queue != "auto":
            return queue  # type: ignore[return-value]
        return "drop_oldest" if camera.live else "block"

    def _build_outputs(self) -> list[Output]:
        if self._given_outputs is not None:
            return list(self._given_outputs)
        outputs = list(build_outputs(self.config.outputs))
        if self.config.zenoh.enabled:
            from .transport.zenoh_link import ZenohLink

            outputs.append(ZenohLink(self.config.zenoh, self))
        return outputs

    def run(self) -> int:
        """Run until every source ends or a stop is requested; returns the exit status.

        Raises:
            ConfigError: the markers, detection or output configuration is invalid.
        """
        cfg = self.config
        dictionary = load_dictionary(cfg.markers.dictionary, cfg.base_dir)
        rgb = MarkerDetector(dictionary, cfg.markers, cfg.detection.rgb, "color", "detection.rgb")
        ir = MarkerDetector(dictionary, cfg.markers, cfg.detection.ir, "ir", "detection.ir")
        backoff = Backoff(cfg.daemon.reconnect_initial_s, cfg.daemon.reconnect_max_s)
        for name, cam_cfg in cfg.cameras.items():
            if not cam_cfg.enabled:
                continue
            camera = load_backend(cam_cfg.backend)(name, cam_cfg.options)
            self.runners[name] = CameraRunner(
                cam_cfg, camera, self._submitter(name), backoff, self._stop
            )
        self._outputs = outputs = self._build_outputs()
        self.pipeline = pipeline = Pipeline(
            rgb, ir, outputs, cfg.fusion, cfg.pipeline, lit_ir_gate(cfg.detection.lit_ir_frames)
        )
        notifier = systemd.Notifier.from_environment()
        try:
            for name, run in self.runners.items():
                pipeline.add_camera(name, self._policy(run.config.queue, run.camera))
            pipeline.start()
            for run in self.runners.values():
                run.start()
            self._supervise(notifier)
        finally:
            notifier.notify("STOPPING=1")
            self._shutdown(outputs)
        failed = [n for n, r in self.runners.items() if r.state == "failed"]
        for name, count in pipeline.output_errors.items():
            log.error("output %s: %d writes failed", name, count)
        return 1 if failed or pipeline.output_errors else 0

    def _submitter(self, name: str) -> Any:
        def submit(pair: FramePair, stop: threading.Event) -> bool:
            assert self.pipeline is not None
            return self.pipeline.submit(name, pair, stop)

        return submit

    def _supervise(self, notifier: systemd.Notifier) -> None:
        assert self.pipeline is not None
        period = self.config.daemon.status_period_s
        next_status = time.monotonic() + period
        closed: set[str] = set()
        while not self._stop.is_set():
            for name, run in self.runners.items():
                if run.done and name not in closed:
                    self.pipeline.close_camera(name)
                    closed.add(name)
            if not self.ready.is_set() and all(r.attempted for r in self.runners.values()):
                self.ready.set()
                notifier.notify("READY=1", f"STATUS={self._summary()}")
            if len(closed) == len(self.runners) and self.pipeline.finished():
                return
            now = time.monotonic()
            if now >= next_status:
                next_status = now + period
                self._update_rates()
                self._publish_status()
                if self._healthy():
                    notifier.notify("WATCHDOG=1", f"STATUS={self._summary()}")
            notifier.keepalive_if_due(self._healthy())
            self._stop.wait(0.05)

    def _healthy(self) -> bool:
        """True while the pipeline's workers run (a reconnecting camera is not a daemon fault)."""
        return self.pipeline is not None and self.pipeline.workers_alive()

    def _summary(self) -> str:
        states: dict[str, int] = {}
        for r in self.runners.values():
            states[r.state] = states.get(r.state, 0) + 1
        return ", ".join(f"{n} {s}" for s, n in sorted(states.items()))

    def _shutdown(self, outputs: Sequence[Output]) -> None:
        self._stop.set()  # acquisition threads still reading stop now; ended ones are gone already
        wait_all(list(self.runners.values()), 2.0)
        if self.pipeline is not None:
            for name in self.runners:
                self.pipeline.close_camera(name)
            self.pipeline.join(2.0)
            self.pipeline.shutdown()
        for out in outputs:
            try:
                out.close()
            except RetrocamError as exc:
                log.error("output %s: %s", getattr(out, "name", out), exc)
            except Exception:
                log.exception("output %s: close failed", getattr(out, "name", out))
        self._log_summary()

    def _log_summary(self) -> None:
        if self.pipeline is None:
            return
        for name, run in self.runners.items():
            cam = run.camera
            q = self.pipeline.queue_stats(name)
            c = self.pipeline.counters(name)
            rgb = c.detect_rgb_ms.percentile(50)
            irp = c.detect_ir_ms.percentile(50)
            timing = (
                f"; detect p50 rgb {rgb:.1f} ms, ir {irp:.1f} ms"
                if rgb is not None and irp is not None
                else ""
            )
            reconnects = f", {run.reconnects} reconnects" if run.reconnects else ""
            log.info(
                "camera %s: %s, %d pairs read, %d processed, %d dropped, %d unpaired, %d markers%s%s",
                name,
                run.state,
                run.pairs_total,
                c.processed,
                q.dropped,
                cam.stats.unpaired_color + cam.stats.unpaired_ir,
                c.markers,
                reconnects,
                timing,
            )
