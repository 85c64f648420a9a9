"""Per camera: results back into sequence order, through the stage chain, out to the outputs.

Detection workers finish pairs in any order. Each camera has one
``CameraDelivery`` with its own thread, which takes that camera's results in
sequence order (an ordinal per pair taken from its lane), passes each through
the camera's stages, and hands it to every output's queue. Because that is one
thread per camera:

- a stage sees its camera's results one at a time, in order, and may keep
  state without a lock;
- a blocking output that is full holds up only this camera's delivery (its
  lane fills, see ``lanes.py``), never another camera or the detection workers.

With a robot-frame fuser (``robot/multi_camera.py``) each result goes to it
too, after the outputs: ``submit`` never waits for a live camera, so the
cross-camera wait happens on the fuser's own thread and holds up no camera.

A pair whose processing failed arrives as ``None`` and is skipped, keeping the
order. The lane is told ``done`` only once a result has been handed on, so
``Pipeline.finished`` means that every result has reached every output queue.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import TYPE_CHECKING

from ..outputs.worker import OutputWorker
from ..result import PairResult
from ..stages.base import Stage

if TYPE_CHECKING:
    from ..robot.multi_camera import RobotFuser

log = logging.getLogger(__name__)


class CameraDelivery:
    """The in-order stage chain and fan-out of one camera; see the module docstring."""

    def __init__(
        self,
        camera: str,
        stages: Sequence[Stage],
        outputs: Sequence[OutputWorker],
        lossless: bool,
        done: Callable[[], None],
        robot: RobotFuser | None = None,
        timed: bool = True,
    ) -> None:
        self.camera = camera
        #: False for results timed where they were made (a camera's own process).
        self.timed = timed
        self.stages = list(stages)
        self.outputs = list(outputs)
        self.lossless = lossless
        self._done = done
        self.robot = robot
        self._waiting: dict[int, PairResult | None] = {}
        self._next = 0
        self._cond = threading.Condition()
        self._halt = threading.Event()
        self._closed = False
        self.stage_errors: dict[str, int] = {}
        self.delivered = 0
        self._thread = threading.Thread(
            target=self._run, name=f"retrocam-deliver-{camera}", daemon=True
        )

    def start(self) -> None:
        """Start the delivery thread."""
        self._thread.start()

    def complete(self, ordinal: int, result: PairResult | None) -> None:
        """A worker finished the pair with this ordinal (``None``: its processing failed)."""
        with self._cond:
            self._waiting[ordinal] = result
            if ordinal == self._next:
                self._cond.notify_all()

    def close(self) -> None:
        """No more results will come; the thread ends once the waiting ones are handed on."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def halt(self) -> None:
        """Stop now; results not yet handed on are abandoned."""
        self._halt.set()
        self.close()

    def join(self, timeout: float | None) -> bool:
        """Wait for the thread; True when it has ended."""
        if self._thread.ident is not None:
            self._thread.join(timeout)
        return not self._thread.is_alive()

    def _take(self) -> tuple[bool, PairResult | None]:
        with self._cond:
            while self._next not in self._waiting:
                if self._halt.is_set() or (self._closed and not self._waiting):
                    return False, None
                self._cond.wait(0.1)
            result = self._waiting.pop(self._next)
            self._next += 1
            return True, result

    def _run(self) -> None:
        while not self._halt.is_set():
            got, result = self._take()
            if not got:
                return
            try:
                if result is not None:
                    self._deliver(result)
            finally:
                self._done()

    def _deliver(self, result: PairResult) -> None:
        started = time.perf_counter()
        for stage in self.stages:
            try:
                result = stage.process(result)
            except Exception:
                count = self.stage_errors.get(stage.name, 0)
                self.stage_errors[stage.name] = count + 1
                if count == 0:
                    log.exception(
                        "camera %s: stage %s failed (further failures are only counted)",
                        self.camera,
                        stage.name,
                    )
        if self.timed:
            result = _with_times(result, (time.perf_counter() - started) * 1000.0)
        for out in self.outputs:
            out.put(result, self.lossless, self._halt)
        if self.robot is not None:
            self.robot.submit(result, self.lossless, self._halt)
        self.delivered += 1


def _with_times(result: PairResult, stages_ms: float) -> PairResult:
    """``result`` with its stage chain's time and its pair's decode time in ``times``."""
    pair = result.pair
    decode_ms = pair.color.decode_ms + pair.ir.decode_ms
    times = replace(result.times, decode_ms=decode_ms, stages_ms=stages_ms)
    return replace(result, times=times)
