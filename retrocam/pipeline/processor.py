"""One frame pair in, detections and fused poses out: the detection workers' job.

``PairProcessor`` handles one pair: it hands colour detection to a thread pool,
runs IR detection in the calling thread, then fuses. OpenCV releases the GIL
while it detects, so the two really run at once, and several workers keep
both cores busy while a camera thread decodes the next pair.

Under ``detection.search.mode: roi`` (the default) the streams are searched
where markers are predicted (``retrocam/search``): with ``guide: ir_first``
IR is detected first and colour after it, in the calling thread, because
colour is then searched where IR found the markers. ``mode: full`` searches
every image whole, as before the search existed.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from ..detect import Detection, MarkerDetector
from ..frames import Frame, FramePair
from ..fuse import FusionConfig, fuse
from ..result import PairResult, StageTimes
from ..search import PairSearch, SearchConfig, StreamCost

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


def _steps(*streams: dict[str, float]) -> dict[str, float]:
    """The streams' step times (``StageTimes`` field names) added up."""
    out: dict[str, float] = {}
    for steps in streams:
        for name, ms in steps.items():
            out[name] = out.get(name, 0.0) + ms
    return out


class PairProcessor:
    """Detects both streams of a pair concurrently and fuses the result. Thread-safe."""

    def __init__(
        self,
        color: MarkerDetector,
        ir: MarkerDetector,
        fusion: FusionConfig | None = None,
        pool: ThreadPoolExecutor | None = None,
        search: SearchConfig | None = None,
    ) -> None:
        self.color = color
        self.ir = ir
        self.fusion = fusion or FusionConfig()
        self._pool = pool
        self.search_config = search or SearchConfig()
        self.search = (
            PairSearch(self.search_config, color, ir) if self.search_config.mode == "roi" else None
        )
        self._local = threading.local()

    @property
    def last_costs(self) -> tuple[StreamCost, StreamCost] | None:
        """Colour's and IR's search cost of the last pair this thread processed under
        ``mode: roi`` (for benchmarks), None before one."""
        return getattr(self._local, "costs", None)

    @staticmethod
    def _timed(
        detector: MarkerDetector, frame: Frame
    ) -> tuple[list[Detection], float, dict[str, float], NDArray[np.uint8]]:
        t0 = time.perf_counter()
        with detector.timing() as steps:
            dets, seen = detector.detect_frame(frame)
        return dets, (time.perf_counter() - t0) * 1000.0, steps, seen

    def process(
        self, pair: FramePair, queued_ms: float = 0.0, detect_ir: bool = True
    ) -> PairResult:
        """Detect, estimate poses and fuse one pair that waited ``queued_ms`` in its lane."""
        t0 = time.perf_counter()
        submitted_s = time.monotonic() - queued_ms / 1000.0
        if self.search is not None:
            return self._process_search(self.search, pair, queued_ms, detect_ir, t0, submitted_s)
        future = self._pool.submit(self._timed, self.color, pair.color) if self._pool else None
        ir_dets, ir_ms, ir_steps, ir_seen = (
            self._timed(self.ir, pair.ir) if detect_ir else ([], 0.0, {}, None)
        )
        color_dets, color_ms, color_steps, _ = (
            future.result() if future else self._timed(self.color, pair.color)
        )
        t1 = time.perf_counter()
        markers = fuse(color_dets, ir_dets, pair.T_color_ir, self.fusion)
        t2 = time.perf_counter()
        times = StageTimes(
            queued_ms,
            color_ms,
            ir_ms,
            (t2 - t1) * 1000.0,
            (t2 - t0) * 1000.0,
            **_steps(color_steps, ir_steps),
        )
        return PairResult(
            pair,
            tuple(color_dets),
            tuple(ir_dets),
            tuple(markers),
            times,
            not detect_ir,
            ir_seen=ir_seen,
            ir_seen_as=self.ir.describe_prepare(pair.ir.image, pair.emitter_on)
            if detect_ir
            else "",
            submitted_s=submitted_s,
        )

    def _process_search(
        self,
        search: PairSearch,
        pair: FramePair,
        queued_ms: float,
        detect_ir: bool,
        t0: float,
        submitted_s: float,
    ) -> PairResult:
        color_dets, ir_dets, color_cost, ir_cost = search.detect(pair, detect_ir, self._pool)
        self._local.costs = (color_cost, ir_cost)
        t1 = time.perf_counter()
        markers = fuse(color_dets, ir_dets, pair.T_color_ir, self.fusion)
        t2 = time.perf_counter()
        search.observe(pair, markers)
        times = StageTimes(
            queued_ms,
            color_cost.wall_ms,
            ir_cost.wall_ms,
            (t2 - t1) * 1000.0,
            (t2 - t0) * 1000.0,
            **_steps(color_cost.steps, ir_cost.steps),
        )
        return PairResult(
            pair,
            tuple(color_dets),
            tuple(ir_dets),
            tuple(markers),
            times,
            not detect_ir,
            ir_seen=ir_cost.seen,
            ir_seen_as=self.ir.describe_prepare(pair.ir.image, pair.emitter_on)
            if detect_ir
            else "",
            submitted_s=submitted_s,
        )
