"""Across cameras: one robot-frame result per instant, with a bounded wait for the other cameras.

Each camera's delivery thread, after that camera's stages, hands its result
to ``RobotFuser.submit``, which never waits for a live camera (a full inbox
drops its oldest result and counts it; a recording's result waits for room,
so a replay stays lossless). The fuser's own thread then:

1. **Moves** the result into the output frame: every marker's pose and
   covariance (``transform.py``), for a camera with a mount. A camera without
   one gets a ``RobotResult`` per pair in its own colour optical frame at once,
   with no waiting and no fusion (its poses are in no frame shared with others).
2. **Groups** results of different mounted cameras into *instants*: a result
   joins a pending instant that has no result of its camera yet and whose
   stamp (its first result's ``FramePair.host_stamp_ns``) lies within
   ``robot.stamp_tolerance_ms``; otherwise it starts one.
3. **Waits**, boundedly, per marker. When an instant first holds a marker, it
   waits for the other cameras that saw that marker within their last
   ``robot.recent_frames`` results, are still delivering (their latest
   result arrived within ``recent_frames`` frame intervals) and have a frame
   due at the instant's stamp (``_due``: a slower camera has none at the
   faster one's stamps in between). Nobody else is
   waited for, so a marker that only one camera sees goes out at once.
   ("Still delivering" is judged by the pace its results arrive at, which is
   slower than the frame rate when processing falls behind.) A
   camera stops being waited for as soon as its result for that instant
   arrives, with the marker or without it, or a result of a later instant
   does (results of one camera arrive in order). The wait ends at
   ``robot.wait_ms`` after the instant began, or, by default, one frame
   interval of the slowest camera waited for, as observed from its stamps.
4. **Fuses** each marker whose wait is over (``combine.py``: information
   form, with a chi-square gate between cameras) and emits the markers that
   became ready together as one ``RobotResult`` to every output that takes
   robot results. Usually that is one result per instant; when an instant's
   markers become ready at different moments (marker A waits for a second
   camera, marker B is seen by one only) each group goes out when it is
   ready, with the instant's stamp, rather than holding B back. A camera's
   pose of a marker that was already published for that instant (its result
   came after the wait ended) is counted ``late`` and dropped; an instant
   without any marker is published empty, so a consumer learns that nothing
   was seen.

**Recordings.** A recording read as fast as it goes (a camera that can
wait, ``Camera.can_wait``, announced by ``expect``; a live camera with
``queue: block`` is not one, since a device that is away must not stop the
others) may run far ahead of another: a wall-clock wait would make what is fused depend on
the machine's speed. So an instant begun by a recording's result waits,
without a deadline, for every other mounted recording that has not finished
(``finish``, from the pipeline once a camera's last pair is handed on) and
is not already past the instant's stamp; nothing of it is published before.
The same recordings then give the same robot results on every run. A
recording with ``queue_size`` instants held back this way waits in
``submit`` until the other catches up, so the memory stays bounded. Live
cameras are waited for as above, with the deadline.

Counters (``counters()``, the daemon's status under ``robot``): results in,
results dropped, instants that waited, waits that timed out, markers fused
from two or more cameras, markers from a single camera, inconsistent
markers, late poses, robot results out, results of unmounted cameras,
covariances that could not be used (NaN, infinite or not positive definite:
the pose is kept without it, ``combine.py``), failures (logged once; a
marker whose fusion fails is dropped, never retried), and the added latency
(from a result's arrival here to its robot result leaving, p50/p90/p99).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

from ..outputs.worker import OutputWorker
from ..result import PairResult
from .combine import Seen, combine, usable_covariance
from .config import RobotConfig
from .frames import FrameTree
from .instants import DEFAULT_INTERVAL_S, CameraState, CameraView, Instant, RobotCounters
from .result import Contribution, RobotMarker, RobotResult
from .transform import pose_to_frame

log = logging.getLogger(__name__)


class RobotFuser:
    """Groups, waits for and fuses the cameras' results; see the module docstring.

    Args:
        tree: the frame tree (which cameras are mounted, and where).
        config: the ``robot`` section.
        outputs: the output workers robot results go to (those that take them).
        size_of: a marker's side length by id (``MarkersConfig.size_for``).
        clock: monotonic seconds (tests pass their own).
    """

    def __init__(
        self,
        tree: FrameTree,
        config: RobotConfig,
        outputs: Sequence[OutputWorker],
        size_of: Callable[[int], float],
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.tree = tree
        self.config = config
        self.outputs = list(outputs)
        self._size_of = size_of
        self._clock = clock
        self._tolerance_ns = int(config.stamp_tolerance_ms * 1e6)
        self._inbox: deque[tuple[PairResult, bool, float]] = deque()
        self._cond = threading.Condition()
        self._closed = False
        self._halt = threading.Event()
        self._busy = False
        self._holding = False  # markers pending publication (set by the fuser's thread)
        self._cameras: dict[str, CameraState] = {}
        self._pending: list[Instant] = []
        self._recordings: set[str] = set()  # lossless cameras announced by ``expect``
        self._finished: set[str] = set()  # cameras that will submit nothing more
        self._news = False  # a camera finished: the fuser's thread looks again
        self._ahead: dict[str, int] = {}  # camera -> its instants held back for recordings
        self._counters = RobotCounters()
        self._thread = threading.Thread(target=self._run, name="retrocam-robot", daemon=True)

    # -- producer side (the cameras' delivery threads) -----------------------------------------

    def start(self) -> None:
        """Start the fuser's thread."""
        self._thread.start()

    def expect(self, camera: str) -> None:
        """``camera`` is a recording (lossless): its results are waited for without a deadline.

        Call before it submits; ``finish`` must follow once it has submitted its last.
        """
        with self._cond:
            self._recordings.add(camera)

    def finish(self, camera: str) -> None:
        """``camera`` will submit nothing more: nobody waits for it any longer."""
        with self._cond:
            self._finished.add(camera)
            self._news = True
            self._cond.notify_all()

    def submit(
        self, result: PairResult, lossless: bool = False, stop: threading.Event | None = None
    ) -> bool:
        """Hand over one camera's result (after its stages); False when it was not taken.

        Never waits for a live camera's result: a full inbox drops its oldest
        result (counted in ``dropped``). A recording's (``lossless``) waits for room.
        """
        camera = result.pair.camera_name
        size = self.config.queue_size
        with self._cond:
            if self._closed:
                return False
            while lossless and (len(self._inbox) >= size or self._ahead.get(camera, 0) >= size):
                if self._closed or self._halt.is_set() or (stop is not None and stop.is_set()):
                    return False
                self._cond.wait(0.05)
            if len(self._inbox) >= self.config.queue_size:
                self._inbox.popleft()
                self._counters.dropped += 1
            self._inbox.append((result, lossless, self._clock()))
            self._counters.results_in += 1
            self._cond.notify_all()
            return True

    def close(self) -> None:
        """No more results will come: what is pending is published without waiting, then the thread ends."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def halt(self) -> None:
        """Stop now; what is queued or pending is abandoned."""
        self._halt.set()
        self.close()

    def join(self, timeout: float | None) -> bool:
        """Wait for the thread; True when it has ended."""
        if self._thread.ident is not None:
            self._thread.join(timeout)
        return not self._thread.is_alive()

    def idle(self) -> bool:
        """True when nothing is queued, pending or being handled."""
        with self._cond:
            return not self._inbox and not self._busy and not self._holding

    def counters(self) -> dict[str, Any]:
        """The counters as the daemon's status shows them."""
        c = self._counters
        with self._cond:
            out: dict[str, Any] = {
                "frame": self.tree.output_frame,
                "results_in": c.results_in,
                "dropped": c.dropped,
                "waits": c.waits,
                "timeouts": c.timeouts,
                "fused": c.fused,
                "single": c.single,
                "inconsistent": c.inconsistent,
                "late": c.late,
                "results_out": c.results_out,
                "unmounted": c.unmounted,
                "bad_covariance": c.bad_covariance,
                "errors": c.errors,
                "pending": len(self._pending),
            }
        out["latency_ms"] = {
            f"p{q}": (None if (v := c.latency_ms.percentile(q)) is None else round(v, 3))
            for q in (50, 90, 99)
        }
        return out

    # -- the fuser's thread ---------------------------------------------------------------------

    def _unpublished(self) -> bool:
        return any(not i.published or i.markers() - i.emitted for i in self._pending)

    def _next_deadline(self) -> float | None:
        """The earliest end of a wait that still holds a marker back."""
        times = [
            i.deadline for i in self._pending if i.deadline is not None and i.markers() - i.emitted
        ]
        return min(times) if times else None

    def _wait_for_work(self) -> tuple[PairResult, bool, float] | None:
        """The next result, or None when a wait has ended or the fuser is closing."""
        with self._cond:
            while not self._inbox and not self._closed and not self._halt.is_set():
                if self._news:
                    break
                deadline = self._next_deadline()
                if deadline is None:
                    self._cond.wait(0.1)
                    continue
                remaining = deadline - self._clock()
                if remaining <= 0:
                    break
                self._cond.wait(min(remaining, 0.1))
            item = self._inbox.popleft() if self._inbox else None
            self._news = False
            self._busy = True
            self._cond.notify_all()
            return item

    def _run(self) -> None:
        while not self._halt.is_set():
            item = self._wait_for_work()
            with self._cond:
                closing = self._closed and item is None and not self._inbox
            try:
                if item is not None:
                    self._take(*item)
                self._advance(flush=closing)
            except Exception:
                self._failed("a result could not be fused")
            finally:
                holding = self._unpublished()
                ahead: dict[str, int] = {}
                for inst in self._pending:
                    if self._awaits_recordings(inst):
                        for name in inst.views:
                            ahead[name] = ahead.get(name, 0) + 1
                with self._cond:
                    self._holding = holding
                    self._ahead = ahead
                    self._busy = False
                    self._cond.notify_all()
            if closing:
                return

    def _failed(self, what: str, *args: object) -> None:
        """Count a failure; the first is logged with its traceback, the others only counted."""
        self._counters.errors += 1
        if self._counters.errors == 1:
            log.exception("robot frame: " + what + " (further failures are only counted)", *args)

    def _take(self, result: PairResult, lossless: bool, arrived: float) -> None:
        pair = result.pair
        camera = pair.camera_name
        T_out = self.tree.T_output_color_optical(camera) if camera in self.tree.cameras else None
        if T_out is None:
            self._emit_unmounted(result, lossless, arrived)
            return
        stamp = pair.host_stamp_ns
        markers: dict[int, Seen] = {}
        for m in result.markers:
            cov = m.cov
            if cov is not None and not usable_covariance(cov):
                self._counters.bad_covariance += 1
                cov = None
            T, cov = pose_to_frame(T_out, m.T_color_marker, cov)
            markers[m.id] = Seen(camera, pair.seq, stamp, T, cov)
        view = CameraView(camera, pair.seq, stamp, markers, arrived, lossless)
        state = self._cameras.setdefault(camera, CameraState())
        if state.last_stamp_ns is not None and stamp > state.last_stamp_ns:
            state.intervals.append((stamp - state.last_stamp_ns) / 1e9)
        if state.results:
            state.arrivals.append(max(0.0, arrived - state.last_arrival))
        for inst in self._pending:  # results of one camera arrive in order: it has moved on
            if not inst.reported(camera) and inst.stamp_ns < stamp - self._tolerance_ns:
                inst.moved_on.add(camera)
        inst = self._instant_for(camera, stamp, arrived)
        if lossless and len(inst.views) == 0:
            inst.recordings = self._recordings_to_await(camera, stamp)
        for marker_id in markers:
            if marker_id in inst.emitted:
                self._counters.late += 1
        inst.views[camera] = view
        for marker_id in markers:
            if marker_id not in inst.awaited:
                inst.awaited[marker_id] = self._watchers(marker_id, camera, arrived, inst.stamp_ns)
        state.results += 1
        state.last_arrival = arrived
        state.last_stamp_ns = stamp
        for marker_id in markers:
            state.last_seen[marker_id] = state.results
        waiting = {
            c
            for ids in inst.awaited.values()
            for c in ids
            if not inst.reported(c) and c not in inst.recordings
        }
        if waiting and inst.deadline is None:
            inst.deadline = inst.started + self._wait_s(waiting)
            self._counters.waits += 1

    def _instant_for(self, camera: str, stamp: int, arrived: float) -> Instant:
        candidates = [
            i
            for i in self._pending
            if not i.reported(camera) and abs(i.stamp_ns - stamp) <= self._tolerance_ns
        ]
        if candidates:
            return min(candidates, key=lambda i: abs(i.stamp_ns - stamp))
        inst = Instant(stamp, arrived)
        self._pending.append(inst)
        return inst

    def _recordings_to_await(self, camera: str, stamp: int) -> set[str]:
        """The other recordings an instant begun by a recording waits for: all that are
        mounted, not finished and not already past ``stamp``."""
        with self._cond:
            recordings = self._recordings - self._finished - {camera}
        out = set()
        for name in recordings:
            state = self._cameras.get(name)
            past = state is not None and state.last_stamp_ns is not None
            if past and state.last_stamp_ns > stamp + self._tolerance_ns:  # type: ignore[union-attr,operator]
                continue
            if self.tree.mounted(name):
                out.add(name)
        return out

    def _awaits_recordings(self, inst: Instant) -> bool:
        """True while ``inst`` waits for a recording that has neither reported nor finished."""
        if not inst.recordings:
            return False
        with self._cond:
            finished = set(self._finished)
        return any(not inst.reported(c) and c not in finished for c in inst.recordings)

    def _watchers(self, marker_id: int, camera: str, now: float, stamp: int) -> set[str]:
        """The other cameras worth waiting for on ``marker_id``: they saw it lately, still
        deliver, and have a frame due at ``stamp``."""
        out = set()
        with self._cond:
            finished = set(self._finished)
        for name, state in self._cameras.items():
            if name == camera or marker_id not in state.last_seen or name in finished:
                continue
            recent = state.results - state.last_seen[marker_id] < self.config.recent_frames
            alive = now - state.last_arrival <= self.config.recent_frames * state.pace_s()
            if recent and alive and self._due(state, stamp):
                out.add(name)
        return out

    def _due(self, state: CameraState, stamp: int) -> bool:
        """Whether a frame of this camera can be one instant with ``stamp``, from its last
        stamp and its frame interval: a 15 fps camera has no frame at a 30 fps camera's
        every other stamp, and is not waited for there. A frame is due when ``stamp`` lies
        within the tolerance (plus a tenth of an interval for the interval's own
        uncertainty) of its last stamp plus a whole number of intervals."""
        if state.last_stamp_ns is None:
            return True
        ahead = stamp - state.last_stamp_ns
        if ahead <= self._tolerance_ns:
            return True
        interval = state.interval_s() * 1e9
        k = max(1, round(ahead / interval))
        return abs(ahead - k * interval) <= self._tolerance_ns + 0.1 * interval

    def _wait_s(self, cameras: set[str]) -> float:
        if self.config.wait_ms is not None:
            return self.config.wait_ms / 1000.0
        return max(self._cameras[c].interval_s() for c in cameras)

    def _span_s(self) -> float:
        """The longest any wait lasts now: ``wait_ms``, or the slowest camera's interval."""
        if self.config.wait_ms is not None:
            return self.config.wait_ms / 1000.0
        return max((c.interval_s() for c in self._cameras.values()), default=DEFAULT_INTERVAL_S)

    def _advance(self, flush: bool) -> None:
        """Publish every marker whose wait is over; forget instants nobody can add to any more."""
        now = self._clock()
        keep = []
        for inst in self._pending:
            expired = flush or (inst.deadline is not None and now >= inst.deadline)
            held = not flush and self._awaits_recordings(inst)
            ready = []
            for marker_id in sorted(inst.markers() - inst.emitted):
                if held:
                    break
                waiting = {
                    c
                    for c in inst.awaited.get(marker_id, ())
                    if not inst.reported(c) and c not in inst.recordings
                }
                if not waiting or expired:
                    ready.append(marker_id)
                    if waiting and not inst.timed_out and not flush:
                        inst.timed_out = True
                        self._counters.timeouts += 1
            if ready or (not inst.published and not inst.markers() and not held):
                self._publish(inst, ready, now)
            # An instant is kept while a camera may still add to it: for one frame interval
            # past its wait (late results are counted, not published twice).
            horizon = inst.started + 2.0 * self._span_s()
            if not flush and (inst.markers() - inst.emitted or now < horizon or held):
                keep.append(inst)
        self._pending = keep

    def _publish(self, inst: Instant, ready: list[int], now: float) -> None:
        markers: list[RobotMarker] = []
        used: list[CameraView] = []
        for marker_id in ready:
            seen = [v.markers[marker_id] for v in inst.views.values() if marker_id in v.markers]
            inst.emitted.add(marker_id)  # first: a marker that cannot be fused is not retried
            try:
                m = combine(marker_id, self._size_of(marker_id), seen, self.config.gate_probability)
            except Exception:
                self._failed("marker %d could not be fused", marker_id)
                continue
            used += [v for v in inst.views.values() if marker_id in v.markers]
            markers.append(m)
            if len(seen) > 1:
                self._counters.fused += 1
            else:
                self._counters.single += 1
            if m.consistent is False:
                self._counters.inconsistent += 1
        views = used or list(inst.views.values())
        inst.published = True
        stamp = max(v.stamp_ns for v in views)
        frame = self.tree.output_frame or ""
        result = RobotResult(frame, stamp, tuple(markers))
        lossless = all(v.lossless for v in views)
        self._send(result, lossless, min(v.arrived for v in views), now)

    def _emit_unmounted(self, result: PairResult, lossless: bool, arrived: float) -> None:
        pair = result.pair
        camera = pair.camera_name
        frame = (
            self.tree.result_frame(camera) if camera in self.tree.cameras else pair.color.frame_id
        )
        stamp = pair.host_stamp_ns
        robot_markers = []
        for m in sorted(result.markers, key=lambda m: m.id):
            cov = m.cov
            if cov is not None and not usable_covariance(cov):
                self._counters.bad_covariance += 1
                cov = None
            robot_markers.append(
                RobotMarker(
                    m.id,
                    m.T_color_marker,
                    cov,
                    self._size_of(m.id),
                    (Contribution(camera, pair.seq, stamp, m.T_color_marker, cov, 1.0),),
                )
            )
        markers = tuple(robot_markers)
        self._counters.unmounted += 1
        self._send(RobotResult(frame, stamp, markers), lossless, arrived, self._clock())

    def _send(self, result: RobotResult, lossless: bool, arrived: float, now: float) -> None:
        self._counters.results_out += 1
        self._counters.latency_ms.add((now - arrived) * 1000.0)
        for out in self.outputs:
            out.put_robot(result, lossless, self._halt)
