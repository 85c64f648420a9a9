"""Fixtures of the live-view tests: processed pairs, a server on a free port, a client."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator

import pytest

from retrocam.frames import FramePair
from retrocam.outputs.foxglove import FoxgloveOptions, FoxgloveOutput
from retrocam.result import PairResult
from tests.conftest import fusing_processor

from .client import FoxgloveClient


@pytest.fixture(scope="session")
def d435_results(d435_pairs: list[FramePair]) -> list[PairResult]:
    proc = fusing_processor()
    return [proc.process(p) for p in d435_pairs]


def start(**options: object) -> FoxgloveOutput:
    """An output on a free port (port 0), so parallel runs never collide."""
    return FoxgloveOutput(FoxgloveOptions(**{"port": 0, **options}))  # type: ignore[arg-type]


@pytest.fixture
def output() -> Iterator[FoxgloveOutput]:
    out = start()
    yield out
    out.close()


def subscribed(out: FoxgloveOutput, first: PairResult, *topics: str) -> FoxgloveClient:
    """A client subscribed to ``topics`` (every advertised topic when none), once the
    camera of ``first`` has been advertised and the server has seen the subscriptions."""
    out.write(first)
    client = FoxgloveClient(out.url)
    cam = first.pair.camera_name
    client.wait_for_topics({f"/{cam}/markers", "/tf_static"})
    names = topics or tuple(client.topics())
    before = out.listener.subscribes
    client.subscribe(*names)
    wait_until(lambda: out.listener.subscribes >= before + len(names))
    return client


def wait_until(predicate: Callable[[], bool], timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError("condition not reached in time")
        time.sleep(0.01)
