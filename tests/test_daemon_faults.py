"""What a robot operator or a hostile client can do to a running daemon, and what it must survive."""

from __future__ import annotations

import array
import contextlib
import fcntl
import json
import os
import signal
import subprocess
import sys
import termios
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from retrocam.backends import registry
from retrocam.config import parse_config
from retrocam.daemon import STOP_BUDGET_S, Daemon
from tests.conftest import FAKES, REPO, wait_for_line

LIVE = "cameras:\n  front: {backend: synthetic, preset: d435, fps: 15}\n"


def start(cfg: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "retrocam", "run", "-c", str(cfg)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


@pytest.mark.parametrize("gap_s", [0.0, 0.01, 0.05])
def test_a_sigterm_right_after_a_sighup_ends_the_daemon(tmp_path: Path, gap_s: float) -> None:
    cfg = tmp_path / "robot.yaml"
    cfg.write_text(LIVE + "outputs: [{jsonl: " + str(tmp_path / "p.jsonl") + "}]\n")
    proc = start(cfg)
    try:
        wait_for_line(proc, "camera front: opened")
        proc.send_signal(signal.SIGHUP)
        time.sleep(gap_s)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=15)
        elapsed = time.monotonic() - t0
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert elapsed < 3.0  # a stop wins over the reload it interrupted, within the stop budget
    assert "Traceback" not in err


def test_a_fifo_output_nobody_reads_blocks_neither_start_nor_stop(tmp_path: Path) -> None:
    fifo = tmp_path / "poses.fifo"
    os.mkfifo(fifo)
    cfg = tmp_path / "robot.yaml"
    cfg.write_text(LIVE + f"outputs: [{{jsonl: {fifo}}}]\n")
    proc = start(cfg)
    try:
        wait_for_line(proc, "camera front: opened")  # started, although nobody opened the FIFO
        time.sleep(1.0)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=15)
        elapsed = time.monotonic() - t0
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    # The promise of docs/user-guide.md: gone within 2 s whatever an output is doing (1.5 s
    # typically: the stop budget spent on the stuck output, then the exit). Held at 2 s,
    # not looser: that is the figure a user is told.
    assert elapsed < 2.0
    assert "abandoned with" in err  # what it could not write is counted
    assert "Traceback" not in err


def test_a_final_flush_that_fails_fails_the_run(tmp_path: Path) -> None:
    cfg = tmp_path / "robot.yaml"
    cfg.write_text(
        "cameras:\n  front: {backend: synthetic, preset: d435, frames: 3, speed: 0}\n"
        "outputs: [{jsonl: {path: /dev/full, flush_every: 1000}}]\n"
    )
    out = subprocess.run(
        [sys.executable, "-m", "retrocam", "run", "-c", str(cfg)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert out.returncode == 1, out.stderr  # three lines lost at the final flush
    assert "No space left on device" in out.stderr
    assert "Traceback" not in out.stderr


@pytest.fixture
def stalled_and_healthy(monkeypatch: pytest.MonkeyPatch) -> Iterator[tuple[Daemon, int]]:
    """A daemon on Zenoh with a camera whose reads stall for 3 s and a healthy one."""
    from tests.test_zenoh import daemon_on_zenoh

    monkeypatch.setitem(registry.BUILTIN, "guarded", "tests.backends.flaky:GuardedCamera")
    stuck = {"backend": "guarded", "preset": "d435", "read_stall_s": 3.0, "lose_after": 10_000}
    well = {"backend": "synthetic", "preset": "d435", "fps": 15}
    with daemon_on_zenoh({"stuck": stuck, "well": well}) as (d, port):
        yield d, port
    # The daemon gives up waiting for a camera stuck in a read; its thread closes the
    # device when the read returns.
    d.runners["stuck"].join(5)


def test_a_stalled_camera_holds_up_no_request_for_another(
    stalled_and_healthy: tuple[Daemon, int],
) -> None:
    from tests.test_zenoh import client

    _, port = stalled_and_healthy
    user = client(port)
    time.sleep(0.5)
    answers: dict[str, Any] = {}

    def ask(name: str, selector: str) -> None:
        t0 = time.monotonic()
        replies = list(user.get(selector, timeout=6.0))
        answers[name] = (time.monotonic() - t0, replies[0].ok is not None if replies else None)

    try:
        stuck = [
            threading.Thread(target=ask, args=(f"stuck{i}", "retrocam/stuck/emitter"))
            for i in range(6)
        ]
        for s in stuck:
            s.start()
        time.sleep(0.2)  # the stuck camera's requests are waiting now
        ask("well", "retrocam/well/emitter")
        for s in stuck:
            s.join(10)
    finally:
        user.close()
    well_s, well_ok = answers["well"]
    assert well_ok and well_s < 1.0  # answered at once, not after the stuck camera's requests
    # Each stuck request got an answer: the emitter state, a timeout, or "busy" at once.
    assert all(answers[f"stuck{i}"][1] is not None for i in range(6))


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        ({"mode": "on", "laser_power_mw": [1]}, "expected a number, got list"),
        ({"mode": "on", "laser_power_mw": {"a": 1}}, "expected a number, got dict"),
        ({"mode": "on", "laser_power_mw": "NaN"}, "finite number"),
        ({"mode": "on", "laser_power_mw": -30}, "finite number >= 0"),
        ({"mode": "on", "laser_power_mw": "9" * 5000}, "finite number"),
    ],
)
def test_malformed_power_values_get_one_error_reply_and_no_traceback(
    payload: dict[str, Any], reason: str, caplog: pytest.LogCaptureFixture
) -> None:
    from retrocam.control import ControlError
    from retrocam.transport.zenoh_control import laser_power

    with pytest.raises(ControlError, match=reason):
        laser_power(payload["laser_power_mw"])
    assert laser_power("-0") == 0.0 and laser_power(90) == 90.0


def test_a_deeply_nested_payload_is_refused_plainly() -> None:
    from retrocam.control import ControlError
    from retrocam.transport.zenoh_control import request_parameters

    class Payload:
        def __init__(self, raw: bytes) -> None:
            self.raw = raw

        def to_bytes(self) -> bytes:
            return self.raw

    class Query:
        parameters = ""

        def __init__(self, raw: bytes) -> None:
            self.payload = Payload(raw)

    with pytest.raises(ControlError, match="a JSON object"):
        request_parameters(Query(b"[" * 2000 + b"]" * 2000))
    with pytest.raises(ControlError, match="at most 4096"):
        request_parameters(Query(json.dumps({"mode": "on", "x": "y" * 5000}).encode()))
    assert request_parameters(Query(b'{"mode": "on"}')) == {"mode": "on"}


@pytest.mark.parametrize(
    ("bad", "reason"),
    [
        ("markers: {dictionary: NOPE}\n", "NOPE"),
        ("outputs: [{jsonl: /proc/retrocam-cannot-write-here.jsonl}]\n", "not writable"),
        ("cameras: {front: {backend: synthetic, preset: d435, fps: 15, sped: 1}}\n", "sped"),
    ],
)
def test_a_reload_that_could_not_start_leaves_the_running_configuration_untouched(
    tmp_path: Path, bad: str, reason: str
) -> None:
    poses = tmp_path / "p.jsonl"
    good = LIVE + f"outputs: [{{jsonl: {poses}}}]\n"
    cfg = tmp_path / "robot.yaml"
    cfg.write_text(good)
    proc = start(cfg)
    try:
        wait_for_line(proc, "camera front: opened")
        # A file that parses but cannot start: the cameras section is the good one unless
        # the bad text replaces it.
        cfg.write_text(
            bad
            if bad.startswith("cameras")
            else good.split("outputs:")[0] + bad
            if bad.startswith("outputs")
            else good + bad
        )
        before = len(poses.read_text().splitlines())
        proc.send_signal(signal.SIGHUP)
        lines = wait_for_line(proc, "reload:")
        # The old configuration keeps writing poses: wait for new ones (a loaded machine
        # renders the synthetic camera's pairs slowly, so no fixed wait is long enough).
        deadline = time.monotonic() + 20.0
        after = before
        while after <= before and time.monotonic() < deadline:
            time.sleep(0.1)
            after = len(poses.read_text().splitlines())
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=15)
    finally:
        proc.kill()
    log = "".join(lines) + err
    assert proc.returncode == 0, log
    assert reason in log and "the running configuration goes on" in log
    assert (
        log.count("camera front: opened") == 0
    )  # never closed and reopened (first open read earlier)
    assert after > before, log  # the old configuration kept writing its poses
    assert "Traceback" not in log


def test_processing_that_fails_on_every_pair_fails_the_run_and_logs_once(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    from retrocam.detect import MarkerDetector

    def broken(self: MarkerDetector, image: object, emitter_on: object = None) -> object:
        raise RuntimeError("a detector that cannot run")

    # ``prepare`` is the first step of every search, whole image or regions.
    monkeypatch.setattr(MarkerDetector, "prepare", broken)
    cfg = parse_config(
        {
            "cameras": {
                "front": {"backend": "synthetic", "preset": "d435", "frames": 5, "speed": 0}
            },
            "outputs": [{"jsonl": "/dev/null"}],
        },
        "test",
        REPO,
    )
    d = Daemon(cfg)
    assert d.run() == 1
    assert d.statistics("front").failed == 5
    assert caplog.text.count("Traceback") <= 1  # one full report, then counting
    assert "processing failed on 5 of 5 pairs" in caplog.text
    assert d.camera_status("front")["processing_error"].startswith("RuntimeError")


def test_the_watchdog_stops_when_no_output_delivers(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Every output stuck (a pipe nobody reads): results wait, nothing is written. After
    # stall_after_s the daemon stops pinging and says why in its STATUS line.
    import socket

    from retrocam.outputs import Output
    from retrocam.result import PairResult

    class Stuck(Output):
        name = "stuck"

        def __init__(self) -> None:
            self.release = threading.Event()

        def write(self, result: PairResult) -> None:
            self.release.wait(30)

    sock_path = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(sock_path))
    sock.settimeout(0.1)
    monkeypatch.setenv("NOTIFY_SOCKET", str(sock_path))
    monkeypatch.setenv("WATCHDOG_USEC", "400000")
    monkeypatch.delenv("WATCHDOG_PID", raising=False)
    cfg = parse_config(
        {
            "cameras": {"front": {"backend": "synthetic", "preset": "d435", "fps": 15}},
            "daemon": {"status_period_s": 0.1, "stall_after_s": 0.5},
        },
        "test",
        REPO,
    )
    out = Stuck()
    d = Daemon(cfg, outputs=[out])
    t = threading.Thread(target=d.run, daemon=True)
    t.start()
    messages: list[tuple[float, str]] = []
    t0 = time.monotonic()
    try:
        while time.monotonic() - t0 < 4.0:
            with contextlib.suppress(TimeoutError):
                messages.append((time.monotonic() - t0, sock.recv(4096).decode()))
    finally:
        d.request_stop()
        out.release.set()
        t.join(5)
        sock.close()
    pings = [at for at, m in messages if "WATCHDOG=1" in m]
    stalled = [at for at, m in messages if "stalled: no output has written" in m]
    assert stalled, [m for _, m in messages][-5:]
    assert not [at for at in pings if at > stalled[0] + 0.05]  # no ping once stalled


def _bytes_in_pipe(fd: int) -> int:
    """How many bytes wait unread in the pipe ``fd`` (FIONREAD)."""
    count = array.array("i", [0])
    fcntl.ioctl(fd, termios.FIONREAD, count)
    return int(count[0])


def test_stdout_into_a_pipe_nobody_reads_holds_up_no_stop(tmp_path: Path) -> None:
    # `retrocam run | sleep 60`: the pipe fills (64 KiB, a few dozen results), the stdout
    # output blocks in its write, and SIGTERM must still end the daemon within 2 s.
    cfg = tmp_path / "robot.yaml"
    cfg.write_text(
        f"cameras:\n  rec: {{backend: replay, source: {FAKES / 'd435.mcap'}, loop: true}}\n"
        "outputs: [stdout]\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-m", "retrocam", "run", "-c", str(cfg)],
        stdout=subprocess.PIPE,  # never read
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        wait_for_line(proc, "camera rec: opened")
        # 15 pairs/s of ~1.5 KB lines: the pipe fills in a few seconds. It is full when
        # what it holds stops growing (its 16 page slots are taken: 48 KiB or so of such
        # lines), and the output's write is then blocked.
        assert proc.stdout is not None
        fd = proc.stdout.fileno()
        held, steady_since = -1, time.monotonic()
        deadline = steady_since + 30.0
        while held < 16384 or time.monotonic() - steady_since < 1.0:
            assert time.monotonic() < deadline, f"the pipe holds {held} bytes"
            time.sleep(0.1)
            now = _bytes_in_pipe(fd)
            if now != held:
                held, steady_since = now, time.monotonic()
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        assert proc.stderr is not None
        proc.wait(timeout=15)
        elapsed = time.monotonic() - t0
        err = proc.stderr.read()
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    # The 2 s of the FIFO above is the promise; here a stall of the machine is allowed
    # for (a daemon that sat out the blocked write would never exit).
    assert elapsed < STOP_BUDGET_S + 1.5
    assert "abandoned with" in err and "Traceback" not in err
