"""One camera in a process of its own: acquisition, detection, fusion and its stages.

With ``pipeline.camera_processes: true`` the daemon starts this for every
camera (``process_runner.py`` is the daemon's side). The process runs a
``Daemon`` of its own over a configuration holding just that camera, whose
one output, ``ForwardOutput``, sends every result (after the camera's stages)
and the camera's status back up the pipe. The daemon fans the results out to
its outputs and its robot-frame fuser, which stay in the daemon's process.

Why: in one process, two cameras' Python (planning, poses, fusion, the
tracker) share one interpreter lock, and at 30 fps each on two cores they
wait for it long enough to drop pairs. In processes of their own they do not
wait for each other. A camera whose SDK crashes its process takes only that
camera down, and the daemon starts it again (``process_runner.py``).

The process ignores SIGINT and SIGTERM: a Ctrl-C in a terminal reaches the
whole process group, and it is the daemon that decides the order of the stop
(it sends ``stop``). A daemon that is gone closes the pipe, which stops the
process too.
"""

from __future__ import annotations

import logging
import os
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import replace
from multiprocessing.connection import Connection
from typing import Any

from ..config import Config
from ..control import Control, ControlError
from ..outputs.base import Output
from ..pipeline import OutputSpec
from ..result import PairResult
from .process_wire import WINDOW, CameraReport, Link

log = logging.getLogger(__name__)

#: The process's own stop budget: its daemon's drain must leave the parent's
#: outputs time to write what arrives (the daemon's whole budget is 1.5 s).
CHILD_STOP_BUDGET_S = 0.8
#: How often the process looks at its camera's state, to report a change at once.
WATCH_PERIOD_S = 0.05
#: How often it reports its camera's counters whatever happens: what the daemon's
#: status and statistics show of this camera is at most this old.
REPORT_PERIOD_S = 0.25


class ForwardOutput(Output):
    """Sends results and status up the pipe; the camera process's only output."""

    name = "forward"
    takes_color = False

    def __init__(self, link: Link, camera: str, images: bool) -> None:
        self.link = link
        self.camera = camera
        self.images = images
        self.control: Control | None = None
        self._credits = threading.Semaphore(WINDOW)
        self._closing = threading.Event()
        #: Results not sent: the daemon stopped taking them (a stop) or was gone.
        self.lost = 0

    def serve(self, control: Control) -> None:
        self.control = control

    def acknowledged(self) -> None:
        """The daemon has handed one result on: one more may be sent."""
        self._credits.release()

    def write(self, result: PairResult) -> None:
        while not self._credits.acquire(timeout=0.05):
            if self._closing.is_set() or self.link.broken:
                self.lost += 1  # the daemon is gone, or its stop budget ran out
                return
        try:
            sent = self.link.send(("result", result), self.images)
        except Exception:
            # It did not pickle (a stage's annotation that cannot cross): the credit
            # comes back, and the output's worker logs and counts the failed write.
            self._credits.release()
            raise
        if not sent:
            self.lost += 1

    def write_status(self, snapshot: dict[str, Any]) -> None:
        """Status goes up by the watcher (``_watch``), more often than snapshots are made."""

    def close(self) -> None:
        self._closing.set()


class ForwardOutputWithImages(ForwardOutput):
    """``ForwardOutput`` for a daemon with an output that shows or records images."""

    takes_color = True


def report(daemon: Any, camera: str) -> CameraReport:
    """What this process tells the daemon about its camera, from its own daemon's view.

    The results its forward output's queue discarded (a live camera's, when the daemon
    acknowledged too slowly) count among the camera's ``dropped``: in the daemon they
    are pairs that never arrived, and not lost with a process that dies.
    """
    run = daemon.runners[camera]
    statistics = daemon.statistics(camera)
    pipe = daemon.pipeline
    forward = pipe.output_stats().get(ForwardOutput.name) if pipe is not None else None
    if forward is not None and forward.dropped:
        statistics = replace(statistics, dropped=statistics.dropped + forward.dropped)
    return CameraReport(daemon.camera_status(camera), statistics, run.state, run.attempted)


def child_config(config: Config, camera: str) -> Config:
    """``config`` cut down to ``camera``: its stages, no outputs of its own, no processes."""
    return replace(
        config,
        cameras={camera: config.cameras[camera]},
        outputs=(),
        pipeline=replace(config.pipeline, camera_processes=False),
    )


def main(
    conn: Connection,
    daemon_class: Callable[..., Any],
    config: Config,
    camera: str,
    images: bool,
    log_level: int,
) -> None:
    """The camera process's entry point (``multiprocessing`` spawns it).

    ``daemon_class`` is the daemon's own class (``Daemon``, handed over by
    reference): the process runs one, and this module need not import the
    module that starts it.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    # Started with them blocked (process_runner.py); ignored now, a pending one is dropped.
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
    # Only the daemon talks to systemd (READY, the watchdog): with NotifyAccess=main it
    # would refuse this process's messages, and they would say nothing about the whole.
    for var in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID"):
        os.environ.pop(var, None)
    from ..cli.main import setup_logging

    setup_logging(logging.getLevelName(log_level))
    link = Link(conn)
    cls = ForwardOutputWithImages if images else ForwardOutput
    forward = cls(link, camera, images)
    daemon = daemon_class(
        child_config(config, camera), outputs=[OutputSpec(forward, "block", WINDOW)]
    )
    daemon.stop_budget_s = CHILD_STOP_BUDGET_S
    daemon.log_summary = False  # the daemon logs it, counting every process the camera had
    reader = threading.Thread(
        target=_serve, args=(link, daemon, forward), name="retrocam-link", daemon=True
    )
    reader.start()
    watcher = threading.Thread(
        target=_watch, args=(link, daemon, camera), name="retrocam-watch", daemon=True
    )
    watcher.start()
    status = 1
    try:
        status = daemon.run()
    except Exception as exc:  # a configuration the daemon's checks let through
        log.error("camera %s: %s", camera, exc)
    finally:
        if forward.lost:
            log.warning("camera %s: %d results not sent to the daemon", camera, forward.lost)
        last = report(daemon, camera) if camera in daemon.runners else None
        link.send(("end", status, last))
        link.close()
        logging.shutdown()
        # Out without the interpreter's finalisation: it would end the daemon threads
        # still parked in native code (the pipe's reader, OpenCV's, an SDK's) by
        # unwinding them, which native code may answer with an abort.
        os._exit(status)


def _serve(link: Link, daemon: Any, forward: ForwardOutput) -> None:
    """The daemon's messages: acknowledgements, control calls, stop; EOF stops too."""
    while True:
        try:
            message = link.receive(0.5)
        except (EOFError, OSError):
            break
        if message is None:
            continue
        kind = message[0]
        if kind == "ack":
            forward.acknowledged()
        elif kind == "call":
            threading.Thread(target=_call, args=(link, daemon, *message[1:]), daemon=True).start()
        elif kind == "stop":
            daemon.request_stop()
    daemon.request_stop()  # the daemon is gone


def _call(
    link: Link, daemon: Any, call_id: int, method: str, args: tuple[Any, ...], timeout_s: float
) -> None:
    """Run a control call on this process's daemon and send its answer (or its error)."""
    try:
        value = getattr(daemon, method)(*args, timeout_s=timeout_s)
    except Exception as exc:
        try:
            link.send(("reply", call_id, False, exc))
        except Exception:  # an exception that does not pickle: its message does
            link.send(("reply", call_id, False, ControlError(f"{type(exc).__name__}: {exc}")))
    else:
        try:
            link.send(("reply", call_id, True, value))
        except Exception as exc:
            link.send(("reply", call_id, False, ControlError(f"{type(exc).__name__}: {exc}")))


def _watch(link: Link, daemon: Any, camera: str) -> None:
    """Report the camera at once when its state changes, and every ``REPORT_PERIOD_S``."""
    last: tuple[str, bool] | None = None
    sent = 0.0
    tick = threading.Event()
    failures = 0
    while not link.broken:
        run = daemon.runners.get(camera)
        now = time.monotonic()
        if run is not None:
            state = (run.state, run.attempted)
            if state != last or now - sent >= REPORT_PERIOD_S:
                last, sent = state, now
                try:
                    link.send(("status", report(daemon, camera)))
                except Exception:
                    # One bad report must not silence the process (the daemon would
                    # take it for hung): logged once, then tried again at the next tick.
                    failures += 1
                    if failures == 1:
                        log.exception("camera %s: reporting its status failed", camera)
        tick.wait(WATCH_PERIOD_S)


__all__ = ["CameraReport", "ForwardOutput", "child_config", "main"]
