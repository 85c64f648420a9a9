"""One camera inside the daemon: its acquisition thread, reconnects and state.

States (``CameraRunner.state``):

- ``opening``: being opened for the first time;
- ``streaming``: pairs are flowing;
- ``reconnecting``: the device failed to open or was lost; the runner waits
  (exponential backoff from ``reconnect_initial_s``, doubling up to
  ``reconnect_max_s``) and opens it again, for as long as the daemon runs;
- ``ended``: a finite source (a replay without ``loop``) has no more pairs;
- ``stopped``: the daemon was asked to stop;
- ``failed``: an error that reopening cannot cure: a bad configuration, a
  missing or damaged recording, a missing SDK, an unsupported request.

Device errors (``DeviceLostError``, ``DeviceNotFoundError``, other
``CameraError``) lead to ``reconnecting``; the errors listed under ``failed``
do not, since retrying them would only repeat the same message forever.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from .backends.base import Camera
from .config import CameraConfig
from .errors import (
    BackendUnavailableError,
    CameraError,
    ConfigError,
    EndOfStreamError,
    FrameTimeoutError,
    RecordingError,
    RetrocamError,
    UnsupportedError,
)
from .frames import FramePair

log = logging.getLogger(__name__)

#: How long ``read`` waits before the thread looks for a stop request.
READ_TIMEOUT_S = 0.25
#: Errors that reopening cannot cure.
PERMANENT = (ConfigError, RecordingError, BackendUnavailableError, UnsupportedError)


@dataclass(frozen=True)
class Backoff:
    """Reconnect delays: ``initial_s``, doubling, capped at ``max_s``."""

    initial_s: float = 0.5
    max_s: float = 30.0

    def delay(self, attempt: int) -> float:
        """The wait before reconnect attempt ``attempt`` (1 for the first)."""
        return min(self.max_s, self.initial_s * 2 ** max(0, attempt - 1))


class CameraRunner:
    """Opens, reads and reopens one camera on its own thread."""

    def __init__(
        self,
        config: CameraConfig,
        camera: Camera,
        submit: Callable[[FramePair, threading.Event], bool],
        backoff: Backoff,
        stop: threading.Event,
    ) -> None:
        self.config = config
        self.camera = camera
        self.name = config.name
        self._submit = submit
        self.backoff = backoff
        self._stop = stop
        self.state = "opening"
        self.error = ""
        self.reconnects = 0
        self.timeouts = 0
        self.pairs_total = 0
        self.opened_once = threading.Event()
        self.thread: threading.Thread | None = None
        self._lock = threading.Lock()

    def start(self) -> None:
        """Start the acquisition thread."""
        self.thread = threading.Thread(target=self._run, name=f"retrocam-{self.name}", daemon=True)
        self.thread.start()

    @property
    def attempted(self) -> bool:
        """True once the first open has succeeded, failed, or is being retried.

        The daemon reports READY to systemd when every camera has got this far, so
        a robot whose camera is unplugged at boot still comes up (and reconnects
        when the camera appears) instead of timing out its start.
        """
        return self.opened_once.is_set() or self.done or self.state == "reconnecting"

    @property
    def done(self) -> bool:
        """True in a final state: ended, stopped or failed."""
        return self.state in ("ended", "stopped", "failed")

    def _set(self, state: str, error: str = "") -> None:
        with self._lock:
            self.state = state
            self.error = error

    def _open(self) -> bool:
        """Open the camera; False when the daemon should give up on it or stop."""
        attempt = 0
        while not self._stop.is_set():
            try:
                self.camera.open()
            except PERMANENT as exc:
                self._set("failed", str(exc))
                log.error("camera %s: cannot open: %s", self.name, exc)
                return False
            except CameraError as exc:
                attempt += 1
                delay = self.backoff.delay(attempt)
                self._set("reconnecting", str(exc))
                log.warning("camera %s: cannot open: %s; retrying in %.1f s", self.name, exc, delay)
                if self._stop.wait(delay):
                    return False
                continue
            info = self.camera.info
            if self.opened_once.is_set():
                self.reconnects += 1
                log.info("camera %s: reconnected (%d so far)", self.name, self.reconnects)
            else:
                log.info(
                    "camera %s: opened %s%s",
                    self.name,
                    info.model,
                    f" ({info.connection})" if info.connection else "",
                )
            self.opened_once.set()
            self._set("streaming")
            return True
        return False

    def _stream(self) -> str:
        """Read until the source ends, a stop, or a device error; returns why it ended."""
        cam = self.camera
        while not self._stop.is_set():
            try:
                pair = cam.read(READ_TIMEOUT_S)
            except FrameTimeoutError:
                self.timeouts += 1
                continue
            except EndOfStreamError:
                log.info("camera %s: source ended after %d pairs", self.name, cam.stats.pairs)
                return "ended"
            self.pairs_total += 1
            if not self._submit(pair, self._stop):
                break  # a stop request ended a wait for room in the queue
        return "stopped"

    def _run(self) -> None:
        try:
            while self._open():
                try:
                    outcome = self._stream()
                except PERMANENT as exc:
                    self._set("failed", str(exc))
                    log.error("camera %s: %s", self.name, exc)
                    return
                except CameraError as exc:
                    self._close()
                    self._set("reconnecting", str(exc))
                    log.warning("camera %s: %s; reconnecting", self.name, exc)
                    if self._stop.wait(self.backoff.delay(1)):
                        break
                    continue
                self._set(outcome)
                return
            if not self.done:
                self._set("stopped")
        except RetrocamError as exc:
            self._set("failed", str(exc))
            log.error("camera %s: %s", self.name, exc)
        except Exception:
            self._set("failed", "internal error (see log)")
            log.exception("camera %s: acquisition failed", self.name)
        finally:
            self._close()

    def _close(self) -> None:
        try:
            self.camera.close()
        except Exception:
            log.exception("camera %s: close failed", self.name)

    def join(self, timeout: float) -> None:
        """Wait for the thread to finish."""
        if self.thread is not None:
            self.thread.join(timeout)


def wait_all(runners: list[CameraRunner], timeout: float) -> None:
    """Join every runner within ``timeout`` seconds in total."""
    deadline = time.monotonic() + timeout
    for r in runners:
        r.join(max(0.0, deadline - time.monotonic()))
