"""Each output on its own thread: what a full queue does, failures, status, shutdown."""

from __future__ import annotations

import threading
import time
from dataclasses import replace

import pytest

from retrocam.frames import FramePair
from retrocam.outputs import Output
from retrocam.outputs.worker import OutputWorker, close_all
from retrocam.result import PairResult


class Slow(Output):
    def __init__(self, name: str = "slow", delay_s: float = 0.0) -> None:
        self.name = name
        self.delay_s = delay_s
        self.gate = threading.Event()
        self.gate.set()
        self.seqs: list[int] = []
        self.closed = False

    def write(self, result: PairResult) -> None:
        self.gate.wait()
        time.sleep(self.delay_s)
        self.seqs.append(result.pair.seq)

    def close(self) -> None:
        self.closed = True


def results(pair: FramePair, n: int) -> list[PairResult]:
    return [PairResult(replace(pair, seq=i), (), (), ()) for i in range(n)]


def wait_until_taken(w: OutputWorker) -> None:
    deadline = time.monotonic() + 5
    while w.stats().queued and time.monotonic() < deadline:
        time.sleep(0.001)


@pytest.fixture
def pair(d435_pairs: list[FramePair]) -> FramePair:
    return d435_pairs[0]


def _never_waited(took: list[float]) -> bool:
    """The output is stuck: a put that waited at all would show in most of the puts (each
    takes microseconds), where a stall of the machine (200 ms seen once in CI) shows in
    one."""
    return sorted(took)[len(took) // 2] < 0.005 and sum(t > 0.05 for t in took) <= 1


def test_drop_oldest_never_waits_and_keeps_the_newest(pair: FramePair) -> None:
    out = Slow()
    out.gate.clear()  # the output is stuck
    w = OutputWorker(out, "drop_oldest", 3)
    w.start()
    rs = results(pair, 20)
    w.put(rs[0])
    wait_until_taken(w)
    took = []
    for r in rs[1:]:
        t0 = time.monotonic()
        assert w.put(r, lossless=True)  # even a recording's results are not waited for
        took.append(time.monotonic() - t0)
    assert _never_waited(took)
    out.gate.set()
    assert w.close(5.0)
    s = w.stats()
    # The first result was taken before the stall; the newest three survived.
    assert out.seqs == [0, 17, 18, 19]
    assert (s.written, s.dropped, s.high_water) == (4, 16, 3)
    assert out.closed


def test_block_waits_for_a_recording_and_loses_nothing(pair: FramePair) -> None:
    out = Slow(delay_s=0.005)
    w = OutputWorker(out, "block", 2)
    w.start()
    for r in results(pair, 30):
        assert w.put(r, lossless=True)
    assert w.close(5.0)
    assert out.seqs == list(range(30))
    assert w.stats().dropped == 0 and w.stats().high_water <= 2


def test_block_never_waits_for_a_live_camera(pair: FramePair) -> None:
    out = Slow()
    out.gate.clear()
    w = OutputWorker(out, "block", 2)
    w.start()
    took = []
    for r in results(pair, 10):
        t0 = time.monotonic()
        assert w.put(r, lossless=False)
        took.append(time.monotonic() - t0)
    assert _never_waited(took)
    assert w.stats().dropped >= 7
    out.gate.set()
    w.close(5.0)


def test_a_blocked_put_gives_up_on_stop(pair: FramePair) -> None:
    out = Slow()
    out.gate.clear()
    w = OutputWorker(out, "block", 1)
    w.start()
    rs = results(pair, 3)
    w.put(rs[0], True)
    wait_until_taken(w)  # by the stuck write
    w.put(rs[1], True)  # fills the queue
    stop = threading.Event()
    # The clock starts before the timer (see tests/test_lanes.py): a put that ignored the
    # stop would wait for the stuck output forever.
    t0 = time.monotonic()
    threading.Timer(0.1, stop.set).start()
    assert w.put(rs[2], True, stop) is False
    assert stop.is_set()
    assert 0.09 < time.monotonic() - t0 < 2.0
    out.gate.set()
    w.close(5.0)


def test_a_failing_write_is_counted_and_the_next_one_tried(pair: FramePair) -> None:
    class Full(Slow):
        def write(self, result: PairResult) -> None:
            if result.pair.seq % 2:
                raise OSError("No space left on device")
            super().write(result)

    out = Full()
    w = OutputWorker(out, "block", 8)
    w.start()
    for r in results(pair, 10):
        w.put(r, True)
    w.close(5.0)
    assert out.seqs == [0, 2, 4, 6, 8]
    assert w.stats().failed == 5 and w.stats().written == 5
    assert "No space left" in w.last_error


def test_status_snapshots_do_not_pile_up(pair: FramePair) -> None:
    class Status(Slow):
        takes_status = True

        def __init__(self) -> None:
            super().__init__()
            self.snapshots: list[int] = []

        def write_status(self, snapshot: dict[str, object]) -> None:
            self.snapshots.append(int(snapshot["n"]))  # type: ignore[call-overload]

    out = Status()
    out.gate.clear()
    w = OutputWorker(out, "drop_oldest", 4)
    w.start()
    w.put(results(pair, 1)[0])
    wait_until_taken(w)
    for n in range(50):
        w.put_status({"n": n})
    out.gate.set()
    w.close(5.0)
    assert out.snapshots == [49]  # only the newest was still worth sending
    plain = OutputWorker(Slow(), "drop_oldest", 4)
    plain.put_status({"n": 1})  # an output that takes no status is not handed any
    assert plain.stats().queued == 0


def test_an_output_stuck_at_shutdown_is_abandoned_in_time_and_counted(pair: FramePair) -> None:
    stuck, fine = Slow("stuck"), Slow("fine")
    stuck.gate.clear()
    ws = [OutputWorker(stuck, "block", 8), OutputWorker(fine, "block", 8)]
    for w in ws:
        w.start()
    for r in results(pair, 5):
        for w in ws:
            w.put(r, True)
    t0 = time.monotonic()
    assert close_all(ws, 0.5) is False
    # The 0.5 s deadline plus room for a stall of the machine; waiting for the
    # stuck output instead would never end.
    assert time.monotonic() - t0 < 1.5
    assert fine.seqs == list(range(5)) and fine.closed
    assert ws[0].stats().abandoned == 5  # one in the stuck write, four queued
    stuck.gate.set()


def test_a_slow_output_does_not_slow_another(pair: FramePair) -> None:
    slow, fast = Slow("slow", delay_s=0.05), Slow("fast")
    ws = [OutputWorker(slow, "drop_oldest", 2), OutputWorker(fast, "drop_oldest", 2)]
    for w in ws:
        w.start()
    for r in results(pair, 60):  # 60 results at 300/s: far faster than 'slow' writes
        for w in ws:
            w.put(r)
        time.sleep(1 / 300)
    close_all(ws, 5.0)
    assert fast.seqs == list(range(60))
    assert ws[1].stats().dropped == 0
    assert ws[0].stats().dropped > 30


def test_a_live_camera_never_pushes_a_recordings_results_out_of_a_block_queue(
    pair: FramePair,
) -> None:
    out = Slow()
    out.gate.clear()
    w = OutputWorker(out, "block", 4)
    w.start()
    rec = [PairResult(replace(pair, camera_name="rec", seq=i), (), (), ()) for i in range(5)]
    live = [PairResult(replace(pair, camera_name="live", seq=i), (), (), ()) for i in range(3)]
    w.put(rec[0], lossless=True)
    wait_until_taken(w)  # rec0 is in the stuck write
    for r in rec[1:]:
        assert w.put(r, lossless=True)  # fills the queue: rec1..rec4
    assert w.put(live[0], lossless=False) is False  # no room, and no live result to drop
    out.gate.set()
    w.close(5.0)
    assert out.seqs == [0, 1, 2, 3, 4]
    assert w.stats().dropped_by_camera == {"live": 1}


def test_a_live_result_makes_room_by_dropping_an_older_live_result(pair: FramePair) -> None:
    out = Slow()
    out.gate.clear()
    w = OutputWorker(out, "block", 3)
    w.start()
    first = PairResult(replace(pair, camera_name="rec", seq=99), (), (), ())
    w.put(first, lossless=True)
    wait_until_taken(w)
    w.put(PairResult(replace(pair, camera_name="rec", seq=100), (), (), ()), lossless=True)
    for i in range(4):
        w.put(PairResult(replace(pair, camera_name="live", seq=i), (), (), ()), lossless=False)
    out.gate.set()
    w.close(5.0)
    assert out.seqs == [99, 100, 2, 3]  # the recording's results all written; newest live kept
    assert w.stats().dropped_by_camera == {"live": 2}


def test_a_failed_final_flush_counts_as_a_failure(pair: FramePair) -> None:
    class FullAtFlush(Slow):
        def flush(self) -> None:
            raise OSError("No space left on device")

    w = OutputWorker(FullAtFlush(), "block", 4)
    w.start()
    w.put(results(pair, 1)[0], True)
    w.close(5.0)
    assert w.stats().failed == 1
