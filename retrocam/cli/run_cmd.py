"""``retrocam run``: the daemon in the foreground (also what the systemd unit starts)."""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
from dataclasses import replace
from types import FrameType
from typing import Any

from ..config import Config, default_config, load_config
from ..daemon import Daemon
from ..detect import MarkerDetector
from ..dictionary import load_dictionary
from ..errors import ConfigError, RetrocamError
from ..stages import build_stages

log = logging.getLogger(__name__)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run",
        help="run the daemon (default: fake cameras replaying fakes/)",
        description="Run the acquisition daemon in the foreground until its sources end or "
        "SIGINT/SIGTERM. SIGHUP reloads the configuration file. Without -c it runs the "
        "embedded default: two fake cameras replaying fakes/.",
    )
    p.add_argument("-c", "--config", help="configuration file (YAML)")
    p.add_argument(
        "--check",
        action="store_true",
        help="check the configuration (without -c: the embedded default) and exit: one line, "
        "status 0 when valid, 2 with the first problem; opens no camera, needs no vendor SDK",
    )
    p.set_defaults(func=run)


class Signals:
    """SIGINT and SIGTERM ask the running daemon to stop; SIGHUP (when asked for) to reload.

    Installed once for the whole ``run``, across reloads, so no signal falls
    between two daemons. Every signal is recorded in order of arrival, and a
    stop always wins: a SIGTERM that comes right after a SIGHUP ends the
    process instead of being swallowed by the reload.
    """

    def __init__(self, reload_on_hup: bool = False, final: bool = False) -> None:
        self.final = final
        self.stop = False
        self.reload = False
        self.daemon: Daemon | None = None
        self._signals = [signal.SIGINT, signal.SIGTERM] + ([signal.SIGHUP] if reload_on_hup else [])
        self._previous: dict[int, Any] = {}

    def _on(self, signum: int, frame: FrameType | None) -> None:
        if signum == signal.SIGHUP:
            self.reload = True
            if self.daemon is not None:
                self.daemon.request_reload()
        else:
            self.stop = True
            if self.daemon is not None:
                self.daemon.request_stop()

    def __enter__(self) -> Signals:
        self._previous = {s: signal.signal(s, self._on) for s in self._signals}
        return self

    def __exit__(self, *exc: object) -> None:
        for s, handler in self._previous.items():
            # ``final``: the process is about to end, and a signal that comes now changes
            # nothing; it is ignored rather than handed back to the default action
            # (SIGHUP's would kill the process and turn exit 0 into -1).
            signal.signal(s, signal.SIG_IGN if self.final else handler)

    def run(self, daemon: Daemon) -> int:
        """Run ``daemon`` until it ends or a signal asks it to."""
        self.daemon = daemon
        if self.stop:
            daemon.request_stop()  # the signal came before this daemon existed
        elif self.reload:
            daemon.request_reload()
        try:
            return daemon.run()
        finally:
            self.daemon = None


def run_daemon(daemon: Daemon) -> int:
    """Run ``daemon`` with SIGINT and SIGTERM asking it to stop."""
    with Signals() as signals:
        return signals.run(daemon)


def _load(path: str | None) -> Config:
    return load_config(path) if path else default_config()


def check(config: Config) -> str:
    """What the daemon checks before it opens a camera; returns the one-line summary.

    ``load_config`` has validated every section (camera options through the
    backends' SDK-free options classes); this also builds the marker dictionary
    and the detector parameters and the stages as ``Daemon.run`` does, and the
    robot's frame tree (mounts connected to the output frame, frames that do not
    collide). No camera is opened and no output is created.

    Raises:
        ConfigError: the dictionary or the detection parameters are invalid.
    """
    try:
        dictionary = load_dictionary(config.markers.dictionary, config.base_dir)
    except ConfigError as exc:
        raise ConfigError(f"markers.dictionary: {exc}") from None
    MarkerDetector(dictionary, config.markers, config.detection.color, "color", "detection.color")
    MarkerDetector(dictionary, config.markers, config.detection.ir, "ir", "detection.ir")
    build_stages(config.stages, "check")  # stages are cheap to build and hold no resources
    for out in config.outputs:
        # A zenoh output's ROS 2 domain may come from ROS_DOMAIN_ID, which only the
        # environment the daemon runs in can say: checked here as the run checks it.
        if out.kind == "zenoh" and getattr(out.options, "ros2", "none") == "rmw_zenoh":
            from ..ros2.domain import resolve_domain_id

            resolve_domain_id(out.options.domain_id)
    cameras = [
        name if cam.enabled else f"{name} (disabled)" for name, cam in config.cameras.items()
    ]
    outputs = [out.kind for out in config.outputs]
    noun = "camera" if len(cameras) == 1 else "cameras"
    tree = config.frame_tree()
    mounted = [n for n in tree.cameras if tree.mounted(n)]
    robot = (
        f"; robot frame: {tree.output_frame} ({len(mounted)} mounted)"
        if tree.output_frame is not None and config.robot.enabled
        else ""
    )
    return (
        f"{config.origin}: ok ({len(cameras)} {noun}: {', '.join(cameras)}; "
        f"outputs: {', '.join(outputs) or 'none'}{robot})"
    )


def end_now_if_threads_linger(status: int) -> None:
    """End the process at once when threads abandoned at the stop are still busy.

    A camera stuck in a driver call or an output stuck in a write is abandoned at
    the stop budget. Its thread is a daemon thread, which Python's exit does not
    wait for, but the interpreter's teardown runs under it, and a thread still
    inside OpenCV or a vendor SDK then aborts the process ("terminate called
    ...", exit -6) instead of the status decided. So the process ends here, with
    that status; standard error is flushed, standard output is not (its reader
    may be what is stuck, and what the stdout output wrote was flushed already).
    """
    busy = [
        t.name
        for t in threading.enumerate()
        if t is not threading.main_thread() and t.is_alive() and t.name.startswith("retrocam-")
    ]
    if not busy:
        return
    log.warning("ending with %d threads still busy: %s", len(busy), ", ".join(sorted(busy)))
    logging.shutdown()
    sys.stderr.flush()
    os._exit(status)


def continued(config: Config) -> Config:
    """``config`` as a reload starts it: its ``jsonl`` files appended to, not replaced.

    ``append: false`` replaces a file when the daemon starts; a reload is the same run
    going on, and replacing would throw away every pose written before the SIGHUP
    (``systemctl reload``). A file the running configuration did not write is created
    all the same."""
    return replace(
        config,
        outputs=tuple(
            replace(o, options=replace(o.options, append=True)) if o.kind == "jsonl" else o
            for o in config.outputs
        ),
    )


def run(args: argparse.Namespace) -> int:
    """Run; on SIGHUP check the file again and, when it can start, switch to it.

    A reload first prepares the new configuration completely while the running
    one goes on (``Daemon.prepare``: detectors, cameras' backends and options,
    stages, the outputs' files and libraries). Only then does it stop the
    running cameras and start the new configuration, with nothing carried over
    (a camera's backend or device may have changed). A file that does not
    validate or could not start is logged, and the running configuration goes
    on untouched; if the new one still fails as it starts, the previous one is
    started again. A SIGINT or SIGTERM at any moment, also during a reload,
    ends the process.
    """
    if args.check:
        print(check(_load(args.config)))
        return 0
    with Signals(reload_on_hup=True, final=True) as signals:
        config = _load(args.config)
        daemon = Daemon(config)
        previous: Config | None = None  # what runs again if a reloaded configuration fails
        while True:
            ready: list[Daemon] = []

            def check_reload(ready: list[Daemon] = ready) -> bool:
                signals.reload = False
                try:
                    new = Daemon(continued(_load(args.config)))
                    new.prepare()
                except RetrocamError as exc:
                    log.error("reload: %s; the running configuration goes on", exc)
                    return False
                ready.append(new)
                return True

            daemon.reload_check = check_reload
            try:
                status = signals.run(daemon)
            except RetrocamError as exc:
                if previous is None:
                    raise
                log.error("reload: %s; starting the previous configuration again", exc)
                daemon, previous = Daemon(continued(previous)), None
                continue
            if signals.stop or not ready:
                end_now_if_threads_linger(status)
                return status
            previous, daemon = daemon.config, ready[-1]
            log.info("reloaded %s", daemon.config.origin)
