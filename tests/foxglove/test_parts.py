"""The live view's small parts: the rate limit, the sent image size, the host check."""

from __future__ import annotations

import pytest

from retrocam.foxglove.images import output_size
from retrocam.foxglove.options import host_problem, is_loopback
from retrocam.foxglove.topics import Rate


def test_the_rate_keeps_its_schedule_through_jitter_and_restarts_after_a_gap() -> None:
    rate = Rate(10.0)
    # 30 Hz frames arriving up to 2 ms early or late: every third is due, none skipped.
    jitter = [0.002, -0.002, 0.001, -0.001, 0.0]
    times = [i / 30 + jitter[i % 5] for i in range(30)]
    assert sum(rate.due(t) for t in times) == 10
    # After a pause longer than a period the next frame is due at once, and the
    # schedule starts from it (no burst to catch up).
    assert rate.due(5.0)
    assert not rate.due(5.05)
    assert rate.due(5.1)


def test_the_sent_size_takes_the_scale_then_the_width_limit() -> None:
    assert output_size(1920, 1080, 1.0, 0) == (1920, 1080)
    assert output_size(1920, 1080, 0.5, 0) == (960, 540)
    assert output_size(1920, 1080, 1.0, 640) == (640, 360)
    assert output_size(1920, 1080, 0.25, 640) == (480, 270)  # already narrower
    assert output_size(10, 10, 0.05, 0) == (1, 1)  # never empty


@pytest.mark.parametrize("host", ["127.0.0.1", "::1", "0.0.0.0", "localhost", "robot.local"])
def test_addresses_and_names_are_hosts(host: str) -> None:
    assert host_problem(host) is None


@pytest.mark.parametrize("host", ["", "ws://robot", "robot:8765", "a b", "-robot"])
def test_urls_and_ports_are_not_hosts(host: str) -> None:
    assert host_problem(host) is not None


def test_loopback_is_told_apart() -> None:
    assert is_loopback("127.0.0.1") and is_loopback("127.0.1.1") and is_loopback("::1")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.5")
