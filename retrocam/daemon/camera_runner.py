"""One camera inside the daemon: its acquisition thread, reconnects, commands and state.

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

Only this thread touches the device. Other threads read what it publishes
(``snapshot()``: state, device description, projector state, counters) and
post commands (``call``), which it runs between two reads.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any, Protocol, TypeVar

from ..backends.base import Camera, CameraStats, DeviceInfo
from ..backends.capabilities import EmitterControl, EmitterState
from ..config import CameraConfig
from ..control import ControlError
from ..errors import (
    BackendUnavailableError,
    CameraError,
    ConfigError,
    EndOfStreamError,
    FrameTimeoutError,
    RecordingError,
    RetrocamError,
    UnsupportedError,
)
from ..frames import FramePair
from .commands import CommandQueue
from .statistics import DeviceCounts

log = logging.getLogger(__name__)
T = TypeVar("T")

#: How long ``read`` waits before the thread looks for commands and a stop request.
READ_TIMEOUT_S = 0.1
#: How often the thread re-reads the projector state from the device while streaming.
EMITTER_REFRESH_S = 1.0
#: The states after which a camera runs no more (``ended``, ``stopped``, ``failed``).
FINAL = ("ended", "stopped", "failed")
#: Errors that reopening cannot cure.
PERMANENT = (ConfigError, RecordingError, BackendUnavailableError, UnsupportedError)


@dataclass(frozen=True)
class Backoff:
    """Reconnect delays: ``initial_s``, doubling, capped at ``max_s``."""

    initial_s: float = 0.5
    max_s: float = 30.0

    def delay(self, attempt: int) -> float:
        """The wait before reconnect attempt ``attempt`` (1 for the first)."""
        # The exponent capped: 2 ** 1024 is past a float (a camera unplugged for days).
        return min(self.max_s, self.initial_s * 2 ** min(max(0, attempt - 1), 64))


@dataclass(frozen=True)
class RunnerSnapshot:
    """What the camera thread last published about its camera.

    Attributes:
        state: the runner's state (see the module docstring).
        error: why it is reconnecting or failed; empty otherwise.
        info: the device description from the last open.
        emitter: the projector state the device last reported, None without a
            switchable projector, or ``{"error": ...}`` when reading it failed.
        counts: device counters for the whole run and since the last open.
    """

    state: str
    error: str
    info: DeviceInfo
    emitter: dict[str, Any] | None
    counts: DeviceCounts


def emitter_dict(state: EmitterState) -> dict[str, Any]:
    """A projector state as JSON."""
    return {"mode": state.mode, "laser_power_mw": state.laser_power_mw}


class CameraRunner:
    """Opens, reads and reopens one camera on its own thread; see the module docstring."""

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
        self.commands = CommandQueue(self.name)
        self.opened_once = threading.Event()
        self.thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self._state = "opening"
        self._error = ""
        self._reconnects = 0
        self._before_open = CameraStats()  # sums of the counters of every earlier open
        self._emitter: dict[str, Any] | None = None
        self._emitter_read_at = 0.0
        self._snapshot = self._make_snapshot()

    # -- read by other threads ----------------------------------------------------------------

    @property
    def state(self) -> str:
        """The runner's state."""
        return self._state

    @property
    def error(self) -> str:
        """Why the camera is reconnecting or failed; empty otherwise."""
        return self._error

    @property
    def reconnects(self) -> int:
        """Successful reopens after the first open."""
        return self._reconnects

    def snapshot(self) -> RunnerSnapshot:
        """What the camera thread last published."""
        return self._snapshot

    @property
    def attempted(self) -> bool:
        """True once the first open has succeeded, failed, or is being retried.

        The daemon reports READY to systemd when every camera has got this far, so
        a robot whose camera is unplugged at boot still comes up (and reconnects
        when the camera appears) instead of timing out its start.
        """
        return self.opened_once.is_set() or self.done or self._state == "reconnecting"

    @property
    def done(self) -> bool:
        """True in a final state: ended, stopped or failed."""
        return self._state in FINAL

    def call(self, fn: Callable[[Camera], T], timeout_s: float) -> T:
        """Run ``fn(camera)`` on the camera's thread; see ``CommandQueue.call``."""
        return self.commands.call(lambda: fn(self.camera), timeout_s)

    def get_emitter(self, timeout_s: float) -> dict[str, Any]:
        """The projector state, read from the device on the camera's thread."""
        return self.call(lambda cam: self._emitter_now(cam, None), timeout_s)

    def set_emitter(
        self, mode: Any, laser_power_mw: float | None, timeout_s: float
    ) -> dict[str, Any]:
        """Switch the projector on the camera's thread; returns the state the device reports."""
        return self.call(lambda cam: self._emitter_now(cam, (mode, laser_power_mw)), timeout_s)

    # -- the camera thread --------------------------------------------------------------------

    def start(self) -> None:
        """Start the acquisition thread."""
        self.thread = threading.Thread(target=self._run, name=f"retrocam-{self.name}", daemon=True)
        self.thread.start()

    def _emitter_now(self, cam: Camera, request: tuple[Any, float | None] | None) -> dict[str, Any]:
        control = cam.capability(EmitterControl)
        if control is None:
            msg = f"camera {self.name!r} has no switchable IR projector"
            raise ControlError(msg)
        state = control.get_emitter() if request is None else control.set_emitter(*request)
        self._emitter = emitter_dict(state)
        self._emitter_read_at = time.monotonic()
        self._publish()
        return self._emitter

    def _refresh_emitter(self) -> None:
        control = self.camera.capability(EmitterControl) if self.camera.is_open else None
        if control is None:
            self._emitter = None
            return
        try:
            self._emitter = emitter_dict(control.get_emitter())
        except RetrocamError as exc:
            self._emitter = {"error": str(exc)}
        self._emitter_read_at = time.monotonic()

    def _counts(self) -> DeviceCounts:
        last = self.camera.stats
        # Once closed, the last open's counters are already folded into ``_before_open``.
        now = last if self.camera.is_open else CameraStats()
        b = self._before_open
        return DeviceCounts(
            pairs=b.pairs + now.pairs,
            timeouts=b.timeouts + now.timeouts,
            errors=b.errors + now.errors,
            unpaired=b.unpaired_color + now.unpaired_color + b.unpaired_ir + now.unpaired_ir,
            dropped_frames=b.dropped_frames + now.dropped_frames,
            reconnects=self._reconnects,
            since_open=replace(last),
            clock=self.camera.clock_state().as_dict(),
        )

    def _make_snapshot(self) -> RunnerSnapshot:
        return RunnerSnapshot(
            self._state, self._error, self.camera.info, self._emitter, self._counts()
        )

    def _publish(self) -> None:
        self._snapshot = self._make_snapshot()

    def _set(self, state: str, error: str = "") -> None:
        with self._lock:
            self._state = state
            self._error = error
        if state == "streaming":
            self.commands.accept()
        else:
            why = {"reconnecting": "is reconnecting", "opening": "is opening"}
            self.commands.refuse(why.get(state, f"has {state}"))
        self._publish()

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
                self._reconnects += 1
                log.info("camera %s: reconnected (%d so far)", self.name, self._reconnects)
            else:
                log.info(
                    "camera %s: opened %s%s",
                    self.name,
                    info.model,
                    f" ({info.connection})" if info.connection else "",
                )
            self._refresh_emitter()
            self.opened_once.set()
            self._set("streaming")
            return True
        return False

    def _stream(self) -> str:
        """Read until the source ends, a stop, or a device error; returns why it ended."""
        cam = self.camera
        while not self._stop.is_set():
            self.commands.run_pending()
            if time.monotonic() - self._emitter_read_at >= EMITTER_REFRESH_S:
                self._refresh_emitter()
            try:
                pair = cam.read(READ_TIMEOUT_S)
            except FrameTimeoutError:
                self._publish()
                continue
            except EndOfStreamError:
                log.info("camera %s: source ended after %d pairs", self.name, cam.stats.pairs)
                return "ended"
            self._publish()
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
            if not self.done:
                self._set("stopped")
            self._publish()

    def _close(self) -> None:
        was_open = self.camera.is_open
        counts = self.camera.stats
        try:
            self.camera.close()
        except Exception:
            log.exception("camera %s: close failed", self.name)
        if was_open:
            # Fold this open's counters into the run's, so totals never go backwards
            # when the next open starts its own from zero.
            b = self._before_open
            self._before_open = CameraStats(
                pairs=b.pairs + counts.pairs,
                timeouts=b.timeouts + counts.timeouts,
                errors=b.errors + counts.errors,
                unpaired_color=b.unpaired_color + counts.unpaired_color,
                unpaired_ir=b.unpaired_ir + counts.unpaired_ir,
                dropped_frames=b.dropped_frames + counts.dropped_frames,
            )
        self._emitter = None
        self._publish()

    def join(self, timeout: float) -> None:
        """Wait for the thread to finish."""
        if self.thread is not None:
            self.thread.join(timeout)


class Joinable(Protocol):
    """A runner of either kind (this module's, or ``process_runner.py``'s)."""

    def join(self, timeout: float) -> None: ...


def wait_all(runners: Sequence[Joinable], timeout: float) -> None:
    """Join every runner within ``timeout`` seconds in total."""
    deadline = time.monotonic() + timeout
    for r in runners:
        r.join(max(0.0, deadline - time.monotonic()))
