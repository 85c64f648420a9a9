"""Fault injection: signals in any order at random moments, stalled and dying outputs, and a
control endpoint flooded by malformed and concurrent requests. Never a traceback, exit
statuses as documented (docs/user-guide.md), and the daemon goes on where it must.

Each case runs a real daemon (a subprocess for signals, in-process for the rest) on
synthetic or replayed cameras; hypothesis draws the signal sequences (derandomised in CI).
"""

from __future__ import annotations

import json
import signal
import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from retrocam.config import parse_config
from retrocam.daemon import Daemon
from retrocam.outputs import Output
from retrocam.result import PairResult
from tests.conftest import FAKES, REPO
from tests.test_daemon_faults import start

SIGNALS = {"HUP": signal.SIGHUP, "TERM": signal.SIGTERM, "INT": signal.SIGINT}


@settings(
    max_examples=6,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(
    st.lists(
        st.tuples(st.sampled_from(sorted(SIGNALS)), st.floats(0.0, 0.3)),
        min_size=1,
        max_size=5,
    )
)
def test_signals_in_any_order_end_cleanly(
    tmp_path_factory: pytest.TempPathFactory, sequence: list[tuple[str, float]]
) -> None:
    tmp = tmp_path_factory.mktemp("signals")
    cfg = tmp / "robot.yaml"
    cfg.write_text(
        "cameras:\n"
        f"  rec: {{backend: replay, source: {FAKES / 'd435.mcap'}, loop: true}}\n"
        f"outputs: [{{jsonl: {tmp / 'p.jsonl'}}}]\n"
    )
    proc = start(cfg)
    assert proc.stderr is not None
    try:
        deadline = time.monotonic() + 30
        while "opened" not in proc.stderr.readline():
            assert time.monotonic() < deadline, "the daemon did not start"
        stop_sent = None
        for name, gap in sequence:
            time.sleep(gap)
            if proc.poll() is not None:
                break
            proc.send_signal(SIGNALS[name])
            if name != "HUP" and stop_sent is None:
                stop_sent = time.monotonic()
        if stop_sent is None:  # only reloads: the daemon must still be running
            time.sleep(0.5)
            assert proc.poll() is None, proc.stderr.read()
            stop_sent = time.monotonic()
            proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=15)
        elapsed = time.monotonic() - stop_sent
    finally:
        proc.kill()
    assert proc.returncode == 0, (sequence, err)
    assert elapsed < 2.5, (sequence, elapsed)  # the stop budget, plus the process's exit
    assert "Traceback" not in err, err


class Dying(Output):
    """An output that stalls now and then and raises on some writes."""

    name = "dying"

    def __init__(self) -> None:
        self.n = 0

    def write(self, result: PairResult) -> None:
        self.n += 1
        if self.n % 7 == 0:
            msg = "the disk went away"
            raise OSError(msg)
        if self.n % 5 == 0:
            time.sleep(0.3)


class Count(Output):
    name = "count"

    def __init__(self) -> None:
        self.seqs: list[tuple[str, int]] = []

    def write(self, result: PairResult) -> None:
        self.seqs.append((result.pair.camera_name, result.pair.seq))


def test_outputs_that_stall_and_fail_cost_nothing_but_their_own_results() -> None:
    cfg = parse_config(
        {
            "cameras": {
                "a": {"backend": "replay", "source": str(FAKES / "d435.mcap"), "speed": 0},
                "b": {"backend": "replay", "source": str(FAKES / "kinect2.mcap"), "speed": 0},
            },
            "markers": {"sizes_m": {23: 0.10}},
        },
        "test",
        REPO,
    )
    dying, count = Dying(), Count()
    d = Daemon(cfg, outputs=[dying, count])
    assert d.run() == 1  # the failed writes fail the run, as a full disk does
    assert d.pipeline is not None
    # Every result reached the healthy output, in order per camera.
    assert [s for c, s in count.seqs if c == "a"] == list(range(16))
    assert [s for c, s in count.seqs if c == "b"] == list(range(10))
    stats = d.pipeline.output_stats()
    assert stats["dying"].failed == 26 // 7 and stats["dying"].written == 26 - 26 // 7


@pytest.fixture
def zenoh_daemon() -> Iterator[tuple[Daemon, int]]:
    from tests.test_zenoh import daemon_on_zenoh

    front = {"backend": "synthetic", "preset": "d435", "fps": 10}
    side = {"backend": "replay", "source": str(FAKES / "kinect2.mcap"), "loop": True}
    with daemon_on_zenoh({"front": front, "side": side}) as running:
        yield running


MALFORMED: list[tuple[str, bytes | None]] = [
    ("retrocam/front/emitter", b"not json"),
    ("retrocam/front/emitter", b"[1, 2]"),
    ("retrocam/front/emitter", json.dumps({"mode": "on", "laser_power_mw": [1]}).encode()),
    ("retrocam/front/emitter", json.dumps({"mode": "sideways"}).encode()),
    ("retrocam/front/emitter", b"[" * 2000 + b"]" * 2000),
    ("retrocam/front/emitter", b"x" * 10_000),
    ("retrocam/front/emitter?mode=on;laser_power_mw=nan", None),
    ("retrocam/nope/emitter", None),
    ("retrocam/side/emitter?mode=on", None),
    ("retrocam/front/status", None),
    ("retrocam/status", None),
    ("retrocam/front/emitter", None),
]


def test_a_flood_of_malformed_and_concurrent_requests_gets_replies_and_no_traceback(
    zenoh_daemon: tuple[Daemon, int], caplog: pytest.LogCaptureFixture
) -> None:
    from tests.test_zenoh import client

    d, port = zenoh_daemon
    user = client(port)
    time.sleep(0.5)
    answered: list[bool] = []
    lock = threading.Lock()

    def ask(selector: str, payload: bytes | None) -> None:
        kwargs: dict[str, Any] = {"timeout": 10.0}
        if payload is not None:
            kwargs["payload"] = payload
        replies = list(user.get(selector, **kwargs))
        with lock:
            answered.append(bool(replies))

    requests = MALFORMED * 25  # 300 requests, all at once
    threads = [threading.Thread(target=ask, args=r) for r in requests]
    try:
        for t in threads:
            t.start()
        for t in threads:
            t.join(30)
    finally:
        user.close()
    assert len(answered) == len(requests) and all(answered)  # every request got a reply
    assert "Traceback" not in caplog.text
    assert d.runners["front"].state == "streaming"  # and the daemon went on
    assert d.camera_status("front")["processed"] > 0
