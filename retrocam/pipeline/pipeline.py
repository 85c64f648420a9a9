"""Frame pairs in, results at the outputs: lanes, detection workers, delivery per camera.

::

    camera threads ──put──► LaneQueues (one bounded lane per camera)
                                  │ get (oldest head first)
                                  ▼
                 N worker threads: PairProcessor.process(pair)
                     colour detection ║ IR detection  (concurrently)
                                  │ fuse
                                  ▼
        one CameraDelivery thread per camera: sequence order → stages → fan-out
                                  │
                                  ▼
             one OutputWorker thread per output, each behind its own bounded queue

With ``attach_robot`` every delivery also hands its results to a robot-frame
fuser (``robot/multi_camera.py``), which has a thread of its own and sends
robot results to the same output queues.

Cameras call ``submit``; ``close_camera`` says one has no more pairs. The
pipeline is ``finished`` when every camera is closed and every pair taken has
been handed to every output's queue. ``shutdown`` then drains the outputs.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from ..detect import MarkerDetector
from ..frames import FramePair
from ..fuse import FusionConfig
from ..outputs.base import Output, QueuePolicy
from ..outputs.worker import OutputStats, OutputWorker, close_all
from ..result import PairResult
from ..schema import check, in_range
from ..search.options import SearchConfig
from ..stages.base import Stage
from ..stats import Percentiles
from . import opencv_threads
from .delivery import CameraDelivery
from .lanes import LaneQueues, LaneStats, Policy
from .processor import IrGate, PairProcessor

if TYPE_CHECKING:
    from ..robot.multi_camera import RobotFuser

log = logging.getLogger(__name__)

#: Upper bounds that keep a typo from starting thousands of threads or holding
#: minutes of frames (each worker is a thread; a queued D435 pair is about 3 MB).
MAX_WORKERS = 64
MAX_QUEUE = 1024


@dataclass(frozen=True)
class PipelineConfig:
    """Worker and queue sizes, and OpenCV's own thread pool."""

    workers: int = field(
        default=2,
        metadata={**check(in_range(1, MAX_WORKERS)), "doc": "pairs processed at once"},
    )
    queue_size: int = field(
        default=4,
        metadata={**check(in_range(1, MAX_QUEUE)), "doc": "pairs queued per camera"},
    )
    opencv_threads: int | None = field(
        default=1,
        metadata={
            **check(in_range(1, MAX_WORKERS)),
            "doc": "OpenCV's thread pool in this process (1: OpenCV works on the calling "
            "thread, the pipeline's workers give the parallelism); null keeps OpenCV's default",
        },
    )
    camera_processes: bool = field(
        default=False,
        metadata={
            "doc": "run each camera, its detection, fusion and stages in a process of its "
            "own (workers and queue_size then apply per camera); the outputs and the "
            "robot-frame fuser stay in the daemon's. For two or more cameras at full rate "
            "on few cores: see docs/performance-and-accuracy.md"
        },
    )


@dataclass
class ProcessingCounters:
    """What the detection workers did with one camera's pairs, since the pipeline started."""

    processed: int = 0
    markers: int = 0
    failed: int = 0
    detect_color_ms: Percentiles = field(default_factory=Percentiles)
    detect_ir_ms: Percentiles = field(default_factory=Percentiles)
    process_ms: Percentiles = field(default_factory=Percentiles)
    latency_ms: Percentiles = field(default_factory=Percentiles)
    last_error: str = ""


@dataclass(frozen=True)
class OutputSpec:
    """An output and its queue, as the pipeline runs it."""

    output: Output
    policy: QueuePolicy = "block"
    size: int = 64


class Pipeline:
    """Runs a ``PairProcessor`` over pairs from any number of cameras; see the module docstring."""

    def __init__(
        self,
        color: MarkerDetector,
        ir: MarkerDetector,
        outputs: Sequence[Output | OutputSpec],
        fusion: FusionConfig | None = None,
        config: PipelineConfig | None = None,
        ir_gate: IrGate | None = None,
        search: SearchConfig | None = None,
    ) -> None:
        self.config = config or PipelineConfig()
        self._pool = ThreadPoolExecutor(self.config.workers, thread_name_prefix="retrocam-color")
        self.processor = PairProcessor(color, ir, fusion, self._pool, search)
        self._lanes: LaneQueues[FramePair] = LaneQueues()
        specs = [o if isinstance(o, OutputSpec) else OutputSpec(o) for o in outputs]
        self.outputs = [OutputWorker(s.output, s.policy, s.size) for s in specs]
        seen: dict[str, int] = {}
        for w in self.outputs:  # names key the status: two outputs of one kind get #2, #3
            n = seen[w.name] = seen.get(w.name, 0) + 1
            if n > 1:
                w.name = f"{w.name}#{n}"
        self._ir_gate = ir_gate
        self._counters: dict[str, ProcessingCounters] = {}
        self._deliveries: dict[str, CameraDelivery] = {}
        self._workers: list[threading.Thread] = []
        self._halt = threading.Event()
        self._started = False
        #: The robot-frame fuser every delivery hands its results to (``attach_robot``).
        self.robot: RobotFuser | None = None
        # Per camera, pairs handed on by its delivery (or failed), to tell the fuser when
        # a closed camera has nothing more to come.
        self._handed: dict[str, int] = {}
        self._handed_lock = threading.Lock()
        self._closed_cameras: set[str] = set()
        self._finished_cameras: set[str] = set()
        # Cameras detected in processes of their own (``add_remote_camera``): results
        # received from each, and what to call once one has been handed on.
        self._received: dict[str, int] = {}
        self._remote_done: dict[str, Callable[[], None]] = {}
        #: Pairs per camera that were taken in or queued but never reached the outputs, set
        #: by ``shutdown`` (a stop request cuts the drain short).
        self.abandoned: dict[str, int] = {}

    def attach_robot(self, robot: RobotFuser) -> None:
        """Hand every camera's results (after its stages) to ``robot`` too; call before ``start``."""
        self.robot = robot
        for d in self._deliveries.values():
            d.robot = robot

    def add_camera(
        self,
        name: str,
        policy: Policy,
        queue_size: int | None = None,
        stages: Sequence[Stage] = (),
        recording: bool | None = None,
    ) -> None:
        """Give camera ``name`` a lane with ``policy`` (``drop_oldest`` for live sources).

        ``recording`` says the camera replays a recording (the daemon passes its
        backend's ``can_wait``; None: a ``block`` lane is taken for one). A recording
        searched in regions of interest is detected one pair at a time, in order, so
        that its replay gives the same results every time (lanes.py); a live camera
        keeps every worker, whatever its queue policy.
        """
        size = queue_size or self.config.queue_size
        # Pairs in flight: being detected by any worker, or done and waiting for delivery.
        in_order = policy == "block" and recording is not False
        serial = in_order and self.processor.search is not None
        self._lanes.add_lane(
            name, size, policy, max_in_flight=self.config.workers + size, serial=serial
        )
        self._counters[name] = ProcessingCounters()
        self._deliveries[name] = CameraDelivery(
            name,
            stages,
            self.outputs,
            policy == "block",
            lambda: self._delivered(name),
            self.robot,
        )
        self._handed[name] = 0

    def add_remote_camera(self, name: str, policy: Policy, delivered: Callable[[], None]) -> None:
        """A camera detected, fused and staged elsewhere (``daemon/camera_process.py``).

        Its results arrive by ``deliver``, in order; they go to the outputs and
        the robot-frame fuser as a local camera's do, and ``delivered`` is
        called once each has been handed on. ``policy`` ``block`` (a recording)
        makes the outputs wait for room as they do for a local recording.
        """
        self._counters[name] = ProcessingCounters()
        self._received[name] = 0
        self._remote_done[name] = delivered
        self._deliveries[name] = CameraDelivery(
            name,
            (),
            self.outputs,
            policy == "block",
            lambda: self._delivered(name),
            self.robot,
            timed=False,  # its process timed its stages and decoding
        )
        self._handed[name] = 0

    def deliver(self, camera: str, result: PairResult) -> None:
        """A result of remote camera ``camera``, the next in its order."""
        with self._handed_lock:
            ordinal = self._received[camera]
            self._received[camera] = ordinal + 1
        self._deliveries[camera].complete(ordinal, result)

    def start(self) -> None:
        """Start the output, delivery and worker threads.

        With ``opencv_threads`` set (1 by default), OpenCV's thread count is set
        first, and ``shutdown`` gives the previous count back (the setting is
        process-wide: ``opencv_threads.py``); ``null`` leaves it alone. One
        thread is the default because OpenCV's pool only adds CPU here: a crop
        of ``search.mode: roi`` is too small to split, so the pool's threads wake
        and wait for nothing, and the pipeline's workers already run pairs (and
        a pair's two streams) side by side. Two cameras at 30 fps through the daemon on 2 cores
        (``bench/daemon_realtime.py --search roi``) cost 25.5 ms of CPU per pair
        on one thread against 28.3 ms with OpenCV's pool (1.49 against 1.66
        cores); see docs/performance-and-accuracy.md.
        """
        if self.config.opencv_threads is not None:
            opencv_threads.claim(self, self.config.opencv_threads)
        for out in self.outputs:
            out.start()
        if self.robot is not None:
            self.robot.start()
        for d in self._deliveries.values():
            d.start()
        # Remote cameras bring their results detected: workers only for local ones.
        local = len(self._deliveries) > len(self._received)
        for i in range(self.config.workers if local else 0):
            t = threading.Thread(target=self._work, name=f"retrocam-worker-{i}", daemon=True)
            t.start()
            self._workers.append(t)
        self._started = True

    def submit(self, camera: str, pair: FramePair, stop: threading.Event | None = None) -> bool:
        """Queue a pair from ``camera`` (see ``LaneQueues.put`` for what a full lane does)."""
        return self._lanes.put(camera, pair, stop)

    def close_camera(self, camera: str) -> None:
        """``camera`` will submit (or, remote, deliver) nothing more."""
        if camera not in self._received:
            self._lanes.close(camera)
        with self._handed_lock:
            self._closed_cameras.add(camera)
        self._maybe_finished(camera)

    def _delivered(self, camera: str) -> None:
        """A pair of ``camera`` was handed on (or failed): its lane's ``done``."""
        remote = self._remote_done.get(camera)
        if remote is None:
            self._lanes.done(camera)
        with self._handed_lock:
            self._handed[camera] += 1
        if remote is not None:
            remote()
        self._maybe_finished(camera)

    def _taken_in(self, camera: str) -> int:
        """Pairs of ``camera`` that are to reach the outputs: taken into its lane and not
        dropped, or (remote) received."""
        if camera in self._received:
            return self._received[camera]
        lane = self._lanes.stats(camera)
        return lane.put - lane.dropped

    def _all_handed(self) -> bool:
        """Every camera closed, and every pair taken (or result received) handed on."""
        return self._lanes.finished() and self._remote_finished()

    def _remote_finished(self) -> bool:
        """Every remote camera closed, and all it sent handed on."""
        with self._handed_lock:
            return all(
                name in self._closed_cameras and self._handed[name] >= n
                for name, n in self._received.items()
            )

    def _maybe_finished(self, camera: str) -> None:
        """Tell the fuser once a closed camera's every pair has been handed on: a recording's
        instants stop waiting for it (``RobotFuser.finish``)."""
        if self.robot is None:
            return
        taken = self._taken_in(camera)
        with self._handed_lock:
            if camera not in self._closed_cameras or camera in self._finished_cameras:
                return
            if self._handed[camera] < taken:
                return
            self._finished_cameras.add(camera)
        self.robot.finish(camera)

    def publish_status(self, snapshot: dict[str, Any]) -> None:
        """Hand a status snapshot to every output that takes status (never waits)."""
        for out in self.outputs:
            out.put_status(snapshot)

    def workers_alive(self) -> bool:
        """True while every worker thread runs (they end only once every lane is finished);
        True without workers when every camera is remote (none are needed then)."""
        if not self._workers:
            return self._started and len(self._deliveries) == len(self._received)
        return all(t.is_alive() for t in self._workers)

    def finished(self) -> bool:
        """True when every camera is closed and every pair taken has reached the outputs' queues.

        With a robot-frame fuser, also its robot results: once every lane is
        finished nothing more can come, so the fuser is closed (it publishes
        what waits without waiting longer) and must have ended.
        """
        if not self._all_handed():
            return False
        if self.robot is None:
            return True
        self.robot.close()
        return self.robot.idle() and self.robot.join(0)

    def queue_stats(self, camera: str) -> LaneStats:
        """Lane counters of ``camera``."""
        return self._lanes.stats(camera)

    def counters(self, camera: str) -> ProcessingCounters:
        """Processing counters of ``camera`` (live object; read-only use)."""
        return self._counters[camera]

    def stage_counters(self, camera: str) -> dict[str, dict[str, int]]:
        """Each stage's counters for ``camera``, plus ``errors`` when a stage raised."""
        d = self._deliveries[camera]
        out = {s.name: dict(s.counters()) for s in d.stages}
        for name, n in d.stage_errors.items():
            out.setdefault(name, {})["errors"] = n
        return out

    def output_stats(self) -> dict[str, OutputStats]:
        """Each output's counters, by name."""
        return {o.name: o.stats() for o in self.outputs}

    @property
    def output_errors(self) -> dict[str, int]:
        """Failed writes per output name (outputs without failures are left out)."""
        return {o.name: s.failed for o in self.outputs if (s := o.stats()).failed}

    def _work(self) -> None:
        while not self._halt.is_set():
            got = self._lanes.get(0.05)
            if got is None:
                if self._lanes.finished():
                    return
                continue
            camera, ordinal, pair, queued_s = got
            result: PairResult | None = None
            try:
                result = self._process(camera, pair, queued_s)
            finally:
                self._lanes.detected(camera)
                # The lane's ``done`` comes from the delivery thread, once it has handed this on.
                self._deliveries[camera].complete(ordinal, result)

    def _process(self, camera: str, pair: FramePair, queued_s: float) -> PairResult | None:
        counters = self._counters[camera]
        try:
            detect_ir = self._ir_gate(pair) if self._ir_gate else True
            result = self.processor.process(pair, queued_s * 1000.0, detect_ir)
        except Exception as exc:
            # A pair that breaks the detector must not stop the daemon: it is counted, and
            # logged in full once per camera (a setting that fails every pair would flood
            # the log); the run then ends with exit status 1.
            counters.failed += 1
            counters.last_error = f"{type(exc).__name__}: {exc}"
            if counters.failed == 1:
                log.exception("camera %s: processing pair %d failed", camera, pair.seq)
            return None
        counters.processed += 1
        counters.markers += len(result.markers)
        counters.detect_color_ms.add(result.times.detect_color_ms)
        counters.detect_ir_ms.add(result.times.detect_ir_ms)
        counters.process_ms.add(result.times.process_ms)
        counters.latency_ms.add(result.times.queued_ms + result.times.process_ms)
        return result

    def join(self, timeout: float | None = None) -> bool:
        """Wait until every lane is finished (all pairs delivered); True when they are."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self._all_handed():
            if deadline is not None and time.monotonic() >= deadline:
                return False
            if not self.workers_alive() and self._started:
                break
            time.sleep(0.01)
        return self._all_handed()

    def shutdown(self, timeout: float | None = None) -> None:
        """Stop the workers and deliveries (pairs still queued are abandoned), then drain
        and close the outputs, all within ``timeout`` seconds (None: no limit)."""
        deadline = None if timeout is None else time.monotonic() + timeout

        def remaining() -> float | None:
            return None if deadline is None else max(0.0, deadline - time.monotonic())

        self._halt.set()
        for d in self._deliveries.values():
            d.halt()
        for t in self._workers:
            t.join(remaining())
        for d in self._deliveries.values():
            d.join(remaining())
        if self.robot is not None:  # after the deliveries: what they handed over is published
            self.robot.close()
            if not self.robot.join(remaining()):
                self.robot.halt()
        # The colour pool's threads are idle once every worker has ended: wait for them
        # then (they end at once); a worker still stuck in a detection is abandoned.
        idle = not any(t.is_alive() for t in self._workers)
        self._pool.shutdown(wait=idle, cancel_futures=True)
        if idle:
            # Given back to the program that ran this pipeline (or to another pipeline
            # still running); a worker still stuck in OpenCV keeps the setting it had.
            opencv_threads.release(self)
        self._count_abandoned()
        close_all(self.outputs, remaining())

    def _count_abandoned(self) -> None:
        for camera, d in self._deliveries.items():
            if camera in self._received:
                # What its process abandoned, it counts itself; here only what came.
                left = self._received[camera] - d.delivered
                self.abandoned[camera] = left
                if left:
                    log.warning("camera %s: %d results not delivered at the stop", camera, left)
                continue
            lane = self._lanes.stats(camera)
            queued = lane.put - lane.dropped - lane.taken
            in_flight = lane.taken - d.delivered - self._counters[camera].failed
            self.abandoned[camera] = queued + in_flight
            if queued + in_flight:
                log.warning(
                    "camera %s: %d pairs not delivered at the stop (%d queued, %d in detection "
                    "or waiting for delivery)",
                    camera,
                    queued + in_flight,
                    queued,
                    in_flight,
                )

    def drain_outputs(self, timeout: float) -> bool:
        """Let the outputs write what they hold and close; True once all have closed.

        Call when every camera is finished; call again to keep waiting.
        """
        deadline = time.monotonic() + timeout
        for out in self.outputs:
            out.begin_close()
        return all(out.wait_closed(max(0.0, deadline - time.monotonic())) for out in self.outputs)
