"""The daemon: several cameras, independence, drop policy, clean ends and stops."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from retrocam.backends import registry
from retrocam.config import parse_config
from retrocam.daemon import STOP_BUDGET_S, Daemon
from retrocam.outputs import Output
from retrocam.pipeline import OutputSpec
from retrocam.result import PairResult
from tests.conftest import FAKES, REPO


class Collect(Output):
    name = "collect"

    def __init__(self, delay_s: float = 0.0) -> None:
        self.results: list[PairResult] = []
        self.delay_s = delay_s
        self.closed = False
        self.lock = threading.Lock()

    def write(self, result: PairResult) -> None:
        time.sleep(self.delay_s)
        with self.lock:
            self.results.append(result)

    def flush(self) -> None:
        pass

    def close(self) -> None:
        self.closed = True

    def seqs(self, camera: str) -> list[int]:
        return [r.pair.seq for r in self.results if r.pair.camera_name == camera]


def config(cameras: dict[str, dict[str, object]], **extra: object) -> object:
    data = {"cameras": cameras, "markers": {"sizes_m": {23: 0.10}}, **extra}
    return parse_config(data, "test", REPO)


@pytest.fixture
def flaky_backend(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(registry.BUILTIN, "flaky", "tests.backends.flaky:FlakyCamera")


def test_two_replays_are_processed_completely_and_in_order() -> None:
    out = Collect()
    cfg = config(
        {
            "a": {"backend": "replay", "source": str(FAKES / "d435.mcap"), "speed": 0},
            "b": {"backend": "replay", "source": str(FAKES / "kinect2.mcap"), "speed": 0},
        }
    )
    d = Daemon(cfg, outputs=[out])  # type: ignore[arg-type]
    assert d.run() == 0
    assert out.seqs("a") == list(range(16))
    assert out.seqs("b") == list(range(10))
    assert out.closed
    assert {r.state for r in d.runners.values()} == {"ended"}


def test_a_camera_that_cannot_open_does_not_stop_the_others() -> None:
    out = Collect()
    cfg = config(
        {
            "gone": {"backend": "replay", "source": "/nonexistent.mcap"},
            "ok": {"backend": "replay", "source": str(FAKES / "d435.mcap"), "speed": 0},
        }
    )
    d = Daemon(cfg, outputs=[out])  # type: ignore[arg-type]
    assert d.run() == 1
    assert d.runners["gone"].state == "failed"
    assert "no such recording" in d.runners["gone"].error
    assert out.seqs("ok") == list(range(16))


def run_in_thread(d: Daemon) -> tuple[threading.Thread, list[int]]:
    status: list[int] = []
    t = threading.Thread(target=lambda: status.append(d.run()), daemon=True)
    t.start()
    return t, status


def wait_for(predicate: object, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():  # type: ignore[operator]
            return
        time.sleep(0.02)
    raise AssertionError("condition not reached in time")


def test_a_lost_device_is_reconnected_and_the_other_camera_never_stops(
    flaky_backend: None,
) -> None:
    from tests.backends.flaky import FlakyCamera

    FlakyCamera.opens.clear()
    FlakyCamera.failed_opens.clear()
    out = Collect()
    cfg = config(
        {
            "flaky": {
                "backend": "flaky",
                "preset": "d435",
                "speed": 0,
                "lose_after": 3,
                "fail_opens": 2,
            },
            "steady": {"backend": "synthetic", "preset": "d435", "speed": 0, "frames": 8},
        },
        daemon={"reconnect_initial_s": 0.05, "reconnect_max_s": 0.2},
    )
    d = Daemon(cfg, outputs=[out])  # type: ignore[arg-type]
    t, status = run_in_thread(d)
    states: set[str] = set()

    def reconnected_twice() -> bool:
        states.add(d.runners["flaky"].state) if "flaky" in d.runners else None
        return "flaky" in d.runners and d.runners["flaky"].reconnects >= 2

    wait_for(reconnected_twice)
    wait_for(lambda: d.runners["steady"].state == "ended")
    d.request_stop()
    t.join(5.0)
    assert status == [0]  # a reconnecting camera is not a failure
    assert "reconnecting" in states
    assert out.seqs("steady") == list(range(8))
    flaky = out.seqs("flaky")
    assert flaky[:6] == [0, 1, 2, 0, 1, 2]  # every open streams again from sequence 0
    # Two failed opens after each loss, then success: at least 3 successful opens so far.
    assert FlakyCamera.opens["flaky"] >= 3


def test_backoff_doubles_up_to_its_cap() -> None:
    from retrocam.daemon import Backoff

    b = Backoff(0.5, 4.0)
    assert [b.delay(n) for n in range(1, 7)] == [0.5, 1.0, 2.0, 4.0, 4.0, 4.0]


def test_a_slow_output_drops_its_own_results_and_stalls_nothing() -> None:
    # A clip replayed in real time with a live camera's lane (16 pairs at 15 fps) into an
    # output that takes 200 ms per result, behind a 2-result queue: the output drops old
    # results on its own thread, while detection keeps up and the camera reads on.
    out = Collect(delay_s=0.2)
    source = {"backend": "replay", "source": str(FAKES / "d435.mcap"), "queue": "drop_oldest"}
    cfg = config({"live": source}, pipeline={"workers": 1, "queue_size": 2})
    d = Daemon(cfg, outputs=[out])  # type: ignore[arg-type]
    slow = OutputSpec(out, "block", 2)  # block, but a live camera is never waited for
    d._output_specs = lambda: [slow]  # type: ignore[method-assign]
    t0 = time.monotonic()
    assert d.run() == 0
    assert time.monotonic() - t0 < 3.0  # about the clip's own second, not 16 x 200 ms
    assert d.pipeline is not None
    st = d.statistics("live")
    assert st.pairs_in == 16  # acquisition never waited for the output
    written = d.pipeline.output_stats()["collect"]
    assert written.dropped > 0
    # Every pair is accounted for: detected or dropped at the lane, then written or dropped.
    assert st.processed + st.dropped == 16
    assert written.written + written.dropped == st.processed
    assert written.written == len(out.results)
    # Detection was not held up by the output: few if any pairs were dropped at the lane.
    assert st.dropped < written.dropped
    # Memory stays bounded: neither queue ever held more than its size.
    assert d.pipeline.queue_stats("live").high_water <= 2
    assert written.high_water <= 2


def test_request_stop_ends_an_endless_source() -> None:
    out = Collect()
    cfg = config({"live": {"backend": "synthetic", "preset": "d435", "speed": 1.0}})
    d = Daemon(cfg, outputs=[out])  # type: ignore[arg-type]
    threading.Timer(0.6, d.request_stop).start()
    t0 = time.monotonic()
    assert d.run() == 0
    assert time.monotonic() - t0 < 0.6 + 2.0
    assert out.results
    assert out.closed
    assert d.runners["live"].camera is not None
    assert not d.runners["live"].camera.is_open


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_stops_the_daemon_within_two_seconds(tmp_path: Path, sig: signal.Signals) -> None:
    out = tmp_path / "poses.jsonl"
    cfg = tmp_path / "live.yaml"
    # 5 fps: rendering keeps up, so the interleaved projector alternates from pair to pair
    # (a camera that missed every other frame would show one state only).
    cfg.write_text(
        "cameras:\n  front: {backend: synthetic, preset: d435, fps: 5, emitter: interleaved}\n"
        f"outputs:\n  - jsonl: {out}\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-m", "retrocam", "run", "-c", str(cfg)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and (
            not out.exists() or len(out.read_text().splitlines()) < 3
        ):
            time.sleep(0.05)
        assert out.exists(), "the daemon produced no output"
        t0 = time.monotonic()
        proc.send_signal(sig)
        _, stderr = proc.communicate(timeout=10)
        elapsed = time.monotonic() - t0
    finally:
        proc.kill()
    assert proc.returncode == 0, stderr
    assert elapsed < 2.0
    lines = out.read_text().splitlines()
    assert len(lines) >= 3
    objs = [json.loads(line) for line in lines]  # every line complete: the output was flushed
    assert [o["seq"] for o in objs] == list(range(len(objs)))
    assert {o["emitter"] for o in objs} == {True, False}
    assert "Traceback" not in stderr


def test_the_daemon_is_ready_while_an_unplugged_camera_is_retried(flaky_backend: None) -> None:
    # A robot that boots with its camera unplugged must still come up (systemd READY)
    # and keep retrying; the camera that is there streams meanwhile.
    from tests.backends.flaky import FlakyCamera

    FlakyCamera.opens.clear()
    FlakyCamera.failed_opens.clear()
    FlakyCamera.opens["absent"] = 1  # as if it had been seen before: every open now fails
    cfg = config(
        {
            "absent": {"backend": "flaky", "preset": "d435", "speed": 0, "fail_opens": 1000},
            "there": {"backend": "synthetic", "preset": "d435", "speed": 1.0},
        },
        daemon={"reconnect_initial_s": 0.05, "reconnect_max_s": 0.1},
    )
    out = Collect()
    d = Daemon(cfg, outputs=[out])  # type: ignore[arg-type]
    t, status = run_in_thread(d)
    try:
        assert d.ready.wait(10.0)
        assert d.runners["absent"].state == "reconnecting"
        wait_for(lambda: len(out.seqs("there")) >= 3)
    finally:
        d.request_stop()
        t.join(5.0)
    assert status == [0]


def test_what_a_stop_cuts_off_is_counted(caplog: pytest.LogCaptureFixture) -> None:
    # A replay into an output that never finishes a write: at the stop, the pairs still
    # queued or in delivery are counted, and the stuck output is abandoned in time.
    class Stuck(Output):
        name = "stuck"

        def __init__(self) -> None:
            self.release = threading.Event()

        def write(self, result: PairResult) -> None:
            self.release.wait(10)

    out = Stuck()
    cfg = config({"rec": {"backend": "replay", "source": str(FAKES / "d435.mcap"), "speed": 0}})
    d = Daemon(cfg, outputs=[out])
    d._output_specs = lambda: [OutputSpec(out, "block", 2)]  # type: ignore[method-assign]
    threading.Timer(1.0, d.request_stop).start()
    t0 = time.monotonic()
    assert d.run() == 0
    # The stop at 1 s, the stop budget, and room for a loaded machine: sitting the stuck
    # write out would take its 10 s.
    assert time.monotonic() - t0 < 1.0 + STOP_BUDGET_S + 1.5
    out.release.set()
    assert d.pipeline is not None
    assert d.pipeline.abandoned["rec"] > 0
    assert d.pipeline.output_stats()["stuck"].abandoned == 3  # one in the write, two queued
    assert "pairs not delivered at the stop" in caplog.text


class CollectPoses(Collect):
    """An output that uses no colours (as the JSON, text and Zenoh outputs)."""

    name = "poses"
    takes_color = False


def _colour_shapes(outputs: list[Output], decode: str | None = None) -> list[Collect]:
    opts: dict[str, object] = {"backend": "replay", "source": str(FAKES / "d435.mcap"), "speed": 0}
    if decode is not None:
        opts["color_decode"] = decode
    assert Daemon(config({"a": opts}), outputs=outputs).run() == 0  # type: ignore[arg-type]
    return [o for o in outputs if isinstance(o, Collect)]


def test_colour_is_decoded_to_grey_when_no_output_takes_colour_images() -> None:
    """``color_decode: auto`` (the default): the fakes' JPEG colour becomes grey when every
    output says it uses no colours, and stays BGR when one takes colour images (a plug-in
    output that does not say is taken to). Detection finds the same markers either way."""
    (poses,) = _colour_shapes([CollectPoses()])
    assert poses.results and {r.pair.color.image.ndim for r in poses.results} == {2}
    assert all(r.pair.color.metadata.get("decoded_grey") for r in poses.results)
    both = _colour_shapes([CollectPoses(), Collect()])
    for out in both:
        assert {r.pair.color.image.shape[2:] for r in out.results} == {(3,)}
    grey_ids = [sorted(d.id for d in r.color) for r in poses.results]
    bgr_ids = [sorted(d.id for d in r.color) for r in both[0].results]
    assert grey_ids == bgr_ids and any(grey_ids)


def test_an_explicit_colour_decode_is_kept_whatever_the_outputs() -> None:
    (poses,) = _colour_shapes([CollectPoses()], "bgr")
    assert {r.pair.color.image.ndim for r in poses.results} == {3}
    (shown,) = _colour_shapes([Collect()], "grey")
    assert {r.pair.color.image.ndim for r in shown.results} == {2}
