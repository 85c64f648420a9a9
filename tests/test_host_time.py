"""Host-clock stamps: the mapping of a device clock, the pass-through domains, and every path.

The device-clock tests simulate what a camera on a busy robot sees: a device
clock with an offset and a drift, frames captured at 30 fps, and arrivals
that are only ever late, by a constant transport latency plus a one-sided,
heavy-tailed scheduling delay (mostly about a millisecond, one frame in
twenty up to 20 ms, a few stalls a minute of 50-300 ms that release frames
in a burst). The truth is the capture time on the host clock.
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from retrocam.backends import registry
from retrocam.backends.base import Camera
from retrocam.backends.replay import ReplayCamera
from retrocam.backends.synthetic import SyntheticCamera
from retrocam.cli.status_cmd import render
from retrocam.config import parse_config
from retrocam.contract import STATUS_CAMERA_KEYS, result_to_dict
from retrocam.daemon import Daemon
from retrocam.errors import EndOfStreamError, FrameTimeoutError
from retrocam.frames import FramePair
from retrocam.host_time import ClockMapper, HostTime
from retrocam.outputs import Output
from retrocam.recording import RecordingReader
from retrocam.recording.messages import time_to_ns
from retrocam.result import PairResult
from retrocam.schema import check, in_range
from tests.conftest import FAKES, REPO, synthetic_pairs, write_recording

FPS = 30.0
LATENCY_MS = 3.0
HOST0 = 1_765_950_000_000_000_000  # the host clock at the first capture (ns since the epoch)
DEVICE0 = 123_456_789_000  # the device clock then: counted from its power-up


@dataclass
class Run:
    """A simulated stream: per frame, the true host capture time, the device stamp, the arrival."""

    host: NDArray[np.int64]
    device: NDArray[np.int64]
    arrival: NDArray[np.int64]


def simulate(seed: int, seconds: float, drift_ppm: float = 50.0, fps: float = FPS) -> Run:
    """A device clock running ``drift_ppm`` fast, and arrivals late by latency plus jitter."""
    rng = np.random.default_rng(seed)
    n = int(seconds * fps)
    # Captures on the host clock: the frame period plus up to 0.2 ms of sensor jitter.
    host = HOST0 + np.round(np.arange(n) * 1e9 / fps).astype(np.int64)
    host += rng.integers(0, 200_000, n)
    device = DEVICE0 + np.round((host - HOST0) * (1 + drift_ppm * 1e-6)).astype(np.int64)
    delay = rng.exponential(0.8e6, n)  # scheduling: about a millisecond
    tail = rng.random(n) < 0.05  # one frame in twenty: a heavy tail, up to 20 ms
    delay[tail] += np.minimum(20e6, (rng.pareto(1.5, int(tail.sum())) + 1) * 1e6)
    for start in rng.choice(n - 30, size=max(1, int(seconds / 20)), replace=False):
        # A stall (page fault, GC, a busy core): frames queue, then come in a burst.
        stall = rng.uniform(50e6, 300e6)
        k = np.arange(start, min(n, start + int(stall * fps / 1e9) + 1))
        delay[k] = np.maximum(delay[k], host[start] + stall - host[k] + (k - start) * 0.3e6)
    arrival = host + round(LATENCY_MS * 1e6) + delay.astype(np.int64)
    return Run(host, device, arrival)


def mapped(run: Run, mapper: ClockMapper) -> NDArray[np.int64]:
    return np.array(
        [mapper.map(int(d), int(a)) for d, a in zip(run.device, run.arrival, strict=True)]
    )


def errors_ms(run: Run, stamps: NDArray[np.int64]) -> NDArray[np.float64]:
    return np.abs(stamps - run.host).astype(np.float64) / 1e6


# -- the mapping of a device clock ----------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_a_drifting_clock_is_mapped_within_a_millisecond_after_one_second(seed: int) -> None:
    run = simulate(seed, 180.0, drift_ppm=50.0)
    mapper = ClockMapper(latency_ns=round(LATENCY_MS * 1e6))
    err = errors_ms(run, mapped(run, mapper))
    # Settled after 1 s (measured worst over these seeds: 0.21 ms from 0.5 s on).
    assert err[int(1 * FPS) :].max() < 1.0
    # After 20 s the window holds enough near-zero delays that the error is tens of
    # microseconds (measured worst 0.024 ms); 0.2 ms leaves room for other seeds.
    assert err[int(20 * FPS) :].max() < 0.2
    assert mapper.settled
    # The host clock runs 50 ppm slower than the device's: -50 ppm, to within 2 ppm.
    assert mapper.drift_ppm == pytest.approx(-50.0, abs=2.0)
    assert mapper.resets == 0  # stalls of up to 300 ms are jitter, not a reset


@pytest.mark.parametrize("drift_ppm", [-1000.0, 1100.0])
def test_a_far_off_clock_is_mapped_too(drift_ppm: float) -> None:
    # The Kinect V2's driver counts frames x 33369 us: about 1100 ppm off a 30 fps sensor.
    run = simulate(7, 60.0, drift_ppm=drift_ppm)
    mapper = ClockMapper(latency_ns=round(LATENCY_MS * 1e6))
    err = errors_ms(run, mapped(run, mapper))
    # Until the drift is estimated (2 s of frames) a level line is off by the drift times
    # the time since its lowest point; from 3 s on the error is that of any clock.
    assert err[int(3 * FPS) :].max() < 1.0
    assert mapper.drift_ppm == pytest.approx(-drift_ppm, abs=5.0)


def test_stamps_never_run_backwards_nor_after_their_arrival() -> None:
    run = simulate(3, 60.0)
    latency = round(LATENCY_MS * 1e6)
    stamps = mapped(run, ClockMapper(latency_ns=latency))
    assert np.all(np.diff(stamps) >= 0)
    assert np.all(stamps <= run.arrival - latency)


def test_without_the_latency_option_stamps_are_late_by_the_latency() -> None:
    # The constant part of the delay cannot be seen in arrivals: it is what the option is for.
    run = simulate(4, 60.0)
    stamps = mapped(run, ClockMapper())
    late_ms = (stamps - run.host)[int(5 * FPS) :] / 1e6
    assert np.all(np.abs(late_ms - LATENCY_MS) < 1.0)


def test_memory_is_bounded_by_the_window() -> None:
    run = simulate(5, 300.0)
    mapper = ClockMapper(window_s=60.0, block_s=0.5)
    mapped(run, mapper)
    assert len(mapper._blocks) <= 120  # 60 s of 0.5 s blocks, whatever the run's length
    assert len(mapper._residuals) <= 300


def test_a_device_clock_reset_starts_the_mapping_again() -> None:
    run = simulate(6, 120.0)
    cut = int(60 * FPS)
    # At 60 s the camera restarts its clock from zero (a firmware reset, a USB re-enumeration).
    run.device[cut:] = run.device[cut:] - run.device[cut] + 1_000_000
    mapper = ClockMapper(latency_ns=round(LATENCY_MS * 1e6))
    err = errors_ms(run, mapped(run, mapper))
    assert mapper.resets == 1
    assert err[int(1 * FPS) : cut].max() < 1.0
    # After the reset it settles as it did at the start: within 1 ms after a second.
    assert err[cut + int(1 * FPS) :].max() < 1.0


def test_a_device_clock_that_jumps_ahead_starts_the_mapping_again() -> None:
    run = simulate(8, 60.0)
    cut = int(30 * FPS)
    run.device[cut:] += (
        5_000_000_000  # 5 s ahead without 5 s passing: arrivals would precede captures
    )
    mapper = ClockMapper(latency_ns=round(LATENCY_MS * 1e6))
    err = errors_ms(run, mapped(run, mapper))
    assert mapper.resets == 1
    assert err[cut + int(1 * FPS) :].max() < 1.0


def test_a_wrapping_clock_is_unwrapped_without_a_reset() -> None:
    wrap = (1 << 32) * 1000  # RealSense hardware_clock: 32-bit microseconds, 71.6 minutes
    run = simulate(9, 60.0)
    # The counter wraps 30 s into the run.
    run.device = (run.device - run.device[int(30 * FPS)] + wrap) % wrap
    mapper = ClockMapper(latency_ns=round(LATENCY_MS * 1e6), wrap_ns=wrap)
    err = errors_ms(run, mapped(run, mapper))
    assert mapper.resets == 0
    assert err[int(1 * FPS) :].max() < 1.0


def test_a_clock_that_stops_while_frames_stop_starts_the_mapping_again() -> None:
    # A driver that counts frames (the Kinect V2's) stamps nothing for a 2 s hiccup: its
    # clock stops while the host's runs on, and every later arrival looks 2 s late.
    run = simulate(10, 40.0)
    cut = int(20 * FPS)
    run.host[cut:] += 2_000_000_000
    run.arrival[cut:] += 2_000_000_000
    mapper = ClockMapper(latency_ns=round(LATENCY_MS * 1e6))
    err = errors_ms(run, mapped(run, mapper))
    assert mapper.resets == 1  # after reset_after_s (1 s) of frames all that late
    assert err[cut + int(2.5 * FPS) :].max() < 1.0


# -- the domains -----------------------------------------------------------------------------------


def _with_domain(pair: FramePair, domain: str | None, stamp: int, arrival: int) -> FramePair:
    meta = {} if domain is None else {"timestamp_domain": domain}
    color = replace(pair.color, stamp_ns=stamp, host_stamp_ns=arrival, metadata=meta)
    return replace(pair, color=color, host_stamp=None, stamp_source="")


def test_global_and_system_time_pass_through(d435_pairs: list[FramePair]) -> None:
    stamp, arrival = HOST0, HOST0 + 7_000_000
    ht = HostTime(latency_ms=2.0)
    out = ht.stamp(_with_domain(d435_pairs[0], "global_time", stamp, arrival))
    assert (out.host_stamp, out.stamp_source) == (stamp, "global_time")  # the SDK's own mapping
    assert out.stamp_ns == stamp
    state = ht.state().as_dict()
    assert (state["source"], state["offset_ms"], state["drift_ppm"]) == ("global_time", 0.0, 0.0)
    assert state["residual_p99_ms"] == pytest.approx(5.0, abs=1e-6)  # 7 ms late, 2 expected
    ht = HostTime(latency_ms=2.0)
    out = ht.stamp(_with_domain(d435_pairs[0], "system_time", stamp, arrival))
    # system_time is the SDK's arrival time: less the configured latency.
    assert (out.host_stamp, out.stamp_source) == (stamp - 2_000_000, "system_time")
    assert ht.state().source == "system_time"


@pytest.mark.parametrize(
    "domain", ["hardware_clock", "openni2 (driver, placed on the host clock)", None]
)
def test_device_clocks_and_unknown_domains_are_mapped(
    d435_pairs: list[FramePair], domain: str | None
) -> None:
    ht = HostTime()
    run = simulate(11, 5.0)
    for d, a in zip(run.device[:150], run.arrival[:150], strict=True):
        out = ht.stamp(_with_domain(d435_pairs[0], domain, int(d), int(a)))
        assert out.stamp_source == "mapped"
        assert out.stamp_ns == d  # the device stamp is kept
    assert out.host_stamp is not None
    # Without the latency option a stamp is its earliest arrival: capture + latency.
    assert abs(out.host_stamp - (run.host[149] + LATENCY_MS * 1e6)) < 1e6
    state = ht.state()
    assert state.source == "mapped" and state.settled
    # The percentile sees the jitter, here including a stall of up to 300 ms.
    assert state.residual_p99_ms is not None and 0 <= state.residual_p99_ms < 320


def test_a_stamp_the_backend_set_is_kept(d435_pairs: list[FramePair]) -> None:
    pair = replace(d435_pairs[0], host_stamp=42, stamp_source="recorded")
    assert HostTime().stamp(pair) is pair


# -- real backends ---------------------------------------------------------------------------------


def test_a_paced_synthetic_camera_stamps_real_time() -> None:
    # 4 fps: slow enough for this machine to render every frame in time.
    with SyntheticCamera(preset="d435", frames=5, speed=1.0, fps=4.0) as cam:
        pairs = []
        for pair in cam.pairs():
            pairs.append(pair)
            arrived = time.time_ns()
            # Stamped when the frame fell due, before its rendering: never after it arrived.
            assert pairs[-1].host_stamp_ns <= arrived
            assert arrived - pairs[-1].host_stamp_ns < 2e9
        state = cam.clock_state()
    assert {p.stamp_source for p in pairs} == {"synthetic"}
    steps = np.diff([p.host_stamp_ns for p in pairs])
    assert np.all(steps == np.diff([p.stamp_ns for p in pairs]))  # speed 1: device steps
    assert state.source == "synthetic"


def test_an_unpaced_synthetic_camera_stamps_its_simulated_clock() -> None:
    pairs = synthetic_pairs("d435", 3)
    assert [p.host_stamp_ns for p in pairs] == [p.stamp_ns for p in pairs]
    assert {p.stamp_source for p in pairs} == {"synthetic"}


def test_replayed_fakes_carry_their_header_stamps_as_recorded() -> None:
    with ReplayCamera("d435", source=FAKES / "d435.mcap", speed=0) as cam:
        pairs = list(cam.pairs())
    with RecordingReader(FAKES / "d435.mcap") as reader:
        headers = [
            time_to_ns(m.header.stamp)
            for topic, _, m in reader.messages(list(reader.topics))
            if topic.startswith("/d435/color/image")
        ]
    assert [p.host_stamp_ns for p in pairs] == headers
    assert {p.stamp_source for p in pairs} == {"recorded"}


def test_a_software_d435_on_its_hardware_clock_is_mapped() -> None:
    pytest.importorskip("pyrealsense2")
    from retrocam.backends.realsense import RealSenseCamera
    from tests.backends.realsense_device import SoftwareD435

    sw = SoftwareD435(clock="hardware")
    pairs: list[FramePair] = []
    arrivals: list[int] = []
    with RealSenseCamera("front", device=sw.device, latency_ms=1.5).open() as cam:
        sw.start(fps=30.0)
        try:
            deadline = time.monotonic() + 20.0
            while len(pairs) < 60 and time.monotonic() < deadline:
                try:
                    pairs.append(cam.read(0.5))
                    arrivals.append(pairs[-1].color.host_stamp_ns)
                except FrameTimeoutError:  # start-up: the syncer holds the first frames
                    continue
        finally:
            sw.stop()
        state = cam.clock_state()
    assert len(pairs) >= 30
    assert {p.color.metadata["timestamp_domain"] for p in pairs} == {"hardware_clock"}
    assert {p.stamp_source for p in pairs} == {"mapped"}
    # The device counts from its power-up (about 1 s); the host stamps are now-ish, each
    # before its arrival less the latency, and within the stream's scheduling delays of it.
    assert pairs[0].stamp_ns < 10e9
    for p, a in zip(pairs, arrivals, strict=True):
        assert p.host_stamp_ns <= a - 1_500_000
        assert a - p.host_stamp_ns < 0.5e9
    assert np.all(np.diff([p.host_stamp_ns for p in pairs]) >= 0)
    assert state.source == "mapped" and state.latency_ms == 1.5
    assert state.offset_ms > 1.6e12  # host minus device: about the UNIX time of power-up


def test_a_software_d435_on_global_time_passes_through() -> None:
    pytest.importorskip("pyrealsense2")
    from retrocam.backends.realsense import RealSenseCamera
    from tests.backends.realsense_device import SoftwareD435, read_pairs

    sw = SoftwareD435()
    with RealSenseCamera("front", device=sw.device).open() as cam:
        pairs = read_pairs(cam, 3, sw)
    assert {p.stamp_source for p in pairs} == {"global_time"}
    assert [p.host_stamp_ns for p in pairs] == [p.stamp_ns for p in pairs]


# -- the daemon, the contract, the status ----------------------------------------------------------


@dataclass(frozen=True)
class DriftingOptions:
    """A synthetic D435 whose stamps are on a drifting device clock."""

    frames: int = field(default=90, metadata={"doc": "pairs, then the end"})
    drift_ppm: float = field(default=200.0, metadata={"doc": "device clock rate error"})
    latency_ms: float = field(
        default=0.0, metadata={**check(in_range(0, 1000)), "doc": "subtracted from host stamps"}
    )


class DriftingCamera(Camera):
    """The synthetic D435's images, paced at 30 fps, stamped on a drifting ``hardware_clock``."""

    Options = DriftingOptions
    options: DriftingOptions

    def _open(self) -> None:
        self._source = SyntheticCamera(self.name, preset="d435", speed=0, frames=1).open()
        self._pair = self._source.read()
        self._n = 0
        self._t0 = time.monotonic()
        self._wall0 = time.time_ns()
        self.truth: list[int] = []
        self.arrivals: list[int] = []  # each pair's host_stamp_ns: when it was read

    def _close(self) -> None:
        self._source.close()

    def _read_pair(self, timeout: float | None) -> FramePair | None:
        if self._n >= self.options.frames:
            raise EndOfStreamError("drifting: end")
        if time.monotonic() > self._t0 + (self._n + 1) / FPS:
            # Read a whole period late (a starved reader): as a device's one-frame queue
            # does, hand out the newest frame and drop the rest, rather than frames that
            # arrive later and later (an arrival slope that no mapping can tell from drift).
            self._n = int((time.monotonic() - self._t0) * FPS)
            if self._n >= self.options.frames:
                raise EndOfStreamError("drifting: end")
        due = self._t0 + self._n / FPS
        # The exposure is at `due` (the sensor's clock); waking up late is part of the delay.
        captured = self._wall0 + round(self._n / FPS * 1e9)
        time.sleep(max(0.0, due - time.monotonic()))
        device = round(self._n / FPS * 1e9 * (1 + self.options.drift_ppm * 1e-6)) + DEVICE0
        # The USB transfer; every fourth frame is held 5 ms more (a busy driver queue), so
        # that there are late reads for the mapping to see through on any machine.
        time.sleep(0.007 if self._n % 4 == 3 else 0.002)
        meta = {"timestamp_domain": "hardware_clock"}
        color = replace(
            self._pair.color, stamp_ns=device, host_stamp_ns=self.now_ns(), metadata=meta
        )
        ir = replace(self._pair.ir, stamp_ns=device, host_stamp_ns=color.host_stamp_ns)
        self.truth.append(captured)
        self.arrivals.append(color.host_stamp_ns)
        self._n += 1
        return replace(self._pair, color=color, ir=ir, host_stamp=None, stamp_source="")


class Collect(Output):
    name = "collect"

    def __init__(self) -> None:
        self.lines: list[dict[str, Any]] = []
        self.lock = threading.Lock()

    def write(self, result: PairResult) -> None:
        with self.lock:
            self.lines.append(json.loads(json.dumps(result_to_dict(result))))

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass


def test_the_daemon_outputs_host_stamps_by_domain(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(registry.BUILTIN, "drifting", "tests.test_host_time:DriftingCamera")
    cfg = parse_config(
        {
            "cameras": {
                "dev": {"backend": "drifting", "frames": 90, "latency_ms": 2.0},
                "rec": {"backend": "replay", "source": str(FAKES / "d435.mcap"), "speed": 0},
                "sim": {"backend": "synthetic", "preset": "d435", "frames": 4, "fps": 10},
            },
            "markers": {"sizes_m": {23: 0.10}},
            "stages": [],
        },
        "test",
        REPO,
    )
    out = Collect()
    started = time.time_ns()
    d = Daemon(cfg, outputs=[out])
    assert d.run() == 0
    by_cam: dict[str, list[dict[str, Any]]] = {}
    for line in out.lines:
        by_cam.setdefault(line["camera"], []).append(line)
    dev = sorted(by_cam["dev"], key=lambda line: line["seq"])
    camera = d.runners["dev"].camera
    truth, arrivals = camera.truth, camera.arrivals  # type: ignore[attr-defined]
    assert {line["stamp_source"] for line in dev} == {"mapped"}
    seqs = np.array([line["seq"] for line in dev])
    assert len(seqs) >= 60  # a pair or two may be dropped in a busy lane, not most
    # The exposure was at `truth`; the USB transfer of 2 ms is the configured latency, so
    # what remains is the error of the mapping.
    late_ms = np.array([(line["host_stamp_ns"] - truth[line["seq"]]) / 1e6 for line in dev])
    # What the scheduler added to each read (every frame read was mapped, output or not).
    # A stamp mapped as each frame arrives can be no better than the promptest read so
    # far: the bound is that, not a figure of this machine's load (a starved reader leaves
    # no prompt frame, and every mapping then reads late). The 1 ms covers the 200 ppm
    # drift the line takes as zero until it settles (0.4 ms over 2 s) and a refit's few
    # microseconds.
    delay_ms = (np.array(arrivals) - np.array(truth)) / 1e6 - 2.0
    assert (late_ms <= np.minimum.accumulate(delay_ms)[seqs] + 1.0).all()
    assert (late_ms > -1.0).all()
    # Where some frames were read promptly (measured at a load average of 7 on 2 cores:
    # median 0.17 ms, at most 0.3 ms after 1 s), the late ones are mapped onto them: a
    # frame read 5 ms late is not stamped 5 ms late.
    after = seqs >= 30
    late_reads = delay_ms[seqs[after]] > np.min(delay_ms[:30]) + 3.0
    assert late_reads.sum() >= 10  # the held frames at least
    assert (late_ms[after][late_reads] < delay_ms[seqs[after]][late_reads] - 2.0).all()
    assert {line["stamp_source"] for line in by_cam["rec"]} == {"recorded"}
    assert [line["host_stamp_ns"] for line in by_cam["rec"]] == [
        line["stamp_ns"] for line in by_cam["rec"]
    ]  # the fakes' header stamps are their device stamps
    sim = by_cam["sim"]
    assert {line["stamp_source"] for line in sim} == {"synthetic"}
    assert all(started <= line["host_stamp_ns"] <= time.time_ns() for line in sim)
    status = d.camera_status("dev")
    assert set(status) == set(STATUS_CAMERA_KEYS)
    clock = status["clock"]
    assert clock["source"] == "mapped" and clock["latency_ms"] == 2.0
    assert clock["resets"] == 0
    # 200 ppm fast; over a 3 s run the envelope's scatter (tenths of a ms over half the
    # window) allows about 100 ppm of error in the slope.
    assert clock["drift_ppm"] == pytest.approx(-200.0, abs=100.0)
    assert d.camera_status("rec")["clock"]["source"] == "recorded"
    # `retrocam status` shows it, one line a camera.
    text = render(d.status())
    assert "clock mapped, drift -" in text  # the device runs fast: the host is slower
    assert "clock recorded" in text and "clock synthetic" in text


# -- recordings ------------------------------------------------------------------------------------


def test_recordings_stamp_headers_with_host_time_and_replay_it(
    tmp_path: Path, d435_pairs: list[FramePair]
) -> None:
    offset = 1_765_950_000_000_000_000 - d435_pairs[0].stamp_ns
    pairs = [
        replace(p, host_stamp=p.stamp_ns + offset + 1234, stamp_source="mapped") for p in d435_pairs
    ]
    path = write_recording(tmp_path / "rec.mcap", pairs)
    headers: dict[str, list[int]] = {}
    logs: dict[str, list[int]] = {}
    metas: list[dict[str, Any]] = []
    with RecordingReader(path) as reader:
        for topic, log_ns, msg in reader.messages(list(reader.topics)):
            if topic.endswith("/metadata"):
                meta = json.loads(msg.data)
                if topic.endswith("color/metadata"):
                    metas.append(meta)
                continue
            if hasattr(msg, "header"):
                headers.setdefault(topic, []).append(time_to_ns(msg.header.stamp))
            elif hasattr(msg, "transforms"):
                for t in msg.transforms:
                    headers.setdefault(topic, []).append(time_to_ns(t.header.stamp))
            logs.setdefault(topic, []).append(log_ns)
    host = [p.host_stamp_ns for p in pairs]
    color_image = next(t for t in headers if t.startswith("/d435/color/image"))
    ir_image = next(t for t in headers if t.startswith("/d435/ir/image"))
    assert headers[color_image] == host
    assert headers["/d435/color/camera_info"] == host
    assert headers[ir_image] == [h - p.skew_ns for h, p in zip(host, pairs, strict=True)]
    assert headers["/tf_static"] == [host[0]]
    assert set(headers["/d435/ground_truth"]) <= set(host)
    assert logs[color_image] == host  # log time = host stamp
    assert [m["stamp_ns"] for m in metas] == [p.stamp_ns for p in pairs]  # the device stamps
    assert {m["stamp_source"] for m in metas} == {"mapped"}
    with ReplayCamera("d435", source=path, speed=0) as cam:
        back = list(cam.pairs())
    assert [p.host_stamp_ns for p in back] == host
    assert [p.stamp_ns for p in back] == [p.stamp_ns for p in pairs]
    assert [p.skew_ns for p in back] == [p.skew_ns for p in pairs]
    assert {p.stamp_source for p in back} == {"recorded"}


def test_a_kinect_frame_counter_clock_is_mapped_with_its_drift(tmp_path: Path) -> None:
    pytest.importorskip("openni")
    from retrocam.backends.kinect2 import Kinect2Camera
    from tests.backends.kinect2_device import FakeOniStream, kinect_pair, write_iai_calibration

    for n in range(4):
        kinect_pair(n)  # rendered up front: a render inside a stream would look like a stall
    calib = write_iai_calibration(tmp_path / "calib", kinect_pair(0))
    streams = {"color": FakeOniStream("color"), "ir": FakeOniStream("ir")}
    # The stand-in delivers at 30 fps and stamps frame n at n x 33369 us, as the driver does:
    # its clock runs 1070 ppm fast, 8.6 ms too much over 8 s. The host clock is the one
    # stand-in beyond the driver: a frame arrives 2 ms after its due time on the true 30 fps
    # schedule, plus up to 5 ms of scheduling delay. On the real clock, arrivals depend on
    # how busy the test process is (its other threads hold the GIL), and a stretch of
    # seconds with no frame on time once moved the envelope by 800 ppm.
    rng = np.random.default_rng(3)
    t0 = time.time_ns()

    def host_clock() -> int:
        stream = streams["color" if threading.current_thread().name.endswith("color") else "ir"]
        n = stream.index - 1  # the frame read_frame just returned
        return t0 + round(n * 1e9 / 30) + 2_000_000 + int(rng.exponential(1e6)) % 5_000_000

    with Kinect2Camera(
        "kinect", uri="Dummy", calibration=calib, streams=streams, clock=host_clock
    ) as cam:
        pairs = [cam.read(timeout=3.0) for _ in range(240)]
        state = cam.clock_state()
    assert {p.stamp_source for p in pairs} == {"mapped"}
    assert np.all(np.diff([p.host_stamp_ns for p in pairs]) >= 0)
    first, last = pairs[60], pairs[-1]  # settled: 2 s of frames in
    frames = last.color.seq - first.color.seq
    assert last.stamp_ns - first.stamp_ns == frames * 33_369_000
    host_error_ms = (last.host_stamp_ns - first.host_stamp_ns - frames * 1e9 / 30) / 1e6
    # The drift is found (the simulated clocks above pin the estimator's accuracy; this
    # checks that the Kinect's counter reaches it through the backend).
    assert state.drift_ppm == pytest.approx(-1070, abs=100), state
    # So the host stamps advance at the true 30 fps, not the counter's. Each end is off by
    # about the smallest delay among its neighbours' arrivals, and the mapping at 2 s has
    # seen few: measured -2.8, -0.24 and -0.32 ms over the same runs, against the 6.5 ms
    # that the device stamps gain over these 6 s.
    assert abs(host_error_ms) < 4.0, (host_error_ms, state)
