"""Clients that misbehave get an error and change nothing else; the writer never waits for them."""

from __future__ import annotations

import json
import logging
import time

import numpy as np
import pytest

from retrocam.outputs.foxglove import FoxgloveOutput
from retrocam.result import PairResult

from .client import FoxgloveClient
from .conftest import start, subscribed, wait_until
from .raw import StalledClient, frame


def test_malformed_requests_get_an_error_and_the_other_client_goes_on(
    output: FoxgloveOutput, d435_results: list[PairResult]
) -> None:
    cam = d435_results[0].pair.camera_name
    image = f"/{cam}/color/image/compressed"
    with subscribed(output, d435_results[0], image) as good, FoxgloveClient(output.url) as bad:
        bad.wait_for_topics({image})
        for text in (
            "not json{",
            "[1, 2, 3]",
            '{"op": "subscribe"}',
            '{"op": "no such op"}',
            '{"op": "subscribe", "subscriptions": [{"id": 1, "channelId": 999999}]}',
            '{"op": "unsubscribe", "subscriptionIds": [424242]}',
            '{"op": "subscribe", "subscriptions": [{"id": -1, "channelId": "x"}]}',
        ):
            bad.ws.send(text)
        bad.pump(0.5)
        # Each got an error status (level 2), with what was wrong.
        errors = [s for s in bad.statuses if s["level"] == 2]
        assert len(errors) >= 5, bad.statuses
        assert any("999999" in s["message"] for s in errors)
        # The good client still gets every image, and nothing is sent to a channel that
        # nobody subscribed to because of the bad requests.
        for r in d435_results[1:4]:
            output.write(r)
            time.sleep(0.11)  # the image rate is 10 Hz
        good.recv_until({image: 3})
    assert output.sent.get("color_image") == 3
    assert "ir_image" not in output.sent


def test_hundreds_of_subscribes_and_unsubscribes_leave_the_subscriptions_exact(
    output: FoxgloveOutput, d435_results: list[PairResult]
) -> None:
    cam = d435_results[0].pair.camera_name
    image = f"/{cam}/color/image/compressed"
    output.write(d435_results[0])
    with FoxgloveClient(output.url) as churn:
        churn.wait_for_topics({image})
        cid = churn.topics()[image].id
        for i in range(300):
            churn.ws.send(
                json.dumps({"op": "subscribe", "subscriptions": [{"id": i, "channelId": cid}]})
            )
            churn.ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": [i]}))
        churn.pump(1.0)
        wait_until(lambda: output.listener.subscribes >= 300)
        # All unsubscribed: the channel has no sink and a write costs nothing again.
        output.sent.clear()
        output.write(d435_results[1])
        assert output.sent == {}
        # And a last subscribe works as the first did.
        churn.subscribe(image)
        wait_until(lambda: output.listener.subscribes >= 301)
        output.write(d435_results[2])
        churn.recv_until({image: 1})


def test_a_client_that_never_reads_does_not_slow_the_writer(d435_results: list[PairResult]) -> None:
    # Every write encodes both images: the rate limit is far above the write rate.
    out = start(image_rate_hz=1000.0, client_backlog=16)
    cam = d435_results[0].pair.camera_name

    def writes(n: int, good: FoxgloveClient) -> np.ndarray:
        ms = []
        for i in range(n):
            t0 = time.perf_counter()
            out.write(d435_results[i % len(d435_results)])
            ms.append((time.perf_counter() - t0) * 1000)
            if i % 10 == 0:
                good.pump(0.01)  # the good client reads as it goes
        return np.array(ms)

    try:
        with subscribed(out, d435_results[0]) as good:
            alone = writes(60, good)
            ids = [c.id for c in good.channels.values()]
            stalled = StalledClient(out.port, ids)
            wait_until(lambda: out.listener.subscribes >= 2 * len(ids))
            beside = writes(120, good)  # its 4 KiB window is full after the first frames
            # The good client gets images all along, and the newest one last (a backlog
            # that overflows drops its oldest).
            good.recv_until({f"/{cam}/color/image/compressed": 100}, timeout=20)
            good.pump(1.0)
            last = good.messages(f"/{cam}/color/image/compressed")[-1].message["timestamp"]
            stalled.close()
    finally:
        out.close()
    # A writer that waited for the stalled client would stop for good once its window
    # is full; this one goes on at what encoding costs (the machine is shared, so the
    # bound is loose: three times the time without the stalled client, plus 5 ms).
    newest = d435_results[119 % len(d435_results)].pair.host_stamp_ns
    assert last["seconds"] * 1_000_000_000 + last.get("nanos", 0) == newest
    assert np.median(beside[-60:]) < 3 * np.median(alone) + 5, (alone, beside)
    assert np.percentile(beside, 90) < 3 * np.percentile(alone, 90) + 5, (alone, beside)


def test_a_truncated_frame_and_a_binary_garbage_frame_change_nothing(
    output: FoxgloveOutput, d435_results: list[PairResult]
) -> None:
    cam = d435_results[0].pair.camera_name
    markers = f"/{cam}/markers"
    with subscribed(output, d435_results[0], markers) as good:
        garbage = StalledClient(output.port, [])
        garbage.sock.sendall(frame(b"\xff\x00\x13\x37garbage", opcode=0x2))
        garbage.sock.sendall(frame(b'{"op": "subscribe", "subscr')[:-5])  # cut mid-frame
        garbage.close()
        for r in d435_results[1:3]:
            output.write(r)
        good.recv_until({markers: 2})


def test_a_flood_of_bad_requests_is_not_a_flood_of_log_lines(
    output: FoxgloveOutput, caplog: pytest.LogCaptureFixture
) -> None:
    from retrocam.foxglove.logs import BURST, limit_client_logs

    limit = limit_client_logs()
    # A fresh window (the limit is the process's; an earlier test's lines may have
    # started one that would end mid-flood and let another BURST through).
    with limit._lock:
        limit._start, limit._passed = time.monotonic(), 0
    before = limit.suppressed
    caplog.set_level(logging.INFO)
    # The server answers each bad request with a status message. A client that never
    # reads its replies is dropped as too slow once they fill the SDK's backlog (which
    # under load happened mid-flood, at no fixed count), so this one reads them as it
    # goes: all 200 requests reach the server, and the count is exact.
    sent = 0
    with FoxgloveClient(output.url) as flood:
        for _ in range(10):
            for _ in range(20):
                flood.ws.send("{not json")
            sent += 20
            deadline = time.monotonic() + 10.0
            while len([st for st in flood.statuses if st["level"] == 2]) < sent:
                assert time.monotonic() < deadline, (sent, len(flood.statuses))
                flood.pump(0.05)
    wait_until(lambda: limit.suppressed - before >= sent - BURST, timeout=10.0)
    # All but BURST of the requests' lines counted, and the one or two the client's
    # leaving makes ("Connection closed by client") on the same limit.
    assert sent - BURST <= limit.suppressed - before <= sent - BURST + 2
    about_requests = [r for r in caplog.records if "Invalid message" in r.getMessage()]
    assert len(about_requests) <= BURST
