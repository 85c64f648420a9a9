"""``pipeline.camera_processes``: each camera, its detection and stages in a process of its own.

These spawn real processes (``multiprocessing``'s spawn), so each test pays
for an interpreter start and its imports (about 1 s of CPU per camera).
"""

from __future__ import annotations

import contextlib
import json
import os
import pickle
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
import pytest

from retrocam.cli.status_cmd import FINAL_STATES, render
from retrocam.config import parse_config
from retrocam.contract import STATUS_CAMERA_KEYS, result_json
from retrocam.control import ControlError
from retrocam.daemon import Daemon
from retrocam.daemon.camera_runner import FINAL
from retrocam.daemon.process_runner import ProcessRunner
from retrocam.daemon.process_wire import dumps, loads
from retrocam.result import PairResult
from tests.conftest import FAKES, REPO, synthetic_pairs
from tests.test_daemon import Collect, run_in_thread, wait_for


@contextlib.contextmanager
def running(d: Daemon, exit_status: int = 0) -> Iterator[None]:
    """Run ``d`` on a thread for the block; then stop it, and check how it ended."""
    t, status = run_in_thread(d)
    try:
        yield
    finally:
        d.request_stop()
        t.join(10)
    assert status == [exit_status]


def config(cameras: dict[str, dict[str, Any]], processes: bool = True, **extra: Any) -> Any:
    data = {
        "cameras": cameras,
        "markers": {"sizes_m": {23: 0.10}},
        "pipeline": {"camera_processes": processes},
        **extra,
    }
    return parse_config(data, "test", REPO)


FAKE_CAMERAS = {
    "a": {"backend": "replay", "source": str(FAKES / "d435.mcap"), "speed": 0},
    "b": {"backend": "replay", "source": str(FAKES / "kinect2.mcap"), "speed": 0},
}
#: A live camera (paced, never ending) that renders quickly.
LIVE = {"backend": "synthetic", "preset": "d435", "fps": 10, "emitter": "off"}


class Grey(Collect):
    """A collecting output that takes no colour images (as jsonl, stdout, zenoh)."""

    takes_color = False


def by_camera(results: list[PairResult]) -> dict[str, list[str]]:
    """Each camera's results as the contract's JSON, with the timings left out."""
    out: dict[str, list[str]] = {}
    for r in results:
        doc = json.loads(result_json(r))
        doc.pop("times", None)
        out.setdefault(r.pair.camera_name, []).append(json.dumps(doc, sort_keys=True))
    return out


def test_results_are_those_of_one_process_and_cross_without_pixels() -> None:
    seen: dict[bool, Grey] = {}
    for processes in (False, True):
        out = seen[processes] = Grey()
        d = Daemon(config(FAKE_CAMERAS, processes), outputs=[out])
        assert d.run() == 0
        assert {n: r.state for n, r in d.runners.items()} == {"a": "ended", "b": "ended"}
        assert all(isinstance(r, ProcessRunner) for r in d.runners.values()) is processes
    assert seen[True].seqs("a") == list(range(16))
    assert seen[True].seqs("b") == list(range(10))
    # Bit for bit the same poses, covariances and detections, camera by camera.
    assert by_camera(seen[True].results) == by_camera(seen[False].results)
    # No output takes images: they crossed as shapes, no memory behind them.
    r = seen[True].results[0]
    assert r.pair.color.image.strides == (0, 0)
    assert r.pair.color.image.shape == (r.pair.color.model.height, r.pair.color.model.width)
    assert r.ir_seen is not None and r.ir_seen.strides == (0, 0)
    # Timings made in the camera's process arrive with the result.
    assert r.times.detect_color_ms > 0 and r.times.process_ms > 0 and r.submitted_s > 0


def test_an_output_that_takes_images_gets_their_pixels() -> None:
    out = Collect()  # takes colour, as record and foxglove do
    cameras = {"a": {**FAKE_CAMERAS["a"], "color_decode": "auto"}}
    d = Daemon(config(cameras), outputs=[out])
    assert d.run() == 0
    assert out.seqs("a") == list(range(16))
    img = out.results[3].pair.color.image
    assert img.ndim == 3 and img.strides[0] > 0  # BGR, decoded as colour: someone shows it
    assert int(img.max()) > 0


def test_the_wire_keeps_metadata_read_only_and_images_exact() -> None:
    pair = synthetic_pairs("kinect2", frames=1)[0]
    result = PairResult(pair, (), (), ())
    for images in (True, False):
        kind, back = loads(dumps(("result", result), images))
        assert kind == "result"
        assert isinstance(back.pair.ir.metadata, MappingProxyType)
        assert dict(back.pair.ir.metadata) == dict(pair.ir.metadata)
        assert back.pair.ir.image.dtype == np.uint16
        if images:
            assert np.array_equal(back.pair.ir.image, pair.ir.image)
            assert np.array_equal(back.pair.color.image, pair.color.image)
    lean = len(dumps(("result", result), images=False))
    full = len(dumps(("result", result), images=True))
    assert lean < 20_000
    assert full > 1_000_000  # a 1920x1080 BGR image alone is 6 MB
    with pytest.raises(ValueError, match="not a camera process message"):
        loads(pickle.dumps([1, 2]))


def test_status_has_the_contract_keys_and_the_process() -> None:
    out = Grey()
    d = Daemon(config({"live": LIVE}), outputs=[out])
    with running(d):
        wait_for(lambda: "live" in d.runners and d.camera_status("live")["processed"] >= 5)
        st = d.camera_status("live")
        assert set(STATUS_CAMERA_KEYS) <= set(st)
        assert st["state"] == "streaming"
        assert st["process"]["pid"] != os.getpid() and st["process"]["restarts"] == 0
        assert st["processed"] >= 5 and st["pairs_in"] >= st["processed"]
        assert st["device"]["model"]  # from the camera's process


def test_the_projector_is_switched_in_the_cameras_process() -> None:
    out = Grey()
    d = Daemon(config({"live": LIVE}), outputs=[out])
    with running(d):
        wait_for(lambda: "live" in d.runners and d.runners["live"].state == "streaming")
        assert d.get_emitter("live")["mode"] == "off"
        state = d.set_emitter("live", "on", 150.0)
        assert state["camera"] == "live" and state["mode"] == "on"
        assert state["laser_power_mw"] == pytest.approx(150.0)
        wait_for(lambda: any(r.pair.emitter_on for r in out.results[-3:]))
        with pytest.raises(ControlError, match="no camera 'nope'"):
            d.get_emitter("nope")


def test_a_live_cameras_process_that_dies_is_started_again(
    caplog: pytest.LogCaptureFixture,
) -> None:
    out = Grey()
    cfg = config({"live": LIVE}, daemon={"reconnect_initial_s": 0.2})
    d = Daemon(cfg, outputs=[out])
    with running(d):
        wait_for(lambda: "live" in d.runners)
        run = d.runners["live"]
        assert isinstance(run, ProcessRunner)
        wait_for(lambda: len(out.results) >= 4)
        first = run.pid
        assert first is not None
        before = d.statistics("live")
        os.kill(first, signal.SIGKILL)  # an SDK that segfaults takes its process with it
        wait_for(lambda: run.restarts == 1 and run.state == "streaming")
        assert run.pid != first
        n = len(out.results)
        wait_for(lambda: len(out.results) >= n + 4)
        after = d.statistics("live")
        # Run counters carry on across the new process; the restart counts as a reconnect.
        assert after.pairs_in > before.pairs_in and after.processed > before.processed
        assert after.reconnects == before.reconnects + 1
        with pytest.raises(ProcessLookupError):
            os.kill(first, 0)  # the dead process was reaped
        # Once more: a process that streamed resets the backoff, as a reopened device does.
        os.kill(run.pid, signal.SIGKILL)  # type: ignore[arg-type]
        wait_for(lambda: run.restarts == 2 and run.state == "streaming")
        waits = re.findall(r"starting it again in ([\d.]+) s", caplog.text)
        assert waits == ["0.2", "0.2"]


def _stalled(d: Daemon, camera: str) -> ProcessRunner:
    """``camera``'s runner once two reports 0.3 s apart show the same pairs read."""
    wait_for(lambda: camera in d.runners and d.runners[camera].status()["pairs_in"] > 0)
    run = d.runners[camera]
    assert isinstance(run, ProcessRunner) and run.pid is not None
    seen: list[int] = []

    def settled() -> bool:
        seen.append(run.status()["pairs_in"])
        time.sleep(0.3)
        return len(seen) >= 2 and seen[-1] == seen[-2]

    wait_for(settled, timeout=20)
    return run


def test_the_pairs_a_dead_process_held_are_counted_lost(
    caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The daemon acknowledges nothing, so the process sends WINDOW results and then holds
    # what it reads: a recording waits, so its lanes and its queue to the daemon fill and
    # it stops reading. Killed then, all it held is lost, and its last report says how much.
    from retrocam.daemon import process_runner
    from retrocam.daemon.process_wire import WINDOW

    monkeypatch.setattr(process_runner.ProcessRunner, "delivered", lambda self: None)
    caplog.set_level("INFO", logger="retrocam.daemon.daemon")  # the closing summary's
    out = Grey()
    looping = {"a": {**FAKE_CAMERAS["a"], "loop": True}}
    d = Daemon(config(looping), outputs=[out])
    with running(d, exit_status=1):
        run = _stalled(d, "a")
        held = run.status()["pairs_in"]
        os.kill(run.pid, signal.SIGKILL)  # type: ignore[arg-type]
        wait_for(lambda: run.state == "failed")
    st = d.statistics("a")
    assert len(out.results) == WINDOW  # what crossed before the acknowledgements ran out
    assert st.pairs_in == held and st.dropped == st.failed == 0
    assert st.lost == held - WINDOW >= WINDOW  # its queue to the daemon alone held WINDOW
    assert run.status()["lost"] == st.lost
    assert f"{st.lost} pairs lost with dead processes" in render(d.status())
    assert f"last process {run.pid}, 0 restarts" in render(d.status())  # it failed
    assert FINAL_STATES == FINAL
    assert f"{st.lost} pairs its process had read were lost with it" in caplog.text
    assert f"{st.lost} lost with a dead process" in caplog.text  # the closing summary


def test_a_live_cameras_results_dropped_on_their_way_are_dropped_not_lost(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # A live camera never waits: with no acknowledgements its process's queue to the
    # daemon drops results, which count as dropped; what is lost with the process is
    # only what it held, a few pairs, not everything read since the last result crossed.
    from retrocam.daemon import process_runner
    from retrocam.daemon.process_wire import WINDOW

    monkeypatch.setattr(process_runner.ProcessRunner, "delivered", lambda self: None)
    out = Grey()
    d = Daemon(config({"live": LIVE}, daemon={"reconnect_initial_s": 0.2}), outputs=[out])
    with running(d):
        wait_for(lambda: "live" in d.runners and d.statistics("live").dropped >= 30)
        run = d.runners["live"]
        assert isinstance(run, ProcessRunner) and run.pid is not None
        os.kill(run.pid, signal.SIGKILL)
        wait_for(lambda: run.restarts == 1)
        st = d.statistics("live")
    assert len(out.results) >= WINDOW and st.dropped >= 30
    # Held at most: one result waiting to be sent, WINDOW in the queue, one pair in each of
    # the 2 detection workers, the lane's 4 (queue_size), and the 3 pairs at 10 fps that
    # the queue may have dropped after the last report (0.25 s old). Counting the dropped
    # as lost would give 30 or more.
    assert 0 <= st.lost <= 1 + WINDOW + 2 + 4 + 3, st


def test_a_hung_process_is_killed_and_started_again(monkeypatch: pytest.MonkeyPatch) -> None:
    from retrocam.daemon import process_runner

    # 10 s in the daemon; shorter here, still 8 of the process's 0.25 s reports.
    monkeypatch.setattr(process_runner, "HUNG_AFTER_S", 2.0)
    out = Grey()
    cfg = config({"live": LIVE}, daemon={"reconnect_initial_s": 0.2})
    d = Daemon(cfg, outputs=[out])
    with running(d):
        wait_for(lambda: "live" in d.runners and len(out.results) >= 3)
        run = d.runners["live"]
        assert isinstance(run, ProcessRunner) and run.pid is not None
        first = run.pid
        os.kill(first, signal.SIGSTOP)  # hung as a whole: not one of its threads answers
        wait_for(lambda: run.state == "reconnecting")
        assert "hung (silent for 2 s) and was killed" in run.error
        wait_for(lambda: run.restarts == 1 and run.state == "streaming")
        n = len(out.results)
        wait_for(lambda: len(out.results) >= n + 3)
        assert _gone(first)


def test_a_stalled_process_shows_its_rates_fall_and_control_answers_in_time(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from retrocam.daemon import daemon as daemon_module
    from retrocam.daemon import process_runner

    monkeypatch.setattr(process_runner, "HUNG_AFTER_S", 60.0)  # not killed during the test
    out = Grey()
    # Rates are taken every 0.5 s, longer than the process's 0.25 s between reports, so
    # that a running camera never shows a rate of 0 between two of its reports.
    cfg = config({"live": LIVE}, daemon={"status_period_s": 0.5})
    d = Daemon(cfg, outputs=[out])
    pid = None
    with running(d):
        try:
            wait_for(lambda: "live" in d.runners and d.camera_status("live")["fps_in"] > 5)
            pid = d.runners["live"].pid  # type: ignore[union-attr]
            assert pid is not None
            os.kill(pid, signal.SIGSTOP)
            age = lambda: d.camera_status("live")["process"]["report_age_s"]  # noqa: E731
            wait_for(lambda: age() > 1.0, timeout=5)  # four reports missed: it is stalled
            wait_for(lambda: d.camera_status("live")["fps_in"] == 0.0, timeout=5)
            assert age() > 1.0
            # The daemon says why within its command timeout, before a client's 2 s run out.
            t0 = time.monotonic()
            with pytest.raises(ControlError, match="did not answer"):
                d.get_emitter("live")
            # (1.5 s, and no more than the 2 s a client waits: the answer must come before
            # the client gives up, so the bound stays at the client's.)
            assert daemon_module.COMMAND_TIMEOUT_S <= time.monotonic() - t0 < 2.0
        finally:
            if pid is not None:
                os.kill(pid, signal.SIGCONT)


def test_a_process_that_never_speaks_is_taken_for_hung(monkeypatch: pytest.MonkeyPatch) -> None:
    from retrocam.daemon import process_runner

    # No interpreter imports numpy and OpenCV in 0.2 s: each new process is killed first.
    monkeypatch.setattr(process_runner, "FIRST_WORD_S", 0.2)
    cfg = config({"live": LIVE}, daemon={"reconnect_initial_s": 0.1})
    d = Daemon(cfg, outputs=[Grey()])
    with running(d):
        wait_for(lambda: "live" in d.runners and d.runners["live"].restarts >= 1)  # type: ignore[union-attr]
        assert "hung (silent for 0.2 s) and was killed" in d.runners["live"].error
        assert d.runners["live"].state in ("reconnecting", "opening")
        # Being retried, it counts as tried: a robot whose camera crashes at its first
        # open still comes up (systemd READY), as with a camera whose open fails.
        wait_for(d.ready.is_set, timeout=5)


def test_a_recordings_process_that_dies_fails_its_camera_and_not_the_others() -> None:
    out = Grey()
    cameras = {
        "rec": {"backend": "replay", "source": str(FAKES / "d435.mcap"), "speed": 0.2},
        "live": LIVE,
    }
    d = Daemon(config(cameras), outputs=[out])
    with running(d, 1):  # a camera failed
        wait_for(lambda: len(out.seqs("rec")) >= 1 and d.runners["rec"].state == "streaming")
        pid = d.runners["rec"].pid  # type: ignore[union-attr]
        assert pid is not None
        os.kill(pid, signal.SIGKILL)
        wait_for(lambda: d.runners["rec"].state == "failed")
        assert "signal 9" in d.runners["rec"].error
        n = len(out.seqs("live"))
        wait_for(lambda: len(out.seqs("live")) >= n + 3)  # the other camera goes on
        assert d.runners["rec"].restarts == 0  # type: ignore[union-attr]


def test_a_control_call_to_a_camera_not_yet_streaming_is_refused() -> None:
    cfg = config({"live": LIVE})
    d = Daemon(cfg, outputs=[Grey()])
    d.prepare()
    with pytest.raises(ControlError, match="is opening"):
        d.get_emitter("live")


def _children(pid: int) -> list[int]:
    """The camera processes of daemon ``pid`` (not multiprocessing's resource tracker)."""
    found = subprocess.run(["pgrep", "-P", str(pid)], check=False, capture_output=True, text=True)
    out = []
    for p in map(int, found.stdout.split()):
        with contextlib.suppress(OSError):
            if b"spawn_main" in Path(f"/proc/{p}/cmdline").read_bytes():
                out.append(p)
    return out


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    # A zombie still answers: it is gone once nothing runs in it.
    stat = Path(f"/proc/{pid}/stat").read_text()
    return stat.rsplit(")", 1)[1].split()[0] == "Z"


def _all_gone(pids: list[int], timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not all(_gone(p) for p in pids):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def _what(pids: list[int]) -> str:
    """The command lines of the processes still running, for a failure's message."""
    lines = []
    for p in pids:
        with contextlib.suppress(OSError):
            lines.append(Path(f"/proc/{p}/cmdline").read_bytes().replace(b"\0", b" ").decode())
    return "still running: " + "; ".join(lines)


def _start(tmp_path: Path, out: Path) -> subprocess.Popen[str]:
    cfg = tmp_path / "live.yaml"
    cfg.write_text(
        "cameras:\n"
        "  front: {backend: synthetic, preset: d435, fps: 10}\n"
        "  back: {backend: synthetic, preset: kinect2, fps: 10}\n"
        "pipeline: {camera_processes: true}\n"
        f"outputs:\n  - jsonl: {out}\n"
    )
    return subprocess.Popen(
        [sys.executable, "-m", "retrocam", "run", "-c", str(cfg)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
        start_new_session=True,  # its own process group, as a terminal's job is
    )


def _wait_lines(out: Path, n: int, proc: subprocess.Popen[str]) -> None:
    """Until ``out`` holds ``n`` results and both cameras' among them (one camera's process
    may start a second or more before the other's, and write many results first)."""
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        lines = out.read_text().splitlines() if out.exists() else []
        if len(lines) >= n and {json.loads(x)["camera"] for x in lines} == {"front", "back"}:
            return
        assert proc.poll() is None, proc.communicate()[1]
        time.sleep(0.1)
    raise AssertionError("no results from both cameras")


def test_ctrl_c_to_the_whole_group_stops_cleanly_within_two_seconds(tmp_path: Path) -> None:
    out = tmp_path / "poses.jsonl"
    proc = _start(tmp_path, out)
    try:
        _wait_lines(out, 20, proc)
        children = _children(proc.pid)
        assert len(children) == 2
        t0 = time.monotonic()
        os.killpg(proc.pid, signal.SIGINT)  # a terminal's Ctrl-C reaches every process
        _, stderr = proc.communicate(timeout=10)
        elapsed = time.monotonic() - t0
    finally:
        proc.kill()
    assert proc.returncode == 0, stderr
    assert elapsed < 2.0
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr
    assert _all_gone(children, 5.0), _what(children)
    # One summary line per camera, the daemon's (its processes log none of their own).
    for camera in ("front", "back"):
        assert len(re.findall(rf"daemon: camera {camera}: stopped, \d+ pairs read", stderr)) == 1
    lines = out.read_text().splitlines()
    for camera in ("front", "back"):
        seqs = [o["seq"] for o in map(json.loads, lines) if o["camera"] == camera]
        assert seqs == list(range(len(seqs)))  # each camera's results whole and in order


@pytest.mark.parametrize("when", ["spawning", "opened"])
def test_a_stop_while_the_cameras_start_is_a_clean_stop(tmp_path: Path, when: str) -> None:
    """A stop as the robot boots: exit 0, the cameras stopped, not failed; no tracebacks."""
    out = tmp_path / "poses.jsonl"
    proc = _start(tmp_path, out)
    try:
        deadline = time.monotonic() + 30
        while len(_children(proc.pid)) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert len(_children(proc.pid)) == 2, "the cameras' processes did not start"
        if when == "opened":  # the first results: frames are being read
            while not (out.exists() and out.read_text()) and time.monotonic() < deadline:
                time.sleep(0.01)
            assert out.read_text(), "no results before the stop"
            os.kill(proc.pid, signal.SIGTERM)
        else:  # their interpreters are still importing: Ctrl-C reaches them too
            os.killpg(proc.pid, signal.SIGINT)
        _, stderr = proc.communicate(timeout=10)
    finally:
        proc.kill()
    assert proc.returncode == 0, stderr
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr
    assert "failed" not in stderr and "ERROR" not in stderr, stderr


def test_the_cameras_processes_end_with_a_daemon_that_is_killed(tmp_path: Path) -> None:
    out = tmp_path / "poses.jsonl"
    proc = _start(tmp_path, out)
    children: list[int] = []
    try:
        _wait_lines(out, 10, proc)
        children = _children(proc.pid)
        assert len(children) == 2
        proc.kill()  # no chance to stop them: they see the pipe close
        proc.communicate(timeout=10)
        assert _all_gone(children, 10.0), _what(children)
    finally:
        proc.kill()
        for p in children:  # reparented by now: they are no longer the daemon's children
            with contextlib.suppress(ProcessLookupError):
                os.kill(p, signal.SIGKILL)


def test_a_robot_frame_fuses_cameras_from_their_processes() -> None:
    mount = {"xyz": [0.1, 0.0, 0.3], "rpy": [0.0, 0.0, 0.0]}
    cameras = {name: {**cam, "mount": mount} for name, cam in FAKE_CAMERAS.items()}
    robots: dict[bool, list[Any]] = {}
    for processes in (False, True):
        out = RobotCollect()
        d = Daemon(config(cameras, processes), outputs=[out])
        assert d.run() == 0
        robots[processes] = out.robot
    assert len(robots[True]) == len(robots[False]) > 0

    def poses(results: list[Any]) -> dict[tuple[int, int], Any]:
        return {(r.stamp_ns, m.id): m.T_frame_marker.t for r in results for m in r.markers}

    threads, processes = poses(robots[False]), poses(robots[True])
    assert processes.keys() == threads.keys()
    for key, t in threads.items():  # the same fused positions in base_link, to the bit
        assert np.array_equal(processes[key], t), key


class RobotCollect(Grey):
    takes_robot = True

    def __init__(self) -> None:
        super().__init__()
        self.robot: list[Any] = []
        self.robot_lock = threading.Lock()

    def write_robot(self, result: Any) -> None:
        with self.robot_lock:
            self.robot.append(result)


def test_a_result_that_does_not_pickle_gives_its_credit_back() -> None:
    import multiprocessing

    from retrocam.daemon.camera_process import ForwardOutput
    from retrocam.daemon.process_wire import WINDOW, Link

    ours, theirs = multiprocessing.Pipe()
    forward = ForwardOutput(Link(theirs), "a", images=False)
    pair = synthetic_pairs("d435", frames=1)[0]
    bad = PairResult(pair, (), (), (), annotations={"lock": threading.Lock()})
    for _ in range(WINDOW + 1):  # more than the window: a leaked credit would block
        with pytest.raises(TypeError, match="pickle"):
            forward.write(bad)
    done = threading.Event()
    good = PairResult(pair, (), (), ())
    threading.Thread(target=lambda: (forward.write(good), done.set()), daemon=True).start()
    assert done.wait(2.0), "a good result waited for a credit the bad ones had kept"
    assert loads(ours.recv_bytes())[0] == "result"


def test_the_backoff_never_overflows() -> None:
    from retrocam.daemon.camera_runner import Backoff

    assert Backoff(0.5, 30.0).delay(2000) == 30.0  # a camera unplugged for days


def test_counters_of_a_dead_process_and_its_successor_add_up() -> None:
    from retrocam.backends.base import CameraStats
    from retrocam.daemon.process_runner import _added
    from retrocam.daemon.statistics import CameraStatistics

    before = CameraStatistics(10, 1, 2, 3, 4, 0, 5, 9, 1, 18, CameraStats(), {"resets": 2})
    now = CameraStatistics(4, 0, 1, 0, 0, 1, 0, 4, 0, 8, CameraStats(pairs=4), {"resets": 1})
    total = _added(before, now)
    assert (total.pairs_in, total.processed, total.markers, total.reconnects) == (14, 13, 26, 1)
    assert total.clock == {"resets": 3}
    assert total.since_open.pairs == 4  # the current connection's, not a sum
    # Before the new process's first report its clock is the last one known.
    assert _added(before, CameraStatistics(0, 0, 0, 0, 0, 0, 0, 0, 0, 0, CameraStats())).clock == {
        "resets": 2
    }
