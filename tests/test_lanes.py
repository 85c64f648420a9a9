"""Bounded lanes: what a full lane does, fairness, ordinals, completion."""

from __future__ import annotations

import threading
import time

import pytest

from retrocam.pipeline.lanes import LaneQueues


def test_drop_oldest_never_waits_and_counts() -> None:
    q: LaneQueues[int] = LaneQueues()
    q.add_lane("cam", 3, "drop_oldest")
    took = []
    for i in range(10):
        t0 = time.monotonic()
        assert q.put("cam", i)
        took.append(time.monotonic() - t0)
    # Nothing consumes: a put that waited at all would show in most of them (each takes
    # microseconds), where a stall of the machine (200 ms seen once in CI) shows in one.
    assert sorted(took)[len(took) // 2] < 0.005
    assert sum(t > 0.05 for t in took) <= 1
    st = q.stats("cam")
    assert (st.put, st.dropped, st.high_water) == (10, 7, 3)
    got = [q.get(0.0) for _ in range(3)]
    assert [g[2] for g in got if g] == [7, 8, 9]  # the newest survive, in order
    assert [g[1] for g in got if g] == [0, 1, 2]  # ordinals count what was taken


def test_block_waits_for_room_and_loses_nothing() -> None:
    q: LaneQueues[int] = LaneQueues()
    q.add_lane("rec", 2, "block")
    taken: list[int] = []

    def consumer() -> None:
        while len(taken) < 20:
            got = q.get(1.0)
            if got:
                taken.append(got[2])
                q.done("rec")
                time.sleep(0.001)

    t = threading.Thread(target=consumer)
    t.start()
    for i in range(20):
        assert q.put("rec", i)
    t.join(5)
    assert taken == list(range(20))
    assert q.stats("rec").dropped == 0
    assert q.stats("rec").high_water <= 2


def test_blocked_put_gives_up_on_stop() -> None:
    q: LaneQueues[int] = LaneQueues()
    q.add_lane("rec", 1, "block")
    q.put("rec", 0)
    stop = threading.Event()
    # The clock starts before the timer, so that however the machine stalls the put is
    # seen to wait for the stop; one that ignored it would wait forever.
    t0 = time.monotonic()
    threading.Timer(0.1, stop.set).start()
    assert q.put("rec", 1, stop) is False
    assert stop.is_set()
    assert 0.09 < time.monotonic() - t0 < 2.0


def test_oldest_head_is_served_first_across_lanes() -> None:
    q: LaneQueues[str] = LaneQueues()
    q.add_lane("a", 5, "block")
    q.add_lane("b", 5, "block")
    q.put("a", "a0")
    time.sleep(0.002)
    q.put("b", "b0")
    time.sleep(0.002)
    q.put("a", "a1")
    order = []
    while (got := q.get(0.0)) is not None:
        order.append(got[2])
    assert order == ["a0", "b0", "a1"]


def test_finished_waits_for_done() -> None:
    q: LaneQueues[int] = LaneQueues()
    q.add_lane("x", 2, "block")
    q.put("x", 1)
    q.close("x")
    assert not q.finished()
    assert q.get(0.0) is not None
    assert not q.finished()  # taken but not done
    q.done("x")
    assert q.finished()
    assert q.put("x", 2) is False  # closed


def test_get_times_out() -> None:
    q: LaneQueues[int] = LaneQueues()
    q.add_lane("x", 1, "block")
    t0 = time.monotonic()
    assert q.get(0.05) is None
    assert time.monotonic() - t0 >= 0.04
    with pytest.raises(ValueError, match="at least one"):
        q.add_lane("y", 0, "block")


def test_a_serial_lane_hands_out_its_next_item_once_the_last_is_detected() -> None:
    q: LaneQueues[int] = LaneQueues()
    q.add_lane("rec", 4, "block", serial=True)
    q.add_lane("live", 4, "drop_oldest")
    for i in range(3):
        q.put("rec", i)
        q.put("live", i)
    first = q.get(0.0)
    assert first is not None and first[0] == "rec"
    # While item 0 is detected, the serial lane hands out nothing; the other lane does.
    others = [q.get(0.0) for _ in range(3)]
    assert [g[0] for g in others if g] == ["live"] * 3
    assert q.get(0.0) is None
    q.detected("rec")  # detected, not yet delivered: the next one may go
    nxt = q.get(0.0)
    assert nxt is not None and (nxt[0], nxt[2]) == ("rec", 1)
