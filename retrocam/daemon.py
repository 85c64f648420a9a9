"""The acquisition daemon: cameras -> pipeline -> outputs, until the sources end or a signal.

Each camera gets its own acquisition thread, which reads pairs and submits
them to the shared pipeline. A live camera's lane drops its oldest pair when
detection falls behind (and counts it); a recording's lane makes the reader
wait, so a replay is lossless.

A camera that fails to open, or fails while streaming, is logged and left
out; the others carry on. The daemon ends when every camera's source has
ended (a replay without ``loop``) or when ``request_stop`` is called (the
command line calls it on SIGINT and SIGTERM). On the way out it drains what is
queued, flushes every output and closes every camera.

Exit status of ``run``: 0 when every camera ran to its end or until the stop
request; 1 when a camera or an output failed (a full disk, for example).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Sequence
from dataclasses import dataclass

from .backends.base import Camera
from .backends.registry import load_backend
from .config import CameraConfig, Config
from .detect import MarkerDetector
from .dictionary import load_dictionary
from .errors import EndOfStreamError, FrameTimeoutError, RetrocamError
from .outputs import Output, build_outputs
from .pipeline import Pipeline, lit_ir_gate
from .queues import Policy

log = logging.getLogger(__name__)

#: How long an acquisition thread waits in ``read`` before it checks for a stop request.
READ_TIMEOUT_S = 0.25


@dataclass
class CameraRun:
    """One camera inside the daemon."""

    config: CameraConfig
    camera: Camera | None = None
    state: str = "created"
    error: str = ""
    thread: threading.Thread | None = None
    timeouts: int = 0


class Daemon:
    """Runs a configuration; see the module docstring."""

    def __init__(self, config: Config, outputs: Sequence[Output] | None = None) -> None:
        self.config = config
        self._given_outputs = list(outputs) if outputs is not None else None
        self._stop = threading.Event()
        self.cameras: dict[str, CameraRun] = {
            name: CameraRun(cfg) for name, cfg in config.cameras.items() if cfg.enabled
        }
        self.pipeline: Pipeline | None = None

    def request_stop(self) -> None:
        """Ask the daemon to finish (safe to call from a signal handler)."""
        self._stop.set()

    def _policy(self, run: CameraRun, camera: Camera) -> Policy:
        if run.config.queue != "auto":
            return run.config.queue
        return "drop_oldest" if camera.live else "block"

    def _acquire(self, run: CameraRun) -> None:
        cam = run.camera
        assert cam is not None and self.pipeline is not None
        name = run.config.name
        run.state = "streaming"
        try:
            while not self._stop.is_set():
                try:
                    pair = cam.read(READ_TIMEOUT_S)
                except FrameTimeoutError:
                    run.timeouts += 1
                    continue
                except EndOfStreamError:
                    run.state = "ended"
                    log.info("camera %s: source ended after %d pairs", name, cam.stats.pairs)
                    return
                if not self.pipeline.submit(name, pair, self._stop):
                    break  # a stop request ended a wait for room in the queue
            run.state = "stopped"
        except RetrocamError as exc:
            run.state = "failed"
            run.error = str(exc)
            log.error("camera %s: %s", name, exc)
        except Exception:
            run.state = "failed"
            run.error = "internal error (see log)"
            log.exception("camera %s: acquisition failed", name)
        finally:
            self.pipeline.close_camera(name)

    def run(self) -> int:
        """Run until every source ends or a stop is requested; returns the exit status.

        Raises:
            ConfigError: the markers or detection configuration is invalid.
        """
        cfg = self.config
        dictionary = load_dictionary(cfg.markers.dictionary, cfg.base_dir)
        rgb = MarkerDetector(dictionary, cfg.markers, cfg.detection.rgb, "color", "detection.rgb")
        ir = MarkerDetector(dictionary, cfg.markers, cfg.detection.ir, "ir", "detection.ir")
        outputs = (
            self._given_outputs if self._given_outputs is not None else build_outputs(cfg.outputs)
        )
        self.pipeline = pipeline = Pipeline(
            rgb, ir, outputs, cfg.fusion, cfg.pipeline, lit_ir_gate(cfg.detection.lit_ir_frames)
        )
        try:
            self._open_cameras()
            for name, run in self.cameras.items():
                if run.camera is not None:
                    pipeline.add_camera(name, self._policy(run, run.camera))
            if not any(r.camera is not None for r in self.cameras.values()):
                log.error("no camera could be opened")
                return 1
            pipeline.start()
            for name, run in self.cameras.items():
                if run.camera is not None:
                    run.thread = threading.Thread(
                        target=self._acquire, args=(run,), name=f"retrocam-{name}", daemon=True
                    )
                    run.thread.start()
            while not self._stop.is_set() and not pipeline.finished():
                self._stop.wait(0.05)
        finally:
            self._shutdown(outputs)
        failed = [n for n, r in self.cameras.items() if r.state == "failed"]
        output_errors = self.pipeline.output_errors if self.pipeline is not None else {}
        for name, count in output_errors.items():
            log.error("output %s: %d writes failed", name, count)
        return 1 if failed or output_errors else 0

    def _open_cameras(self) -> None:
        for name, run in self.cameras.items():
            if self._stop.is_set():
                return
            cfg = run.config
            try:
                cam = load_backend(cfg.backend)(name, cfg.options)
                cam.open()
            except RetrocamError as exc:
                run.state = "failed"
                run.error = str(exc)
                log.error("camera %s: cannot open: %s", name, exc)
                continue
            run.camera = cam
            info = cam.info
            log.info(
                "camera %s: opened %s%s",
                name,
                info.model,
                f" ({info.connection})" if info.connection else "",
            )

    def _shutdown(self, outputs: Sequence[Output]) -> None:
        self._stop.set()  # acquisition threads still reading stop now; ended ones are gone already
        for run in self.cameras.values():
            if run.thread is not None:
                run.thread.join(2.0)
        for run in self.cameras.values():
            if run.camera is not None:
                try:
                    run.camera.close()
                except Exception:
                    log.exception("camera %s: close failed", run.config.name)
        if self.pipeline is not None:
            for name, run in self.cameras.items():
                if run.camera is not None:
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
        for name, run in self.cameras.items():
            if run.camera is None:
                continue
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
            log.info(
                "camera %s: %s, %d pairs read, %d processed, %d dropped, %d unpaired, %d markers%s",
                name,
                run.state,
                cam.stats.pairs,
                c.processed,
                q.dropped,
                cam.stats.unpaired_color + cam.stats.unpaired_ir,
                c.markers,
                timing,
            )
