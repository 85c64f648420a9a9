"""Frame pairs in, fused poses out: parallel detection, ordered emission, counters.

::

    camera threads ──put──► LaneQueues (one bounded lane per camera)
                                  │ get (oldest head first)
                                  ▼
                 N worker threads: PairProcessor.process(pair)
                     colour detection ║ IR detection  (concurrently)
                                  │ fuse
                                  ▼
              in-order emission per camera ──► outputs

``PairProcessor`` handles one pair: it hands colour detection to a thread pool,
runs IR detection in the calling thread, then fuses. OpenCV releases the GIL
while it detects, so the two really run at once, and several workers keep
both cores busy while a camera thread decodes the next pair.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Literal

import cv2

from .detect import Detection, MarkerDetector
from .frames import Frame, FramePair
from .fuse import FusionConfig, fuse
from .outputs import Output
from .queues import LaneQueues, LaneStats, Policy
from .result import PairResult, StageTimes
from .schema import check, positive
from .stats import Percentiles

log = logging.getLogger(__name__)

#: Decides per pair whether the IR frame is detected (for example, not when the
#: projector's dots are on it); None detects every IR frame.
IrGate = Callable[[FramePair], bool]
LitIrPolicy = Literal["skip", "detect"]


def lit_ir_gate(policy: LitIrPolicy) -> IrGate | None:
    """The gate for IR frames lit by a projector in interleaved mode.

    With the projector toggling every frame (``emitter_mode`` ``interleaved``),
    ``skip`` detects only on the unlit IR frames, whose image is clean;
    ``detect`` also detects on the lit ones (with dot suppression when the IR
    detector's ``suppress_dots`` is set). Colour is detected on every pair
    either way, and outside interleaved mode every IR frame is detected.
    """
    if policy == "detect":
        return None

    def gate(pair: FramePair) -> bool:
        return not (pair.ir.metadata.get("emitter_mode") == "interleaved" and pair.emitter_on)

    return gate


@dataclass(frozen=True)
class PipelineConfig:
    """Worker and queue sizes, and OpenCV's own thread pool."""

    workers: int = field(default=2, metadata={**check(positive), "doc": "pairs processed at once"})
    queue_size: int = field(
        default=4, metadata={**check(positive), "doc": "pairs queued per camera"}
    )
    opencv_threads: int | None = field(
        default=None,
        metadata={
            **check(positive),
            "doc": "OpenCV's thread pool in this process; null keeps OpenCV's default",
        },
    )


class PairProcessor:
    """Detects both streams of a pair concurrently and fuses the result. Thread-safe."""

    def __init__(
        self,
        rgb: MarkerDetector,
        ir: MarkerDetector,
        fusion: FusionConfig | None = None,
        pool: ThreadPoolExecutor | None = None,
    ) -> None:
        self.rgb = rgb
        self.ir = ir
        self.fusion = fusion or FusionConfig()
        self._pool = pool

    @staticmethod
    def _timed(detector: MarkerDetector, frame: Frame) -> tuple[list[Detection], float]:
        t0 = time.perf_counter()
        dets = detector.detect(frame)
        return dets, (time.perf_counter() - t0) * 1000.0

    def process(
        self, pair: FramePair, queued_ms: float = 0.0, detect_ir: bool = True
    ) -> PairResult:
        """Detect, estimate poses and fuse one pair."""
        t0 = time.perf_counter()
        future = self._pool.submit(self._timed, self.rgb, pair.color) if self._pool else None
        ir_dets, ir_ms = self._timed(self.ir, pair.ir) if detect_ir else ([], 0.0)
        rgb_dets, rgb_ms = future.result() if future else self._timed(self.rgb, pair.color)
        t1 = time.perf_counter()
        markers = fuse(rgb_dets, ir_dets, pair.T_color_ir, self.fusion)
        t2 = time.perf_counter()
        times = StageTimes(queued_ms, rgb_ms, ir_ms, (t2 - t1) * 1000.0, (t2 - t0) * 1000.0)
        return PairResult(
            pair, tuple(rgb_dets), tuple(ir_dets), tuple(markers), times, not detect_ir
        )


@dataclass
class CameraCounters:
    """What the pipeline saw of one camera."""

    processed: int = 0
    markers: int = 0
    failed: int = 0
    detect_rgb_ms: Percentiles = field(default_factory=Percentiles)
    detect_ir_ms: Percentiles = field(default_factory=Percentiles)
    process_ms: Percentiles = field(default_factory=Percentiles)
    latency_ms: Percentiles = field(default_factory=Percentiles)


class _Emitter:
    """Releases results per camera in ordinal order, whichever worker finished first.

    An output that raises is logged (once per output) and counted in
    ``output_errors``; it never stops the other outputs or the order.
    """

    def __init__(self, outputs: Sequence[Output]) -> None:
        self._outputs = list(outputs)
        self._lock = threading.Lock()
        self._waiting: dict[str, dict[int, PairResult | None]] = {}
        self._next: dict[str, int] = {}
        self.output_errors: dict[str, int] = {}

    def emit(self, camera: str, ordinal: int, result: PairResult | None) -> None:
        with self._lock:
            waiting = self._waiting.setdefault(camera, {})
            waiting[ordinal] = result
            while (nxt := self._next.get(camera, 0)) in waiting:
                ready = waiting.pop(nxt)
                self._next[camera] = nxt + 1
                if ready is not None:
                    self._write(ready)

    def _write(self, result: PairResult) -> None:
        for out in self._outputs:
            try:
                out.write(result)
            except Exception as exc:
                self._failed(out, exc)

    def _failed(self, out: Output, exc: Exception) -> None:
        name = getattr(out, "name", type(out).__name__)
        count = self.output_errors.get(name, 0)
        self.output_errors[name] = count + 1
        if count == 0:
            log.error("output %s failed: %s (further failures are only counted)", name, exc)

    def flush(self) -> None:
        with self._lock:
            for out in self._outputs:
                try:
                    out.flush()
                except Exception as exc:
                    self._failed(out, exc)


class Pipeline:
    """Runs a ``PairProcessor`` over pairs from any number of cameras.

    Cameras call ``submit``; ``close_camera`` says one has no more pairs. The
    pipeline is ``finished`` when every camera is closed and every queued pair
    has been emitted.
    """

    def __init__(
        self,
        rgb: MarkerDetector,
        ir: MarkerDetector,
        outputs: Sequence[Output],
        fusion: FusionConfig | None = None,
        config: PipelineConfig | None = None,
        ir_gate: IrGate | None = None,
    ) -> None:
        self.config = config or PipelineConfig()
        self._pool = ThreadPoolExecutor(self.config.workers, thread_name_prefix="retrocam-rgb")
        self.processor = PairProcessor(rgb, ir, fusion, self._pool)
        self._queues: LaneQueues[FramePair] = LaneQueues()
        self._emitter = _Emitter(outputs)
        self._ir_gate = ir_gate
        self._counters: dict[str, CameraCounters] = {}
        self._workers: list[threading.Thread] = []
        self._halt = threading.Event()

    def add_camera(self, name: str, policy: Policy, queue_size: int | None = None) -> None:
        """Give camera ``name`` a lane with ``policy`` (``drop_oldest`` for live sources)."""
        self._queues.add_lane(name, queue_size or self.config.queue_size, policy)
        self._counters[name] = CameraCounters()

    def start(self) -> None:
        """Start the worker threads.

        With ``opencv_threads`` set, OpenCV's process-wide thread count is set
        first. By default it is left alone: on 2 cores, 1 thread and OpenCV's
        default measured the same (throughput within 2%, p50 latency at 30 fps
        within 1 ms), and a library should not change process-wide settings
        without a reason.
        """
        if self.config.opencv_threads is not None:
            cv2.setNumThreads(self.config.opencv_threads)
        for i in range(self.config.workers):
            t = threading.Thread(target=self._work, name=f"retrocam-worker-{i}", daemon=True)
            t.start()
            self._workers.append(t)

    def submit(self, camera: str, pair: FramePair, stop: threading.Event | None = None) -> bool:
        """Queue a pair from ``camera`` (see ``LaneQueues.put`` for what a full lane does)."""
        return self._queues.put(camera, pair, stop)

    def close_camera(self, camera: str) -> None:
        """``camera`` will submit nothing more."""
        self._queues.close(camera)

    def workers_alive(self) -> bool:
        """True while every worker thread runs (they end only once every lane is finished)."""
        return bool(self._workers) and all(t.is_alive() for t in self._workers)

    def finished(self) -> bool:
        """True when every camera is closed and every pair is emitted."""
        return self._queues.finished()

    def queue_stats(self, camera: str) -> LaneStats:
        """Queue counters of ``camera``."""
        return self._queues.stats(camera)

    @property
    def output_errors(self) -> dict[str, int]:
        """Failed writes per output name."""
        return dict(self._emitter.output_errors)

    def counters(self, camera: str) -> CameraCounters:
        """Processing counters of ``camera`` (live object; read-only use)."""
        return self._counters[camera]

    def _work(self) -> None:
        while not self._halt.is_set():
            got = self._queues.get(0.05)
            if got is None:
                if self._queues.finished():
                    return
                continue
            camera, ordinal, pair, queued_s = got
            try:
                self._process(camera, ordinal, pair, queued_s)
            finally:
                self._queues.done(camera)

    def _process(self, camera: str, ordinal: int, pair: FramePair, queued_s: float) -> None:
        counters = self._counters[camera]
        result: PairResult | None = None
        try:
            detect_ir = self._ir_gate(pair) if self._ir_gate else True
            result = self.processor.process(pair, queued_s * 1000.0, detect_ir)
        except Exception:
            # A pair that breaks the detector must not stop the daemon; it is counted and logged.
            counters.failed += 1
            log.exception("camera %s: processing pair %d failed", camera, pair.seq)
        self._emitter.emit(camera, ordinal, result)
        if result is not None:
            counters.processed += 1
            counters.markers += len(result.markers)
            counters.detect_rgb_ms.add(result.times.detect_rgb_ms)
            counters.detect_ir_ms.add(result.times.detect_ir_ms)
            counters.process_ms.add(result.times.process_ms)
            counters.latency_ms.add(result.times.queued_ms + result.times.process_ms)

    def join(self, timeout: float | None = None) -> bool:
        """Wait for the workers to drain every lane; True when all have finished."""
        deadline = None if timeout is None else time.monotonic() + timeout
        for t in self._workers:
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            t.join(remaining)
        return not any(t.is_alive() for t in self._workers)

    def shutdown(self) -> None:
        """Stop the workers (queued pairs are abandoned) and flush the outputs."""
        self._halt.set()
        for t in self._workers:
            t.join(2.0)
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._emitter.flush()
