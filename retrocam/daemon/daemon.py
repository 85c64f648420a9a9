"""The acquisition daemon: cameras -> pipeline -> stages -> outputs, until the sources end or a signal.

Each camera has a ``CameraRunner``: its own acquisition thread, which reads
pairs, submits them to the shared pipeline, reopens the device with
exponential backoff when it is lost, and carries out control commands
between reads. A live camera's lane drops its oldest pair when detection
falls behind (and counts it); a recording's lane makes the reader wait, so a
replay is lossless. Cameras are independent: one that fails or reconnects
never stalls the others, and each output runs on its own thread, so a slow
output never stalls detection (see ``outputs/worker.py`` for its policy).

The daemon ends when every camera is in a final state (every finite source
has ended, or the remaining ones failed for good) or when ``request_stop`` is
called (the command line calls it on SIGINT and SIGTERM). At the end of its
sources it drains every output completely; after a stop request it drains
what it can within ``STOP_BUDGET_S`` and abandons (and reports) the rest.

Once per ``daemon.status_period_s`` it builds a status snapshot
(``status()``), hands it to outputs that take status (Zenoh) and, once it has
told systemd READY, pings the systemd watchdog while it is healthy.

With a camera ``mount`` (or any output that takes robot-frame results) the
daemon also runs a ``RobotFuser`` (``robot/multi_camera.py``): every camera's
results, after its stages, go to it, and it sends one pose per marker in the
output frame to the outputs. Every output is handed the frame tree
(``Output.attach_frames``) before it starts; the fuser's counters are the
status's ``robot`` key (None without a fuser).

The daemon is the ``Control`` (``control.py``) that transports serve.

Exit status of ``run``: 0 when every camera ran to its end or until the stop
request; 1 when a camera failed for good or an output failed (a full disk).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import replace
from typing import TYPE_CHECKING, Any, TypeGuard

from .. import systemd
from ..backends.base import Camera
from ..backends.capabilities import EmitterMode
from ..backends.registry import load_backend
from ..config import Config
from ..control import ControlError
from ..detect import MarkerDetector
from ..dictionary import load_dictionary
from ..frame_ids import CameraFrames, default_prefix
from ..frames import FramePair
from ..outputs import Output, build_outputs
from ..outputs.registry import preflight
from ..pipeline import OutputSpec, Pipeline, Policy, lit_ir_gate
from ..result import PairResult
from ..robot.multi_camera import RobotFuser
from ..stages import Stage, build_stages
from . import reporting
from .camera_runner import Backoff, CameraRunner, wait_all
from .statistics import CameraStatistics, RateMeter

if TYPE_CHECKING:
    # Imported when a camera runs in a process of its own: multiprocessing's pipes
    # cost every other start-up about 15 ms.
    from .process_runner import ProcessRunner

log = logging.getLogger(__name__)

__all__ = ["STOP_BUDGET_S", "Daemon"]

#: From a stop request to the end of ``run``: cameras stop, queued pairs and
#: results drain, outputs flush and close. The process must be gone within 2 s
#: of SIGTERM; this leaves the rest for the interpreter's own exit.
STOP_BUDGET_S = 1.5
#: How long a control request waits for the camera's thread to answer: less than a
#: client's default query timeout (2 s), so that the client hears why, not silence.
COMMAND_TIMEOUT_S = 1.5


def in_own_process(run: CameraRunner | ProcessRunner) -> TypeGuard[ProcessRunner]:
    """True for a camera run in a process of its own (``pipeline.camera_processes``)."""
    return not isinstance(run, CameraRunner)


def _with_frame_ids(pair: FramePair, frames: CameraFrames) -> FramePair:
    """``pair`` with its images stamped in the camera's configured frames (``frame_prefix``).

    Backends stamp with the default names (``<camera>_color_optical_frame``);
    a camera with its own prefix has its images, recordings and messages in
    the frames its TF tree names.
    """
    color = replace(pair.color, frame_id=frames.color_optical)
    ir = replace(pair.ir, frame_id=frames.ir_optical)
    return replace(pair, color=color, ir=ir)


class Daemon:
    """Runs a configuration; see the module docstring."""

    def __init__(
        self,
        config: Config,
        outputs: list[Output | OutputSpec] | None = None,
        cameras: dict[str, Camera] | None = None,
    ) -> None:
        self.config = config
        self._given_outputs = list(outputs) if outputs is not None else None
        #: Camera objects the caller built for some of the configured names (``retrocam
        #: replay`` hands over the recording it opened to read its scene); an open one is
        #: not opened again. The caller closes them if the daemon never runs.
        self._given_cameras = dict(cameras or {})
        self._stop = threading.Event()  # tells the cameras to stop (also at the end of sources)
        # Set by request_stop / request_reload, which a signal handler calls: plain flags,
        # because a handler that took a lock (an Event's) could deadlock against the main
        # thread it interrupted while that thread held the same lock. The main loop turns
        # them into events within one tick (50 ms).
        self._stop_flag = False
        self._reload_flag = False
        self._stop_requested = threading.Event()  # someone asked the daemon to stop
        #: Asked on the main loop after ``request_reload``: True stops this daemon so the
        #: caller can start the new configuration; False keeps it running, untouched.
        self.reload_check: Callable[[], bool] | None = None
        self.runners: dict[str, CameraRunner | ProcessRunner] = {}
        #: From a stop request to the end of ``run`` (a camera's process has less).
        self.stop_budget_s = STOP_BUDGET_S
        #: Whether ``run`` ends with a summary line per camera (a camera's process: no).
        self.log_summary = True
        self.pipeline: Pipeline | None = None
        self._rates: dict[str, RateMeter] = {}
        self._started = time.time()
        self.ready = threading.Event()
        self._prepared: tuple[MarkerDetector, MarkerDetector, dict[str, list[Stage]]] | None = None
        self._sources_ended = False
        self._written_seen = 0
        self._written_at = time.monotonic()

    # -- control (the Control protocol) -------------------------------------------------------

    def request_stop(self) -> None:
        """Ask the daemon to finish; safe from a signal handler (it only sets a flag)."""
        self._stop_flag = True

    def request_reload(self) -> None:
        """Ask the daemon to check ``reload_check`` and, when it agrees, to finish.

        Safe from a signal handler (it only sets a flag): the check runs on the
        daemon's main loop. Without a ``reload_check`` the daemon simply finishes.
        """
        self._reload_flag = True

    def _stopping(self) -> bool:
        """True once a stop was requested; turns the flag into the events the threads see."""
        if self._stop_flag and not self._stop_requested.is_set():
            self._stop_requested.set()
            self._stop.set()
        return self._stop_requested.is_set()

    def cameras(self) -> list[str]:
        """The cameras this daemon runs."""
        return list(self.runners)

    def _runner(self, camera: str) -> CameraRunner | ProcessRunner:
        run = self.runners.get(camera)
        if run is None:
            msg = f"no camera {camera!r} (cameras: {', '.join(self.runners) or 'none'})"
            raise ControlError(msg)
        return run

    def get_emitter(self, camera: str, timeout_s: float = COMMAND_TIMEOUT_S) -> dict[str, Any]:
        """The projector state of ``camera`` as the device reports it (asked on its thread)."""
        return {"camera": camera, **self._runner(camera).get_emitter(timeout_s)}

    def set_emitter(
        self,
        camera: str,
        mode: EmitterMode,
        laser_power_mw: float | None = None,
        timeout_s: float = COMMAND_TIMEOUT_S,
    ) -> dict[str, Any]:
        """Switch the projector of ``camera`` on its thread; returns the state the device reports.

        Raises:
            ControlError: no such camera, it is not streaming, has no projector, or did not answer.
            UnsupportedError: the device refuses the request (with the reason).
        """
        state = self._runner(camera).set_emitter(mode, laser_power_mw, timeout_s)
        return {"camera": camera, **state}

    # -- status -------------------------------------------------------------------------------

    def statistics(self, name: str) -> CameraStatistics:
        """The statistics record of camera ``name`` (see ``daemon/statistics.py``)."""
        return reporting.statistics(name, self.runners[name], self.pipeline)

    def camera_status(self, camera: str) -> dict[str, Any]:
        """Health of one camera, from what its thread (or its process) has published."""
        run = self._runner(camera)  # an unknown name raises before it leaves a rate meter
        rates = self._rates.setdefault(camera, RateMeter())
        return reporting.camera_status(camera, run, self.pipeline, rates)

    def status(self) -> dict[str, Any]:
        """The whole daemon's health (what ``retrocam status`` shows)."""
        pipe = self.pipeline
        outputs = {n: vars(s) for n, s in pipe.output_stats().items()} if pipe is not None else {}
        return {
            "time": time.time(),
            "uptime_s": round(time.time() - self._started, 1),
            "config": self.config.origin,
            "cameras": {name: self.camera_status(name) for name in self.runners},
            "outputs": outputs,
            "output_errors": pipe.output_errors if pipe is not None else {},
            "robot": pipe.robot.counters() if pipe is not None and pipe.robot else None,
        }

    def _update_rates(self) -> None:
        for name in self.runners:
            st = self.statistics(name)
            self._rates.setdefault(name, RateMeter()).update(st.pairs_in, st.processed)

    # -- running ------------------------------------------------------------------------------

    def _output_specs(self) -> list[OutputSpec]:
        if self._given_outputs is not None:
            # An output handed over as it is gets the default queue; an ``OutputSpec``
            # brings its own (``retrocam view`` keeps a short one: its results hold images).
            return [o if isinstance(o, OutputSpec) else OutputSpec(o) for o in self._given_outputs]
        configs = self.config.outputs
        made = build_outputs(configs)
        return [
            OutputSpec(o, c.queue.policy or "block", c.queue.size)
            for o, c in zip(made, configs, strict=True)
        ]

    def prepare(self) -> None:
        """Build everything that can fail on a bad configuration, and touch nothing else.

        The marker dictionary and both detectors, every camera object (its
        backend imported, its options checked; no device opened), every
        camera's stages, and the outputs' preflight (libraries, writable files).
        A reload prepares the new configuration this way while the old one
        still runs, and stops the old one only when this succeeds. ``run``
        calls it when it has not been called.

        Raises:
            ConfigError, BackendUnavailableError, UnsupportedError: why the
                configuration could not start.
        """
        if self._prepared is not None:
            return
        cfg = self.config
        dictionary = load_dictionary(cfg.markers.dictionary, cfg.base_dir)
        color = MarkerDetector(
            dictionary, cfg.markers, cfg.detection.color, "color", "detection.color"
        )
        ir = MarkerDetector(dictionary, cfg.markers, cfg.detection.ir, "ir", "detection.ir")
        backoff = Backoff(cfg.daemon.reconnect_initial_s, cfg.daemon.reconnect_max_s)
        runners: dict[str, CameraRunner | ProcessRunner] = {}
        stages: dict[str, list[Stage]] = {}
        for name, cam_cfg in cfg.cameras.items():
            if not cam_cfg.enabled:
                continue
            given = self._given_cameras.get(name)
            camera = given or load_backend(cam_cfg.backend)(name, cam_cfg.options)
            if cfg.pipeline.camera_processes and given is None:
                # A camera handed over open stays in this process: it cannot move.
                from .process_runner import ProcessRunner

                runners[name] = ProcessRunner(cam_cfg, camera, cfg, backoff, self._stop, type(self))
            else:
                runners[name] = CameraRunner(
                    cam_cfg, camera, self._submitter(name), backoff, self._stop
                )
            stages[name] = build_stages(cfg.stages, name)
        if self._given_outputs is None:
            preflight(cfg.outputs)
        self.runners = runners
        self._prepared = (color, ir, stages)

    def run(self) -> int:
        """Run until every source ends or a stop is requested; returns the exit status.

        Raises:
            ConfigError: the markers, detection, stage or output configuration is invalid.
        """
        cfg = self.config
        self.prepare()
        assert self._prepared is not None
        color, ir, stages = self._prepared
        specs = self._output_specs()
        self.pipeline = pipeline = Pipeline(
            color,
            ir,
            specs,
            cfg.fusion,
            cfg.pipeline,
            lit_ir_gate(cfg.detection.lit_ir_frames),
            cfg.detection.search,
        )
        self._attach_robot(pipeline, specs)
        self._tell_cameras_about_color(specs)
        live = [
            n
            for n, r in self.runners.items()
            if isinstance(r, CameraRunner)
            and not r.camera.can_wait
            and n not in self._given_cameras
        ]
        if len(live) > 1:
            log.info(
                "cameras %s share one interpreter lock; on a computer whose cores are busy, "
                "pipeline.camera_processes: true keeps them from holding each other up",
                ", ".join(live),
            )
        notifier = systemd.Notifier.from_environment()
        try:
            for name, run in self.runners.items():
                policy = self._policy(run)
                if in_own_process(run):
                    pipeline.add_remote_camera(name, policy, run.delivered)
                    run.deliver = self._deliverer(name)
                else:
                    pipeline.add_camera(
                        name, policy, stages=stages[name], recording=run.camera.can_wait
                    )
                if pipeline.robot is not None and run.camera.can_wait:
                    # A recording read as fast as it goes: the fuser waits for it by its
                    # results, not the wall clock (a live camera with queue: block is not one).
                    pipeline.robot.expect(name)
            for spec in specs:
                spec.output.serve(self)
            pipeline.start()
            for run in self.runners.values():
                run.start()
            self._supervise(notifier)
        finally:
            notifier.notify("STOPPING=1")
            self._shutdown()
        failed = [n for n, r in self.runners.items() if r.state == "failed"]
        for name, run in self.runners.items():
            # A process that failed a pair or an output has logged why; it counts here
            # (and pairs that failed in any of its processes, as in one process).
            bad_exit = in_own_process(run) and run.exit_status not in (None, 0)
            if name not in failed and (
                bad_exit or (in_own_process(run) and run.statistics().failed)
            ):
                failed.append(name)
        for name, count in pipeline.output_errors.items():
            log.error("output %s: %d writes failed", name, count)
        broken = []  # cameras whose pairs could not be processed: a bug, or a detector setting
        for name, run in self.runners.items():
            if in_own_process(run):
                continue  # its process said so, and its exit status is counted above
            c = pipeline.counters(name)
            if c.failed:
                broken.append(name)
                log.error(
                    "camera %s: processing failed on %d of %d pairs (last: %s)",
                    name,
                    c.failed,
                    c.failed + c.processed,
                    c.last_error,
                )
        return 1 if failed or broken or pipeline.output_errors else 0

    def _attach_robot(self, pipeline: Pipeline, specs: list[OutputSpec]) -> None:
        """Hand every output the frame tree; run a fuser when an output wants robot results."""
        cfg = self.config
        tree = cfg.frame_tree()  # the enabled cameras: those that run
        for spec in specs:
            spec.output.attach_frames(tree)
        takers = [w for w in pipeline.outputs if w.output.robot_wanted()]
        if cfg.robot.enabled and takers:
            pipeline.attach_robot(RobotFuser(tree, cfg.robot, takers, cfg.markers.size_for))

    def _tell_cameras_about_color(self, specs: list[OutputSpec]) -> None:
        """Tell every camera whether an output takes colour images (``Output.takes_color``).

        A replay with ``color_decode: auto`` then decodes colour JPEGs straight to grey
        when none does (2.9 ms of CPU for a 1280x720 JPEG instead of 7.4). A reload
        builds new cameras for the new outputs, so this holds across reloads too.
        """
        wanted = any(spec.output.takes_color for spec in specs)
        for run in self.runners.values():
            run.camera.color_wanted = wanted
            if in_own_process(run):
                run.images = wanted  # without, results cross without their pixels
        if not wanted:
            log.debug("no output takes colour images: replayed colour may be decoded to grey")

    @staticmethod
    def _policy(run: CameraRunner | ProcessRunner) -> Policy:
        queue = run.config.queue
        if queue != "auto":
            return queue
        return "block" if run.camera.can_wait else "drop_oldest"

    def _submitter(self, name: str) -> Any:
        frames = self.config.cameras[name].frames
        renamed = frames.prefix != default_prefix(name)

        def submit(pair: FramePair, stop: threading.Event) -> bool:
            assert self.pipeline is not None
            if renamed:
                pair = _with_frame_ids(pair, frames)
            return self.pipeline.submit(name, pair, stop)

        return submit

    def _deliverer(self, name: str) -> Callable[[PairResult], None]:
        """What a camera's process's results are handed to (its pipeline delivery)."""

        def deliver(result: PairResult) -> None:
            assert self.pipeline is not None
            self.pipeline.deliver(name, result)

        return deliver

    def _supervise(self, notifier: systemd.Notifier) -> None:
        assert self.pipeline is not None
        period = self.config.daemon.status_period_s
        next_status = time.monotonic() + period
        closed: set[str] = set()
        while not self._stopping() and not self._stop.is_set():
            if self._reload_flag:
                self._reload_flag = False
                if self.reload_check is None or self.reload_check():
                    self.request_stop()
                    self._stopping()
                    return
            for name, run in self.runners.items():
                if run.done and name not in closed:
                    self.pipeline.close_camera(name)
                    closed.add(name)
            if not self.ready.is_set() and all(r.attempted for r in self.runners.values()):
                self.ready.set()
                notifier.notify("READY=1", f"STATUS={self._summary()}")
            if len(closed) == len(self.runners) and self.pipeline.finished():
                self._sources_ended = True
                return
            now = time.monotonic()
            if now >= next_status:
                next_status = now + period
                self._update_rates()
                self.pipeline.publish_status(self.status())
                if self.ready.is_set() and self._healthy():
                    notifier.notify("WATCHDOG=1", f"STATUS={self._summary()}")
                elif self.ready.is_set():
                    notifier.notify(f"STATUS={self._summary()}")  # no ping: say why
            # Never a watchdog ping before READY: systemd would count the start as done.
            notifier.keepalive_if_due(self.ready.is_set() and self._healthy())
            self._stop.wait(0.05)

    def _healthy(self) -> bool:
        """True while the daemon makes progress, as the systemd watchdog should be told.

        That is: the detection workers run, and results reach outputs. Cameras
        that wait for frames (reconnecting, or a device that sends nothing) are
        honest waiting, not a fault. But when results wait in the outputs'
        queues and no output has written anything for ``daemon.stall_after_s``, every output
        is stuck (a pipe nobody reads): the daemon delivers nothing, and the
        watchdog is no longer pinged, so systemd restarts it.
        """
        return self.pipeline is not None and self.pipeline.workers_alive() and not self._stalled()

    def _stalled(self) -> bool:
        assert self.pipeline is not None
        stats = self.pipeline.output_stats().values()
        written = sum(s.written for s in stats)
        now = time.monotonic()
        if written != self._written_seen or not any(s.queued for s in stats):
            self._written_seen, self._written_at = written, now
            return False
        return now - self._written_at >= self.config.daemon.stall_after_s

    def _summary(self) -> str:
        states: dict[str, int] = {}
        for r in self.runners.values():
            states[r.state] = states.get(r.state, 0) + 1
        text = ", ".join(f"{n} {s}" for s, n in sorted(states.items()))
        if self.pipeline is not None and self._stalled():
            text += f"; stalled: no output has written for {self.config.daemon.stall_after_s:g} s"
        return text

    def _shutdown(self) -> None:
        """Stop cameras, drain, close outputs.

        When the sources ended by themselves, everything they gave reaches the
        outputs however long that takes, until a stop request comes; from a stop
        request on, the rest must fit into ``STOP_BUDGET_S``.
        """
        self._stop.set()  # acquisition threads still reading stop now; ended ones are gone already
        pipe = self.pipeline
        if pipe is not None and self._sources_ended:
            while not pipe.drain_outputs(0.1) and not self._stopping():
                pass
        deadline = time.monotonic() + self.stop_budget_s

        def left(share: float = 1.0) -> float:
            return max(0.0, (deadline - time.monotonic()) * share)

        # A camera's process drains its own pipeline first (camera_process.CHILD_STOP_BUDGET_S).
        processes = any(in_own_process(r) for r in self.runners.values())
        wait_all(list(self.runners.values()), left(0.65 if processes else 0.3))
        if pipe is not None:
            for name in self.runners:
                pipe.close_camera(name)
            pipe.join(left(0.4))
            pipe.shutdown(left())
        self._log_summary()

    def _log_summary(self) -> None:
        if self.pipeline is not None and self.log_summary:
            reporting.log_summary(self.runners, self.pipeline)
