"""The daemon's side of a camera in a process of its own (``pipeline.camera_processes``).

A ``ProcessRunner`` stands where a ``CameraRunner`` stands in the daemon and
answers the same questions (state, statistics, status, the projector), from
what the camera's process (``camera_process.py``) reports over its pipe. Its
reader thread hands each result it receives to ``deliver`` (the pipeline's
delivery of that camera, which passes it to the outputs and the robot-frame
fuser) and acknowledges it once it has been handed on, which lets the process
send the next (``process_wire.WINDOW``).

When the process dies without saying goodbye (an SDK that crashed it, an
out-of-memory kill), or hangs as a whole (silent for ``HUNG_AFTER_S``, then
killed), a live camera is started again in a new process after the
reconnect backoff, as a lost device is reopened; its counters carry on from
the dead process's last report (at most 0.25 s old), and the restart counts as
a reconnect. A
recording is not restarted (it would replay from its start): its camera fails.
Either way, and for a process killed at a stop, the pairs the dead process
had read whose results never arrived (in its lanes, in detection, in its
queue to the daemon) are counted as ``lost``: its last report's pairs read,
less those it dropped or failed and the results received from it. The report
is at most 0.25 s old, so what the process read, dropped or failed after it
is not in the count.

The camera object given here is built but never opened: it answers what the
daemon asks before starting (``can_wait``), and the process builds its own.
"""

from __future__ import annotations

import itertools
import logging
import multiprocessing
import signal
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, fields, replace
from multiprocessing import resource_tracker
from typing import Any

from ..backends.base import Camera, CameraStats
from ..config import CameraConfig, Config
from ..control import ControlError
from ..result import PairResult
from . import camera_process
from .camera_runner import FINAL, Backoff
from .process_wire import CameraReport, Link
from .statistics import CameraStatistics

log = logging.getLogger(__name__)

#: How long the reader waits for a message before it looks at the stop event.
POLL_S = 0.05
#: Of a control call's time, what the pipe's two crossings are given: the camera's
#: process waits the rest for its camera's thread, so its answer arrives in time.
PIPE_MARGIN_S = 0.3
#: A new process that has said nothing for this long (its interpreter's start and
#: imports take 1-3 s) is taken for hung as well.
FIRST_WORD_S = 30.0
#: A process that has sent its ``end`` gets this long to exit before it is killed.
EXIT_WAIT_S = 2.0
#: A process that has said nothing for this long (it reports every 0.25 s from a thread
#: of its own) is hung as a whole: a native call that holds the interpreter lock, a
#: stopped process. It is killed, and then treated as a process that died.
HUNG_AFTER_S = 10.0


@dataclass
class _Pending:
    """A control call waiting for its reply."""

    done: threading.Event
    ok: bool = False
    value: Any = None


def _added(before: CameraStatistics, now: CameraStatistics) -> CameraStatistics:
    """Run counters (every int field, and ``clock.resets``) of a dead process's camera and
    its successor's, added; the current connection's (``since_open``, the rest of
    ``clock``) are the successor's."""
    summed: dict[str, Any] = {
        f.name: getattr(before, f.name) + getattr(now, f.name)
        for f in fields(CameraStatistics)
        if isinstance(getattr(now, f.name), int)
    }
    if now.clock is not None and before.clock is not None:
        # ``clock.resets`` counts over the run, like the counters above.
        resets = int(before.clock.get("resets", 0)) + int(now.clock.get("resets", 0))
        summed["clock"] = {**now.clock, "resets": resets}
    elif before.clock is not None and now.clock is None:
        summed["clock"] = before.clock  # no report from the new process yet
    return replace(now, **summed)


_ZERO = CameraStatistics(0, 0, 0, 0, 0, 0, 0, 0, 0, 0, CameraStats())


class ProcessRunner:
    """One camera run in its own process; see the module docstring."""

    def __init__(
        self,
        config: CameraConfig,
        camera: Camera,
        whole: Config,
        backoff: Backoff,
        stop: threading.Event,
        daemon_class: Callable[..., Any],
    ) -> None:
        self.config = config
        #: What the camera's process runs (the daemon's class; ``camera_process.main``).
        self.daemon_class = daemon_class
        self.camera = camera
        self.name = config.name
        self.backoff = backoff
        self._whole = whole
        self._stop = stop
        #: Called with every result from the process, on the reader thread (set before start).
        self.deliver: Callable[[PairResult], None] | None = None
        #: Whether results cross with their images (an output shows or records them).
        self.images = True
        self.thread: threading.Thread | None = None
        self.restarts = 0
        self.pid: int | None = None
        #: The process's exit status from its ``end`` (0, or 1 when a pair or an output failed).
        self.exit_status: int | None = None
        # Each read by other threads as one value, so that none sees half of a change:
        # (state, error), and (counters of the processes that died before this one,
        # this process's last report).
        self._state_error = ("opening", "")
        self._attempted = False
        self._tally: tuple[CameraStatistics, CameraReport | None] = (_ZERO, None)
        self._link: Link | None = None
        self._generation = 0
        self._received = 0  # results received from the current process
        self._unacked: deque[int] = deque()  # the generation of each result not yet handed on
        self._lock = threading.RLock()  # _run holds it while _spawn takes it too
        self._calls: dict[int, _Pending] = {}
        self._ids = itertools.count(1)
        self._process: Any = None
        self._hung = False
        self._joined = False
        self._streamed = False  # this process has reported streaming (resets the backoff)
        self._silence = FIRST_WORD_S
        #: ``time.monotonic()`` of the process's last message (None before the first).
        self.heard_at: float | None = None

    # -- what the daemon reads ----------------------------------------------------------------

    @property
    def state(self) -> str:
        """The camera's state (``camera_runner.py``'s states)."""
        return self._state_error[0]

    @property
    def error(self) -> str:
        """Why the camera is reconnecting or failed; empty otherwise."""
        return self._state_error[1]

    @property
    def done(self) -> bool:
        """True in a final state, once every result the process sent has been received."""
        return self.state in FINAL

    @property
    def attempted(self) -> bool:
        """True once the camera's first open has succeeded, failed or is being retried."""
        return self._attempted or self.done

    def statistics(self) -> CameraStatistics:
        """The camera's statistics record, across the processes it has had."""
        base, report = self._tally
        return _added(base, report.statistics if report else _ZERO)

    def status(self) -> dict[str, Any]:
        """The camera's status as its process last reported it, with the process's own facts."""
        report = self._tally[1]
        out = dict(report.status) if report else self._not_yet_reported()
        out.update(self.statistics().as_dict())
        out["state"], out["error"] = self._state_error
        heard = self.heard_at
        out["process"] = {
            "pid": self.pid,
            "restarts": self.restarts,
            # How old the rest of this entry is (reports come every 0.25 s).
            "report_age_s": None if heard is None else round(time.monotonic() - heard, 2),
        }
        return out

    def _not_yet_reported(self) -> dict[str, Any]:
        """The status keys (``contract.STATUS_CAMERA_KEYS``) before the process's first report."""
        none: dict[str, float | None] = {"p50": None, "p90": None, "p99": None}
        return {
            "camera": self.name,
            "backend": self.config.backend,
            "device": {"model": "", "serial": "", "connection": ""},
            "fps_in": 0.0,
            "fps_out": 0.0,
            "processing_error": "",
            "latency_ms": none,
            "detect_rgb_ms": dict(none),
            "detect_ir_ms": dict(none),
            "stages": {},
            "emitter": None,
        }

    # -- control ------------------------------------------------------------------------------

    def get_emitter(self, timeout_s: float) -> dict[str, Any]:
        """The projector state, read by the camera's process."""
        return self._call("get_emitter", (self.name,), timeout_s)

    def set_emitter(
        self, mode: Any, laser_power_mw: float | None, timeout_s: float
    ) -> dict[str, Any]:
        """Switch the projector in the camera's process; returns the state the device reports."""
        return self._call("set_emitter", (self.name, mode, laser_power_mw), timeout_s)

    def _call(self, method: str, args: tuple[Any, ...], timeout_s: float) -> Any:
        link = self._link
        state = self.state
        if state != "streaming" or link is None:
            why = {"reconnecting": "is reconnecting", "opening": "is opening"}
            msg = f"camera {self.name!r} {why.get(state, f'has {state}')}"
            raise ControlError(msg)
        call_id = next(self._ids)
        pending = _Pending(threading.Event())
        self._calls[call_id] = pending
        try:
            inner = max(0.05, timeout_s - PIPE_MARGIN_S)
            if not link.send(("call", call_id, method, args, inner)) or not pending.done.wait(
                timeout_s
            ):
                msg = f"camera {self.name!r} did not answer within {timeout_s:g} s"
                raise ControlError(msg)
        finally:
            self._calls.pop(call_id, None)
        if not pending.ok:
            raise pending.value
        return pending.value

    # -- results ------------------------------------------------------------------------------

    def delivered(self) -> None:
        """The pipeline handed one of this camera's results on: the process may send another."""
        with self._lock:
            generation = self._unacked.popleft() if self._unacked else -1
            link = self._link if generation == self._generation else None
        if link is not None:
            link.send(("ack",))

    # -- the reader thread --------------------------------------------------------------------

    def start(self) -> None:
        """Start the camera's process and the thread that reads it."""
        self.thread = threading.Thread(target=self._run, name=f"retrocam-{self.name}", daemon=True)
        self.thread.start()

    def join(self, timeout: float) -> None:
        """Wait for the process's end; one still running after ``timeout`` is killed."""
        if self.thread is not None:
            self.thread.join(timeout)
        with self._lock:  # no new process starts after this (``_run`` checks under it)
            self._joined = True
            proc = self._process
        if proc is not None and proc.is_alive():
            log.warning("camera %s: its process did not stop in time; killing it", self.name)
            proc.kill()  # its reader sees the pipe close, reaps it and ends
        if self.thread is not None:
            self.thread.join(1.5)

    def _spawn(self) -> Link:
        ctx = multiprocessing.get_context("spawn")
        ours, theirs = ctx.Pipe()
        level = logging.getLogger().getEffectiveLevel()
        proc = ctx.Process(
            target=camera_process.main,
            args=(theirs, self.daemon_class, self._whole, self.name, self.images, level),
            name=f"retrocam-{self.name}",
            daemon=True,
        )
        # Its interpreter starts with SIGINT and SIGTERM blocked (a thread's signal mask
        # survives fork and exec), so a Ctrl-C to the whole group during its 1-3 s of
        # imports is not a KeyboardInterrupt there; it ignores them once it runs.
        # multiprocessing starts its resource tracker on the first spawn, unblocking both
        # in this thread as it does: started first, it leaves the mask alone.
        resource_tracker.ensure_running()
        stops = {signal.SIGINT, signal.SIGTERM}
        old = signal.pthread_sigmask(signal.SIG_BLOCK, stops)
        try:
            proc.start()
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)
        theirs.close()
        self._process, self.pid = proc, proc.pid
        link = Link(ours)
        with self._lock:
            self._generation += 1
            self._link = link
            self._received = 0
        return link

    def _run(self) -> None:
        attempt = 0
        try:
            while True:
                with self._lock:
                    if self._joined or self._stop.is_set():
                        self._set("stopped")
                        return
                    try:
                        link = self._spawn()
                    except OSError as exc:  # out of memory, out of processes: try again later
                        link, why = None, f"its process could not start: {exc}"
                if link is not None:
                    ended = self._read(link)
                    link.close()
                    code = self._reap(ended)
                    if ended or self._stop.is_set():
                        if not ended:  # killed at the stop (``join``): it had had its chance
                            self._count_lost()
                            self._set("stopped", f"its process exited ({_exit_text(code)})")
                        return
                    why = self._why_gone(code)
                    self._count_lost()
                    if self.camera.can_wait:
                        self._set("failed", why)
                        log.error("camera %s: %s", self.name, why)
                        return
                # A process that reached streaming resets the backoff, as a reopened device does.
                attempt = 1 if self._streamed else attempt + 1
                self._streamed = False
                delay = self.backoff.delay(attempt)
                # Retried, as a camera whose open failed is: the daemon may say READY.
                self._attempted = True
                self._set("reconnecting", why)
                log.warning("camera %s: %s; starting it again in %.1f s", self.name, why, delay)
                base = self.statistics()
                self._tally = (replace(base, reconnects=base.reconnects + 1), None)
                if self._stop.wait(delay):
                    self._set("stopped")
                    return
                self.restarts += 1
        except Exception:
            self._set("failed", "internal error (see log)")
            log.exception("camera %s: running its process failed", self.name)
            proc = self._process
            if proc is not None and proc.is_alive():
                proc.kill()

    def _count_lost(self) -> None:
        """Add what a process that died had read and not delivered to ``lost``."""
        base, report = self._tally
        if report is None:
            return
        st = report.statistics
        lost = max(0, st.pairs_in - st.dropped - st.failed - self._received)
        if lost:
            log.warning(
                "camera %s: %d pairs its process had read were lost with it (from its last report)",
                self.name,
                lost,
            )
            self._tally = (base, replace(report, statistics=replace(st, lost=st.lost + lost)))

    def _why_gone(self, code: int | None) -> str:
        """Why a process ended without its ``end``."""
        if not self._hung:
            return f"its process exited ({_exit_text(code)}) without a word"
        self._hung = False
        return f"its process hung (silent for {self._silence:g} s) and was killed"

    def _read(self, link: Link) -> bool:
        """Take the process's messages until its ``end`` (True) or its death (False)."""
        stop_sent = False
        heard = time.monotonic()
        # Until it streams: an interpreter's start is slow, and so may a device's open be
        # (a native open that holds the interpreter lock silences its reports too).
        self._silence = FIRST_WORD_S
        while True:
            if self._stop.is_set() and not stop_sent:
                stop_sent = link.send(("stop",)) or True
            try:
                message = link.receive(POLL_S)
            except EOFError:
                return False
            now = time.monotonic()
            if message is None:
                if now - heard > self._silence and not stop_sent and not self._hung:
                    log.error(
                        "camera %s: its process has said nothing for %.0f s; killing it",
                        self.name,
                        now - heard,
                    )
                    self._hung = True
                    self._process.kill()
                continue
            heard = self.heard_at = now
            kind = message[0]
            if kind == "result":
                self._take(message[1])
            elif kind == "status":
                self._reported(message[1], final=False)
            elif kind == "reply":
                pending = self._calls.get(message[1])
                if pending is not None:
                    pending.ok, pending.value = message[2], message[3]
                    pending.done.set()
            elif kind == "end":
                self.exit_status = int(message[1])
                if message[2] is not None:
                    self._reported(message[2], final=True)
                if not self.done and self._stop.is_set():
                    # Stopped before its camera's thread had finished (a first frame still
                    # being read): stopped, as the daemon's own cameras are then.
                    self._set("stopped")
                elif not self.done:
                    self._set("failed", self.error or "its process ended early (see its log)")
                    log.error("camera %s: %s", self.name, self.error)
                return True

    def _take(self, result: PairResult) -> None:
        with self._lock:
            self._unacked.append(self._generation)
            self._received += 1
        assert self.deliver is not None, "ProcessRunner.deliver is set before start"
        self.deliver(result)

    def _reported(self, report: CameraReport, final: bool) -> None:
        """Take a report; a final state only from the process's ``end``.

        A camera whose source has ended may still have results on their way
        (its process drains its pipeline before it says ``end``): until then it
        shows its last state before the end, so that the daemon does not take
        the camera for done while results are still to come.
        """
        self._tally = (self._tally[0], report)
        self._attempted = self._attempted or report.attempted
        if report.state == "streaming":
            self._streamed = True
            self._silence = HUNG_AFTER_S
        if final or report.state not in FINAL:
            self._set(report.state, str(report.status.get("error", "")))

    def _set(self, state: str, error: str = "") -> None:
        self._state_error = (state, error)

    def _reap(self, ended: bool) -> int | None:
        proc = self._process
        if proc is None:
            return None
        proc.join(EXIT_WAIT_S if ended else 0.5)
        if proc.is_alive():
            proc.kill()
            proc.join(1.0)
        return proc.exitcode


def _exit_text(code: int | None) -> str:
    if code is None:
        return "still running"
    if code < 0:
        return f"signal {-code}"
    return f"status {code}"


__all__ = ["ProcessRunner"]
