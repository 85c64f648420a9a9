"""The daemon as a service: recording that survives SIGTERM and SIGKILL, rotation,
systemd notifications, SIGHUP reload, and the example configurations."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from retrocam.backends.replay import ReplayCamera
from retrocam.config import load_config
from retrocam.outputs.record import RecordOptions, RecordOutput
from retrocam.recording import RecordingReader
from retrocam.recording.recover import is_unfinished
from tests.conftest import REPO, wait_for_line, wait_until

CONFIG = """\
cameras:
  front: {{backend: synthetic, preset: d435, fps: 15}}
markers: {{sizes_m: {{23: 0.10}}}}
outputs:
  - record: {{path: {rec}, compression: jpeg, max_duration_s: {rotate}}}
daemon: {{status_period_s: 0.2}}
"""


def start(
    tmp_path: Path, rotate: float = 600.0, env: dict[str, str] | None = None
) -> tuple[subprocess.Popen[str], Path]:
    rec = tmp_path / "rec"
    cfg = tmp_path / "robot.yaml"
    cfg.write_text(CONFIG.format(rec=rec, rotate=rotate))
    proc = subprocess.Popen(
        [sys.executable, "-m", "retrocam", "run", "-c", str(cfg)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, **(env or {})},
    )
    return proc, rec


def run_logging(cfg: Path) -> subprocess.Popen[str]:
    """``retrocam run -c cfg``, its log read line by line from its stderr."""
    return subprocess.Popen(
        [sys.executable, "-m", "retrocam", "run", "-c", str(cfg)],
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


def stopped(proc: subprocess.Popen[str], read: list[str]) -> str:
    """Stop ``run_logging``'s daemon with SIGTERM; its whole log, the lines ``read`` first.

    Read through the same buffered stream those lines came from (``communicate`` would
    read the pipe underneath it and skip what the stream had buffered)."""
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=15)
    assert proc.stderr is not None
    return "".join(read) + proc.stderr.read()


def wait_for_pairs(rec: Path, timeout: float = 30.0) -> None:
    """Until the partial segment holds some data."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        sizes = [f.stat().st_size for f in rec.glob("*.partial/*.mcap")]
        if sizes and max(sizes) > 2_000_000:
            return
        time.sleep(0.1)
    raise AssertionError("nothing was recorded")


def pairs_in(path: Path) -> int:
    with ReplayCamera("r", source=path, speed=0) as cam:
        return len(list(cam.pairs()))


def test_sigterm_during_recording_leaves_a_complete_file(tmp_path: Path) -> None:
    proc, rec = start(tmp_path)
    wait_for_pairs(rec)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    files = sorted(rec.glob("*.mcap"))
    assert len(files) == 1 and not list(rec.glob("*.partial"))
    assert not is_unfinished(files[0])
    n = pairs_in(files[0])
    assert n > 5
    with RecordingReader(files[0]) as r:
        assert "/front/markers" in r.topics


def test_sigkill_during_recording_loses_at_most_the_last_chunk(tmp_path: Path) -> None:
    proc, rec = start(tmp_path)
    wait_for_pairs(rec)
    proc.kill()
    proc.communicate(timeout=10)
    partial = next(rec.glob("*.mcap.partial"))
    assert is_unfinished(partial)
    # The unfinished file opens and replays as it is.
    n_partial = pairs_in(partial)
    assert n_partial > 2
    # The next start of the record output finishes it.
    out = RecordOutput(RecordOptions(path=rec))
    out.close()
    assert [r.path.name for r in out.recovered] == [partial.name.removesuffix(".partial")]
    finished = rec / partial.name.removesuffix(".partial")
    assert not is_unfinished(finished) and not partial.exists()
    assert pairs_in(finished) == n_partial


def test_segments_rotate_by_duration(tmp_path: Path) -> None:
    proc, rec = start(tmp_path, rotate=1.0)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and len(list(rec.glob("*.mcap"))) < 2:
        time.sleep(0.1)
    proc.send_signal(signal.SIGTERM)
    proc.communicate(timeout=10)
    files = sorted(rec.glob("*.mcap"))
    assert len(files) >= 2
    assert [f.name.rsplit("_", 1)[1] for f in files[:2]] == ["0001.mcap", "0002.mcap"]
    assert all(pairs_in(f) > 0 for f in files)


def test_systemd_gets_ready_and_watchdog_pings(tmp_path: Path) -> None:
    sock_path = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(sock_path))
    sock.settimeout(20)
    proc, _ = start(tmp_path, env={"NOTIFY_SOCKET": str(sock_path), "WATCHDOG_USEC": "400000"})
    messages: list[str] = []
    try:
        while not (
            any("READY=1" in m for m in messages) and sum("WATCHDOG=1" in m for m in messages) >= 3
        ):
            messages.append(sock.recv(4096).decode())
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=10)
        sock.close()
    ready = next(m for m in messages if "READY=1" in m)
    assert "STATUS=1 streaming" in ready
    assert messages.index(ready) < next(i for i, m in enumerate(messages) if "WATCHDOG=1" in m)


def test_sighup_reloads_the_configuration(tmp_path: Path) -> None:
    cfg = tmp_path / "robot.yaml"
    cfg.write_text(
        "cameras:\n  first: {backend: synthetic, preset: d435, fps: 10}\noutputs: [{jsonl: /dev/null}]\n"
    )
    proc = run_logging(cfg)
    try:
        read = wait_for_line(proc, "camera first: opened")
        cfg.write_text(
            "cameras:\n  second: {backend: synthetic, preset: kinect2, fps: 10}\noutputs: [{jsonl: /dev/null}]\n"
        )
        proc.send_signal(signal.SIGHUP)
        read += wait_for_line(proc, "camera second: opened")
        cfg.write_text("cameras: {broken\n")
        proc.send_signal(signal.SIGHUP)
        read += wait_for_line(proc, "running configuration goes on")
        # Time for a wrongful restart of the running camera to show before the stop.
        time.sleep(1.0)
        err = stopped(proc, read)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert "camera first: opened" in err
    assert "reloaded" in err and "camera second: opened" in err
    # The broken file is reported, and the running configuration goes on untouched:
    # its camera is never closed and opened again.
    assert "reload:" in err and "not valid YAML" in err and "running configuration goes on" in err
    assert err.count("camera second: opened") == 1


def test_a_reload_goes_on_writing_the_jsonl_file_rather_than_replacing_it(
    tmp_path: Path,
) -> None:
    """``append: false`` replaces the file when the daemon starts; a SIGHUP reload is the
    same run going on, so the poses written before it stay in the file (before, the
    reload opened it anew and they were lost)."""
    poses = tmp_path / "poses.jsonl"
    poses.write_text('{"from": "an earlier run"}\n')
    cfg = tmp_path / "robot.yaml"
    cfg.write_text(
        "cameras:\n  first: {backend: synthetic, preset: d435, fps: 10}\n"
        f"outputs: [{{jsonl: {poses}}}]\n"
    )
    proc = run_logging(cfg)
    try:
        read = wait_for_line(proc, "camera first: opened")
        wait_until(lambda: poses.read_text().count("\n") >= 3)
        before = [json.loads(line) for line in poses.read_text().splitlines()]
        cfg.write_text(cfg.read_text().replace("first", "second"))
        proc.send_signal(signal.SIGHUP)
        read += wait_for_line(proc, "camera second: opened")
        wait_until(lambda: '"second"' in poses.read_text())
        err = stopped(proc, read)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    after = [json.loads(line) for line in poses.read_text().splitlines()]
    assert before and "camera" in before[-1] and before[0] != {"from": "an earlier run"}
    assert after[: len(before)] == before  # nothing written before the reload is lost
    cameras = [line.get("camera") for line in after]
    assert "first" in cameras and "second" in cameras
    assert cameras.index("second") > max(i for i, c in enumerate(cameras) if c == "first")


@pytest.mark.parametrize("name", ["robot-d435.yaml", "robot-kinect2.yaml", "robot-both.yaml"])
def test_example_robot_configurations_are_valid(name: str) -> None:
    cfg = load_config(REPO / "examples" / name)
    assert cfg.cameras
    assert cfg.zenoh() is not None
    assert any(o.kind == "record" for o in cfg.outputs)


def test_a_disk_that_fills_up_fails_the_output_not_the_daemon(tmp_path: Path) -> None:
    # RLIMIT_FSIZE makes every write past 3 MB fail (EFBIG) the way a full disk fails
    # writes (ENOSPC): a real OSError from the kernel inside the recording writer.
    import resource

    def limit() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (3_000_000, 3_000_000))

    rec = tmp_path / "rec"
    cfg = tmp_path / "robot.yaml"
    cfg.write_text(
        "cameras:\n  front: {backend: synthetic, preset: d435, frames: 40, speed: 0}\n"
        f"outputs:\n  - record: {{path: {rec}, compression: none}}\n  - jsonl: {tmp_path / 'poses.jsonl'}\n"
    )
    out = subprocess.run(
        [sys.executable, "-m", "retrocam", "run", "-c", str(cfg)],
        capture_output=True,
        text=True,
        timeout=120,
        preexec_fn=limit,
        check=False,
    )
    assert out.returncode == 1, out.stderr
    assert "Traceback" not in out.stderr
    assert "output record:" in out.stderr and "writes failed" in out.stderr
    # Acquisition and the other output carried on: every pair was read and its poses written.
    assert "40 pairs read, 40 processed" in out.stderr
    assert len((tmp_path / "poses.jsonl").read_text().splitlines()) == 40


def test_segments_rotate_by_size(tmp_path: Path) -> None:
    from retrocam.backends.synthetic import SyntheticCamera
    from retrocam.result import PairResult

    # Chunks uncompressed: the size is the raw pairs' (zstd: tests/recording/test_typed_records.py).
    options = RecordOptions(
        path=tmp_path / "rec", max_size_mb=3.0, compression="none", chunk_compression="none"
    )
    out = RecordOutput(options)
    with SyntheticCamera("c", preset="d435", frames=6, speed=0) as cam:
        for pair in cam.pairs():  # about 3.2 MB per raw D435 pair
            out.write(PairResult(pair, (), (), ()))
    out.close()
    assert len(out.segments) >= 3
    assert sum(pairs_in(p) for p in out.segments) == 6


def test_emitter_command_opens_the_camera_directly_when_no_daemon_runs(tmp_path: Path) -> None:
    cfg = tmp_path / "robot.yaml"
    cfg.write_text(
        "cameras:\n  front: {backend: synthetic, preset: d435}\n  side: {backend: synthetic, preset: kinect2}\n"
        "zenoh: {enabled: true, listen: [tcp/127.0.0.1:17999]}\n"
    )
    base = [sys.executable, "-m", "retrocam", "emitter"]
    out = subprocess.run(
        [*base, "front", "on", "--laser-power", "60", "-c", str(cfg), "--timeout", "0.5"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "front: on, 60 mW"
    assert "no daemon answered; opening the camera directly" in out.stderr
    out = subprocess.run(
        [*base, "side", "on", "-c", str(cfg), "--timeout", "0.5"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert out.returncode != 0 and "has no switchable IR projector" in out.stderr
    assert "Traceback" not in out.stderr


def test_the_watchdog_is_never_pinged_before_ready(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A camera that takes a second to open keeps the daemon from READY for that long,
    # while the watchdog interval (0.2 s) would ask for several pings: none may go out.
    from retrocam.backends import registry
    from retrocam.config import parse_config
    from retrocam.daemon import Daemon

    monkeypatch.setitem(registry.BUILTIN, "guarded", "tests.backends.flaky:GuardedCamera")
    sock_path = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(sock_path))
    sock.settimeout(0.1)
    monkeypatch.setenv("NOTIFY_SOCKET", str(sock_path))
    monkeypatch.setenv("WATCHDOG_USEC", "200000")
    monkeypatch.delenv("WATCHDOG_PID", raising=False)
    cfg = parse_config(
        {
            "cameras": {
                "slow": {
                    "backend": "guarded",
                    "preset": "d435",
                    "speed": 1.0,
                    "open_delay_s": 1.0,
                    "lose_after": 1000,
                }
            },
            "outputs": [{"jsonl": "/dev/null"}],
            "daemon": {"status_period_s": 0.1},
        },
        "test",
        REPO,
    )
    d = Daemon(cfg)
    t = threading.Thread(target=d.run, daemon=True)
    t.start()
    messages: list[tuple[float, str]] = []
    t0 = time.monotonic()
    try:
        while time.monotonic() - t0 < 2.5:
            with contextlib.suppress(TimeoutError):
                messages.append((time.monotonic() - t0, sock.recv(4096).decode()))
    finally:
        d.request_stop()
        t.join(5)
        sock.close()
    kinds = [m for _, m in messages]
    ready = next(i for i, m in enumerate(kinds) if "READY=1" in m)
    assert messages[ready][0] >= 0.9  # READY waited for the slow open
    assert not any("WATCHDOG=1" in m for m in kinds[:ready])
    assert sum("WATCHDOG=1" in m for m in kinds[ready:]) >= 3  # and pings follow READY
