"""Control on the camera's own thread: commands, replies while reconnecting, published status."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import pytest

from retrocam.backends import registry
from retrocam.config import parse_config
from retrocam.control import ControlError
from retrocam.daemon import Daemon
from retrocam.daemon.commands import CommandQueue
from retrocam.errors import RetrocamError
from tests.conftest import REPO


def test_a_command_runs_on_the_thread_that_runs_pending() -> None:
    q = CommandQueue("front")
    q.accept()
    ran_on: list[str] = []

    def camera_thread() -> None:
        deadline = time.monotonic() + 2
        while time.monotonic() < deadline and not ran_on:
            q.run_pending()
            time.sleep(0.005)

    t = threading.Thread(target=camera_thread, name="camera")
    t.start()
    assert q.call(lambda: ran_on.append(threading.current_thread().name) or 42, 2.0) == 42
    t.join()
    assert ran_on == ["camera"]


def test_a_command_is_refused_with_the_reason_and_waiting_ones_fail() -> None:
    q = CommandQueue("front")
    with pytest.raises(ControlError, match="'front' is opening"):
        q.call(lambda: 1, 1.0)
    q.accept()
    errors: list[BaseException] = []

    def caller() -> None:
        try:
            q.call(lambda: 1, 5.0)
        except ControlError as exc:
            errors.append(exc)

    t = threading.Thread(target=caller)
    t.start()
    time.sleep(0.1)  # the command waits: nobody runs pending
    t0 = time.monotonic()
    q.refuse("is reconnecting")
    t.join(2)
    assert time.monotonic() - t0 < 0.5  # answered at once, not after its timeout
    assert [str(e) for e in errors] == ["camera 'front' is reconnecting"]
    with pytest.raises(ControlError, match="is reconnecting"):
        q.call(lambda: 1, 1.0)


def test_a_command_nobody_runs_times_out_and_is_never_run_later() -> None:
    q = CommandQueue("front")
    q.accept()
    ran: list[int] = []
    t0 = time.monotonic()
    with pytest.raises(ControlError, match="did not answer within 0.2 s"):
        q.call(lambda: ran.append(1), 0.2)
    assert 0.15 < time.monotonic() - t0 < 1.0
    assert q.run_pending() == 0  # the caller gave up: the device is not touched afterwards
    assert ran == []


def test_an_error_on_the_camera_thread_reaches_the_caller() -> None:
    q = CommandQueue("front")
    q.accept()

    def boom() -> None:
        raise RetrocamError("the device refused")

    t = threading.Timer(0.05, q.run_pending)
    t.start()
    with pytest.raises(RetrocamError, match="the device refused"):
        q.call(boom, 2.0)


@pytest.fixture
def guarded(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    from tests.backends.flaky import FlakyCamera, GuardedCamera

    monkeypatch.setitem(registry.BUILTIN, "guarded", "tests.backends.flaky:GuardedCamera")
    FlakyCamera.opens.clear()
    FlakyCamera.failed_opens.clear()
    GuardedCamera.violations.clear()
    yield
    GuardedCamera.violations.clear()


class RunningDaemon(Daemon):
    thread: threading.Thread


def start_flaky_daemon(lose_after: int, fail_opens: int) -> RunningDaemon:
    """A daemon running a guarded camera at 30 fps that is lost every ``lose_after`` pairs."""
    front = {"backend": "guarded", "preset": "d435", "fps": 30, "speed": 1.0}
    cfg = parse_config(
        {
            "cameras": {"front": {**front, "lose_after": lose_after, "fail_opens": fail_opens}},
            "markers": {"sizes_m": {23: 0.10}},
            "outputs": [{"jsonl": "/dev/null"}],
            "daemon": {"reconnect_initial_s": 0.02, "reconnect_max_s": 0.05},
        },
        "test",
        REPO,
    )
    d = RunningDaemon(cfg)
    d.thread = threading.Thread(target=d.run, daemon=True)
    d.thread.start()
    assert d.ready.wait(10)
    return d


def test_emitter_requests_during_reconnects_all_get_replies_and_never_hit_a_closed_device(
    guarded: None,
) -> None:
    from tests.backends.flaky import GuardedCamera

    # The camera is lost every 4 pairs and its next open fails once, so it spends much
    # of the time closed; requests come from four threads meanwhile, as Zenoh's would.
    d = start_flaky_daemon(lose_after=4, fail_opens=1)
    runner = d.thread
    replies: list[str] = []
    unexpected: list[BaseException] = []
    lock = threading.Lock()

    deadline = time.monotonic() + 30

    def client(k: int) -> None:
        i = 0
        # At least 40 requests each, and on until the camera has reconnected 3 times.
        while i < 40 or (d.runners["front"].reconnects < 3 and time.monotonic() < deadline):
            i += 1
            try:
                if (i + k) % 2:
                    state = d.set_emitter("front", ("off", "on", "interleaved")[i % 3], 90.0)
                else:
                    state = d.get_emitter("front")
                assert state["camera"] == "front" and state["mode"] in ("off", "on", "interleaved")
                kind = "ok"
            except ControlError as exc:
                kind = (
                    "refused"
                    if "reconnecting" in str(exc) or "is opening" in str(exc)
                    else str(exc)
                )
            except BaseException as exc:  # anything else is a bug
                with lock:
                    unexpected.append(exc)
                kind = "bug"
            with lock:
                replies.append(kind)
            time.sleep(0.003)

    clients = [threading.Thread(target=client, args=(k,)) for k in range(4)]
    for c in clients:
        c.start()
    for c in clients:
        c.join(60)
    reconnects = d.runners["front"].reconnects
    d.request_stop()
    runner.join(5)
    assert not runner.is_alive()
    assert unexpected == []
    assert len(replies) >= 160  # every request got a reply
    assert "bug" not in replies
    assert set(replies) <= {"ok", "refused"}, set(replies)
    assert replies.count("ok") > 0 and replies.count("refused") > 0
    assert reconnects >= 3  # it really reconnected in a loop meanwhile
    assert GuardedCamera.violations == []


def test_status_numbers_never_go_backwards_across_reconnects(guarded: None) -> None:
    d = start_flaky_daemon(lose_after=3, fail_opens=0)
    runner = d.thread
    seen: list[dict[str, object]] = []
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and d.runners["front"].reconnects < 4:
        seen.append(d.camera_status("front"))
        time.sleep(0.01)
    d.request_stop()
    runner.join(5)
    assert d.runners["front"].reconnects >= 4
    run_keys = ("pairs_in", "timeouts", "unpaired", "reconnects", "processed", "dropped")
    for key in run_keys:
        values = [s[key] for s in seen]
        assert values == sorted(values), key  # run totals only ever grow
    assert seen[-1]["pairs_in"] > 3  # more than one open's worth
    opens = [s["since_open"]["pairs"] for s in seen]  # type: ignore[index]
    assert max(opens) <= 3 and min(opens) == 0  # the per-open count restarts with each open


def test_status_has_exactly_the_contracts_keys_and_the_statistics_record(guarded: None) -> None:
    from dataclasses import fields

    from retrocam.contract import STATUS_CAMERA_KEYS, STATUS_KEYS
    from retrocam.daemon import CameraStatistics

    d = start_flaky_daemon(lose_after=1000, fail_opens=0)
    try:
        status = d.status()
    finally:
        d.request_stop()
        d.thread.join(5)
    assert tuple(status) == STATUS_KEYS
    cam = status["cameras"]["front"]
    assert set(cam) == set(STATUS_CAMERA_KEYS)
    # The statistics record appears unchanged: every field under its own name.
    assert {f.name for f in fields(CameraStatistics)} <= set(cam)
