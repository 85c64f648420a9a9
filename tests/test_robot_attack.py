"""The robot frame, the cross-camera fuser and host stamps against input that makes no sense.

Each test is a way a user's file, a camera or a detection can go wrong; the
expectation is the one docs/failure-behaviour.md states: bad configuration
costs one readable line naming the key, and a running fuser keeps publishing
whatever a bad value did not touch, counting what it had to set aside.
"""

from __future__ import annotations

import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from retrocam.config import parse_config
from retrocam.errors import ConfigError
from retrocam.fuse import MarkerPose
from retrocam.geometry import Transform
from retrocam.host_time import ClockMapper
from retrocam.outputs.worker import OutputWorker
from retrocam.robot.combine import Seen, combine, usable_covariance
from retrocam.robot.config import RobotConfig
from retrocam.robot.multi_camera import RobotFuser
from retrocam.robot.result import RobotResult
from tests.test_host_time import FPS, LATENCY_MS, Run, errors_ms, mapped, simulate
from tests.test_multi_camera import (
    COV,
    T_BASE_MARKER,
    Capture,
    _finish,
    _fuser,
    _result,
    _seen_by,
    _tree,
)

# -- configuration that validates as numbers but makes no sense --------------------------------


def _cam(**kw: object) -> dict:
    return {"backend": "synthetic", **kw}


#: name -> (the file's data, the line's start: the key path and what is wrong)
_NONSENSE: dict[str, tuple[dict, str]] = {
    "mount a million metres away": (
        {"cameras": {"a": _cam(mount={"xyz": [1e6, 0, 0]})}},
        "cameras.a.mount: xyz: 1e+06 m from the parent",
    ),
    "rpy in degrees": (
        {"cameras": {"a": _cam(mount={"rpy": [0, 0, 90]})}},
        "cameras.a.mount: rpy: 90 rad is more than a turn",
    ),
    "a transform a kilometre long": (
        {
            "cameras": {"a": _cam(mount={"parent": "mast"})},
            "robot": {"transforms": [{"child": "mast", "xyz": [0, 0, 1200]}]},
        },
        "robot.transforms[0]: xyz: 1200 m from the parent",
    ),
    "output frame is the camera's optical frame": (
        {"cameras": {"a": _cam(mount={})}, "robot": {"output_frame": "a_color_optical_frame"}},
        "robot.output_frame: 'a_color_optical_frame' is camera 'a''s frame",
    ),
    "output frame is a camera's link": (
        {
            "cameras": {"a": _cam(mount={}), "b": _cam(mount={"parent": "a_link"})},
            "robot": {"output_frame": "a_link"},
        },
        "robot.output_frame: 'a_link' is camera 'a''s frame",
    ),
    "mounted inside another camera": (
        {"cameras": {"a": _cam(mount={}), "b": _cam(mount={"parent": "a_color_optical_frame"})}},
        "cameras.b.mount.parent: 'a_color_optical_frame' is inside camera 'a'; mount on its "
        "link, 'a_link'",
    ),
    "two cameras mounted on each other": (
        {
            "cameras": {
                "a": _cam(mount={"parent": "b_link"}),
                "b": _cam(mount={"parent": "a_link"}),
            }
        },
        "cameras.a.mount.parent: the mounts and robot.transforms form a loop",
    ),
    "a transform loop nobody is mounted on": (
        {
            "cameras": {"a": _cam(mount={})},
            "robot": {"transforms": [{"parent": "x", "child": "y"}, {"parent": "y", "child": "x"}]},
        },
        "robot.transforms[0]: the mounts and robot.transforms form a loop (y -> x -> y)",
    ),
    "mounted on a disabled camera": (
        {"cameras": {"a": _cam(enabled=False, mount={}), "b": _cam(mount={"parent": "a_link"})}},
        "cameras.b.mount.parent: 'a_link' is a frame of camera 'a', which is disabled",
    ),
    "output frame without any mount": (
        {"cameras": {"a": _cam()}, "robot": {"output_frame": "base_link"}},
        "robot.output_frame: 'base_link' is set but no enabled camera has a mount",
    ),
    "prefixes that collide": (
        {"cameras": {"a_": _cam(), "a": _cam(frame_prefix="a__")}},
        "cameras.a.frame_prefix: frame 'a__link' is also camera 'a_''s",
    ),
    "zero stamp tolerance": (
        {"cameras": {"a": _cam(mount={})}, "robot": {"stamp_tolerance_ms": 0}},
        "robot.stamp_tolerance_ms: must be above 0 and at most 1000",
    ),
    "an unbounded fuser queue": (
        {"cameras": {"a": _cam(mount={})}, "robot": {"queue_size": 10**12}},
        "robot.queue_size: must be between 1 and 100000",
    ),
    "a chain that misses the output frame": (
        {
            "cameras": {"a": _cam(mount={"parent": "mast"})},
            "robot": {
                "output_frame": "base_link",
                "transforms": [{"parent": "odom", "child": "mast"}],
            },
        },
        "cameras.a.mount.parent: 'mast' is not connected to the output frame 'base_link'",
    ),
    "a frame id with a space": (
        {"cameras": {"a": _cam(mount={"parent": "base link"})}},
        "cameras.a.mount: parent: 'base link': a frame id has no spaces",
    ),
    "a unicode prefix": (
        {"cameras": {"a": _cam(frame_prefix="kämera_")}},
        "cameras.a.frame_prefix: a frame prefix starts ROS frame ids",
    ),
}


@pytest.mark.parametrize("case", sorted(_NONSENSE))
def test_nonsense_configuration_is_one_line_naming_the_key(case: str) -> None:
    data, start = _NONSENSE[case]
    with pytest.raises(ConfigError) as err:
        parse_config(data, "robot.yaml", Path("."))
    line = str(err.value)
    assert "\n" not in line
    assert line.startswith(start), line


def test_sensible_edge_cases_are_kept() -> None:
    """What is odd but meaningful stays valid: no wait at all, a full turn, a camera on
    another camera's link, a tool frame on a camera's link, 100 m exactly, an empty prefix."""
    config = parse_config(
        {
            "cameras": {
                "a": _cam(mount={"xyz": [100.0, 0, 0], "rpy": [0, 0, -6.28]}),
                "b": _cam(mount={"parent": "a_link"}, frame_prefix=""),
            },
            "robot": {"wait_ms": 0, "transforms": [{"parent": "a_link", "child": "tool"}]},
        },
        "robot.yaml",
        Path("."),
    )
    tree = config.frame_tree()
    assert tree.output_frame == "base_link"
    assert tree.mounted("b") and tree.frames("b").link == "link"


@pytest.mark.parametrize("check_only", [True, False])
def test_the_command_line_says_it_in_one_line_and_fails(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], check_only: bool
) -> None:
    from retrocam.cli.main import main

    path = tmp_path / "bad.yaml"
    path.write_text(
        "cameras:\n"
        "  a: {backend: synthetic, mount: {parent: b_link}}\n"
        "  b: {backend: synthetic, mount: {parent: a_link}}\n"
    )
    args = ["run", "--check", "-c", str(path)] if check_only else ["run", "-c", str(path)]
    assert main(args) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and "Traceback" not in err[0]
    assert "cameras.a.mount.parent: the mounts and robot.transforms form a loop" in err[0]


# -- covariances that cannot be used -------------------------------------------------------------

_NAN = COV.copy()
_NAN[1, 1] = np.nan
_INF = COV.copy()
_INF[2, 2] = np.inf
_BAD_COVARIANCES = {
    "nan": _NAN,
    "inf": _INF,
    "zero": np.zeros((6, 6)),
    "negative": -COV,
    "rank5": np.diag([1e-4, 1e-4, 1e-4, 1e-4, 1e-4, 0.0]),
}


@pytest.mark.parametrize("kind", sorted(_BAD_COVARIANCES))
def test_a_bad_covariance_is_recognised(kind: str) -> None:
    assert not usable_covariance(_BAD_COVARIANCES[kind])
    assert usable_covariance(COV)
    assert usable_covariance(COV * 1e-20)  # tiny but positive definite: kept


def _two_camera_run(bad: np.ndarray) -> tuple[Capture, dict]:
    """Both cameras see marker 7 for three instants; left's third pose carries ``bad``."""
    tree = _tree()
    capture = Capture()
    fuser, worker = _fuser(tree, capture)
    for seq in (1, 2, 3):
        left = _seen_by(tree, "left")
        if seq == 3:
            left = MarkerPose(7, ("color",), left.T_color_marker, cov=bad)
        fuser.submit(_result("left", seq, [left]))
        fuser.submit(_result("right", seq, [_seen_by(tree, "right")]))
        time.sleep(0.02)  # each instant is over before the next begins
    _finish(fuser, worker)
    return capture, fuser.counters()


@pytest.mark.parametrize("kind", sorted(_BAD_COVARIANCES))
def test_a_bad_covariance_does_not_poison_the_fused_pose(kind: str) -> None:
    """A NaN, infinite or singular covariance from one camera: that camera's pose is kept
    without it, the other camera's pose (with its covariance) is the published one, and
    the fuser neither fails nor holds the instant back. Before, a singular matrix made
    the fuser retry the instant in a loop (hundreds of errors) and never publish it, and
    a NaN one was published as the marker's covariance."""
    capture, counters = _two_camera_run(_BAD_COVARIANCES[kind])
    assert counters["errors"] == 0
    assert counters["bad_covariance"] == 1
    assert counters["pending"] == 0
    third = [r for _, r in capture.robot if r.stamp_ns == _result("left", 3, []).pair.host_stamp_ns]
    assert len(third) == 1 and len(third[0].markers) == 1
    m = third[0].markers[0]
    assert m.cov is not None and np.isfinite(m.cov).all()
    weights = {c.camera: c.weight for c in m.contributions}
    assert weights == {"left": 0.0, "right": 1.0}
    # The published pose is right's own, exactly where the marker is (1e-9: rounding).
    assert np.allclose(m.T_frame_marker.t, T_BASE_MARKER.t, atol=1e-9)
    assert np.allclose(m.cov, third[0].markers[0].contributions[1].cov)


def test_a_bad_covariance_of_a_single_camera_is_published_without_one() -> None:
    tree = _tree()
    capture = Capture()
    fuser, worker = _fuser(tree, capture)
    p = _seen_by(tree, "left")
    fuser.submit(_result("left", 1, [MarkerPose(7, ("color",), p.T_color_marker, cov=_NAN)]))
    _finish(fuser, worker)
    [(_, r)] = capture.robot
    assert r.markers[0].cov is None
    assert fuser.counters()["bad_covariance"] == 1


def test_an_unmounted_cameras_bad_covariance_is_removed_too() -> None:
    tree = _tree(mounted=("left",), extra=("front",))
    capture = Capture()
    fuser, worker = _fuser(tree, capture)
    fuser.submit(_result("front", 1, [MarkerPose(3, ("color",), T_BASE_MARKER, cov=_INF)]))
    _finish(fuser, worker)
    [(_, r)] = capture.robot
    assert r.markers[0].cov is None and r.markers[0].contributions[0].cov is None
    assert fuser.counters()["bad_covariance"] == 1


def test_combine_fuses_only_the_poses_with_a_covariance() -> None:
    """Mixed: a pose without a covariance gets weight 0, not an equal share."""
    far = Transform.from_euler_xyz((0.0, 0.0, 0.0), (9.0, 9.0, 9.0))
    seen = [
        Seen("a", 1, 0, T_BASE_MARKER, COV),
        Seen("b", 1, 0, T_BASE_MARKER, COV),
        Seen("c", 1, 0, far, None),
    ]
    m = combine(7, 0.15, seen, 0.999)
    assert [round(c.weight, 6) for c in m.contributions] == [0.5, 0.5, 0.0]
    assert np.allclose(m.T_frame_marker.t, T_BASE_MARKER.t, atol=1e-9)
    assert m.consistent is True and m.cov is not None


# -- host stamps of odd clocks ---------------------------------------------------------------------


@pytest.mark.parametrize("drift_ppm", [-10000.0, 10000.0])
def test_a_clock_one_percent_off_is_mapped_not_reset(drift_ppm: float) -> None:
    """A device clock 1 % off (a frame counter multiplied by the wrong period) is still a
    line. Before, the fit's slope was clamped at 5000 ppm: the stamps then slid away from
    the arrivals until a reset, 20 ms off at +1 % and 100 ms off at -1 %."""
    run = simulate(7, 30.0, drift_ppm=drift_ppm)
    latency = round(LATENCY_MS * 1e6)
    mapper = ClockMapper(latency_ns=latency)
    stamps = mapped(run, mapper)
    err = errors_ms(run, stamps)
    # From 3 s on (the drift is estimated from 2 s of frames) within a millisecond, as
    # any other clock (measured 0.1 ms); before it, a level line is off by up to
    # 1 % of the 2 s (measured 17 ms), which is what the bound of the first 3 s allows.
    assert err[int(3 * FPS) :].max() < 1.0
    assert err.max() < 25.0
    assert mapper.resets == 0
    assert mapper.drift_ppm == pytest.approx(-drift_ppm / (1 + drift_ppm * 1e-6), rel=0.01)
    assert np.all(np.diff(stamps) >= 0) and np.all(stamps <= run.arrival - latency)


@pytest.mark.parametrize("stops_at_s", [0.0, 5.0])
def test_a_device_clock_that_stops_is_stamped_by_arrival(stops_at_s: float) -> None:
    """Device stamps of 0 on every frame (a driver that leaves them out), or a clock that
    freezes after 5 s. Before, every frame from then on got one and the same host stamp
    (the error grew to the length of the run: 10 s); now, from ``reset_ms`` after the
    clock stopped, each is stamped by its arrival less the latency."""
    run = simulate(4, 10.0)
    k = int(stops_at_s * FPS)
    device = run.device.copy()
    device[k:] = 0 if k == 0 else device[k]
    latency = round(LATENCY_MS * 1e6)
    mapper = ClockMapper(latency_ns=latency)
    stamps = mapped(Run(run.host, device, run.arrival), mapper)
    err = errors_ms(run, stamps)
    # The first frame stamped by arrival: reset_ms (100 ms) of arrivals after the stamp
    # last moved (three or four frames at 30 fps).
    first = int(np.argmax(run.arrival - run.arrival[k] > 100_000_000))
    assert k < first <= k + 10
    assert mapper.stopped == len(stamps) - first
    assert np.all(stamps[first:] == np.maximum.accumulate(run.arrival - latency)[first:])
    # By arrival the error is the frame's scheduling delay: median 0.6 ms in this
    # simulation, the stalls up to 300 ms in its tail.
    assert np.median(err[first:]) < 1.5
    if k:  # while the clock ran it was mapped as any other (measured at most 0.9 ms)
        assert err[int(FPS) : k].max() < 1.0
    assert np.all(np.diff(stamps) >= 0) and np.all(stamps <= run.arrival - latency)


# -- recordings: the wait is for the other recording, not for the wall clock -------------------


def _lossless_fuser(queue_size: int = 64) -> tuple[RobotFuser, OutputWorker, Capture]:
    tree = _tree()
    capture = Capture()
    worker = OutputWorker(capture, "block", 1000)
    worker.start()
    fuser = RobotFuser(tree, RobotConfig(queue_size=queue_size), [worker], lambda i: 0.15)
    fuser.expect("left")
    fuser.expect("right")
    fuser.start()
    return fuser, worker, capture


def test_a_recording_waits_for_the_other_recording_however_long_it_takes() -> None:
    """Replayed as fast as it goes, one recording may run ahead of the other by far more
    than a frame interval. Before, the wait was wall-clock (one frame interval), so which
    poses were fused depended on the machine's speed: two runs of the same two synthetic
    recordings fused 2 and 8 of ~60 markers and dropped 16 and 40 as late."""
    fuser, worker, capture = _lossless_fuser()
    tree = fuser.tree
    assert fuser.submit(_result("left", 1, [_seen_by(tree, "left")]), lossless=True)
    time.sleep(0.3)  # ten frame intervals: a live camera would have been given up
    assert capture.robot == []
    assert fuser.submit(_result("right", 1, [_seen_by(tree, "right")]), lossless=True)
    _finish(fuser, worker)
    [(_, r)] = capture.robot
    assert r.markers[0].cameras == ("left", "right")
    c = fuser.counters()
    assert (c["fused"], c["single"], c["late"], c["timeouts"]) == (1, 0, 0, 0)


def test_a_recording_that_ended_is_not_waited_for() -> None:
    fuser, worker, capture = _lossless_fuser()
    tree = fuser.tree
    assert fuser.submit(_result("left", 1, [_seen_by(tree, "left")]), lossless=True)
    time.sleep(0.05)
    assert capture.robot == []
    fuser.finish("right")
    deadline = time.monotonic() + 2.0
    while not capture.robot and time.monotonic() < deadline:
        time.sleep(0.01)
    # Published at once on finish (well within the fuser's 0.1 s poll), not at close.
    assert len(capture.robot) == 1 and capture.robot[0][1].markers[0].cameras == ("left",)
    _finish(fuser, worker)


def test_a_recording_far_ahead_is_held_back_not_buffered_without_bound() -> None:
    """The recording that runs ahead waits in ``submit`` once ``queue_size`` of its
    instants wait for the other one; the other's results release it."""
    fuser, worker, _ = _lossless_fuser(queue_size=3)
    tree = fuser.tree
    handed: list[int] = []

    def left() -> None:
        for seq in range(1, 11):
            fuser.submit(_result("left", seq, [_seen_by(tree, "left")]), lossless=True)
            handed.append(seq)

    thread = threading.Thread(target=left)
    thread.start()
    time.sleep(0.4)
    # Three instants held for right, and at most the inbox's three results besides.
    assert 3 <= len(handed) <= 6, handed
    for seq in range(1, 11):
        fuser.submit(_result("right", seq, [_seen_by(tree, "right")]), lossless=True)
    thread.join(5.0)
    assert not thread.is_alive() and len(handed) == 10
    _finish(fuser, worker)
    c = fuser.counters()
    assert (c["fused"], c["single"], c["late"], c["dropped"]) == (10, 0, 0, 0)


def test_two_replayed_cameras_fuse_the_same_way_every_run(tmp_path: Path) -> None:
    """Two synthetic cameras replayed as fast as they go (lossless, like recordings), with
    the default wait, through the daemon: every instant is fused from both, each time;
    the shorter one's end leaves the rest to the longer one at once."""
    from retrocam.daemon import Daemon

    mount = {"xyz": [0.1, 0.0, 0.5], "rpy": [0.0, 0.1, 0.0]}
    cam = {"backend": "synthetic", "preset": "d435", "speed": 0, "mount": mount}
    runs = []
    for _ in range(2):
        cfg = parse_config(
            {
                "cameras": {
                    "a": {**cam, "seed": 1, "frames": 10},
                    "b": {**cam, "seed": 2, "frames": 6},
                },
                "outputs": [{"jsonl": {"path": str(tmp_path / "p.jsonl")}}],
            },
            "test",
            tmp_path,
        )
        daemon = Daemon(cfg)
        assert daemon.run() == 0
        c = daemon.status()["robot"]
        runs.append({k: c[k] for k in ("fused", "single", "late", "results_out", "dropped")})
    # The synthetic scene has two markers in view of both cameras (measured).
    assert (
        runs[0]
        == runs[1]
        == {
            "fused": 12,
            "single": 8,
            "late": 0,
            "results_out": 10,
            "dropped": 0,
        }
    )


# -- outputs that stall, and the fuser's own queue ------------------------------------------------


class _Stuck(Capture):
    """An output whose robot writes hang until released."""

    def __init__(self) -> None:
        super().__init__()
        self.release = threading.Event()

    def write_robot(self, result: RobotResult) -> None:
        self.release.wait(5.0)
        super().write_robot(result)


def test_a_stalled_output_drops_robot_results_and_holds_up_nobody() -> None:
    tree = _tree()
    stuck = _Stuck()
    worker = OutputWorker(stuck, "drop_oldest", 2)
    worker.start()
    fuser = RobotFuser(tree, RobotConfig(), [worker], lambda i: 0.15)
    fuser.start()
    started = time.monotonic()
    for seq in range(1, 21):  # only left: each instant goes out at once
        assert fuser.submit(_result("left", seq, [_seen_by(tree, "left")]))
    deadline = time.monotonic() + 2.0
    while fuser.counters()["results_out"] < 20 and time.monotonic() < deadline:
        time.sleep(0.01)
    # The fuser handed all 20 on within a fraction of a second, the output writing none
    # beyond the one it hangs in (2 s is the bound for a loaded machine).
    assert fuser.counters()["results_out"] == 20
    assert time.monotonic() - started < 2.0
    # One being written (if the output's thread took it in time) and two queued.
    assert worker.stats().dropped_by_camera.get("robot", 0) in (17, 18)
    stuck.release.set()
    fuser.close()
    assert fuser.join(2.0)
    assert worker.close(2.0)
    # Every result is written or counted as dropped: nothing vanishes.
    assert len(stuck.robot) + worker.stats().dropped_by_camera["robot"] == 20


def test_a_full_fuser_queue_drops_the_oldest_live_result_and_counts_it() -> None:
    tree = _tree()
    capture = Capture()
    worker = OutputWorker(capture, "drop_oldest", 1000)
    fuser = RobotFuser(tree, RobotConfig(queue_size=4), [worker], lambda i: 0.15)
    # Not started: nothing leaves the inbox, so it overflows.
    for seq in range(1, 11):
        assert fuser.submit(_result("left", seq, []))
    assert fuser.counters()["dropped"] == 6
    worker.start()
    fuser.start()
    _finish(fuser, worker)
    assert [r.stamp_ns for _, r in capture.robot] == [
        _result("left", seq, []).pair.host_stamp_ns for seq in range(7, 11)
    ]


# -- cameras at different rates ------------------------------------------------------------------


def test_a_slower_camera_is_not_waited_for_between_its_frames() -> None:
    """Left at 30 fps, right at 15 fps, both seeing the marker, fed in real time. Right has
    no frame at left's every other stamp; before, each of those instants waited for it
    until its next frame (33-66 ms: the 30 fps camera's p90 added latency was 54 ms).
    Now only the instants with a right frame due wait, and none times out once right's
    interval is known.

    ``recent_frames`` 10 (660 ms of right's frames) keeps right counted as delivering
    through a stall of the whole process (200 ms seen in CI), which would otherwise end
    its 3-frame window and leave an instant unwaited for; the pacing of its frames, not
    its liveness, is what this test is about."""
    tree = _tree()
    capture = Capture()
    fuser, worker = _fuser(tree, capture, recent_frames=10)
    t0 = time.monotonic()
    n = 24
    for k in range(n):
        while time.monotonic() < t0 + k / 30.0:
            time.sleep(0.001)
        fuser.submit(_result("left", k, [_seen_by(tree, "left")]))
        if k % 2 == 0:
            fuser.submit(_result("right", k, [_seen_by(tree, "right")]))
    _finish(fuser, worker)
    c = fuser.counters()
    even = n // 2
    # The first instant knows nobody yet (single); every later even one is fused.
    assert c["fused"] == even - 1
    assert c["single"] == 1 + n // 2
    # Waits: at most one per even instant (left's result comes first), none at odd ones.
    assert c["waits"] <= even
    # Until right has sent two results its interval is taken as 33 ms: the first odd
    # instant waits for it, once.
    assert c["timeouts"] <= 1
    assert c["late"] == 1  # right's first pose: left's went out at once


# -- shutdown while the fuser waits ----------------------------------------------------------------


def test_close_while_waiting_publishes_at_once_and_ends_the_thread() -> None:
    """wait_ms at its largest (1 s): a stop does not sit it out. What waits is published
    without waiting (nothing promised is lost), and the thread ends."""
    tree = _tree()
    capture = Capture()
    fuser, worker = _fuser(tree, capture, wait_ms=1000.0)
    for seq in (1, 2):
        fuser.submit(_result("left", seq, [_seen_by(tree, "left")]))
        fuser.submit(_result("right", seq, [_seen_by(tree, "right")]))
    time.sleep(0.05)
    fuser.submit(_result("left", 3, [_seen_by(tree, "left")]))  # right is waited for
    time.sleep(0.05)
    assert fuser.counters()["pending"] >= 1
    started = time.monotonic()
    fuser.close()
    assert fuser.join(0.5)  # measured ~0.1 s at most: the fuser's poll
    assert time.monotonic() - started < 0.5
    assert worker.close(1.0)
    third = [r for _, r in capture.robot if r.stamp_ns == _result("left", 3, []).pair.host_stamp_ns]
    assert len(third) == 1 and third[0].markers[0].cameras == ("left",)
    assert not [t for t in threading.enumerate() if t is fuser._thread and t.is_alive()]


def test_a_stop_releases_a_recording_held_back_in_submit() -> None:
    fuser, worker, _ = _lossless_fuser(queue_size=1)
    tree = fuser.tree
    stop = threading.Event()
    returned: list[bool] = []

    def left() -> None:
        for seq in range(1, 6):
            returned.append(
                fuser.submit(_result("left", seq, [_seen_by(tree, "left")]), True, stop)
            )

    thread = threading.Thread(target=left)
    thread.start()
    time.sleep(0.3)
    assert thread.is_alive()  # held back: right never comes
    stop.set()
    thread.join(1.0)
    assert not thread.is_alive() and returned[-1] is False
    fuser.halt()
    assert fuser.join(1.0)
    assert worker.close(1.0)


def test_clock_status_is_finite_json_for_every_odd_clock() -> None:
    """Status JSON cannot hold NaN: the clock state after resets, wraps, a stopped clock,
    stamps of 0 and negative ones, is made of finite numbers."""
    import json

    from retrocam.host_time import HostTime
    from tests.conftest import synthetic_pairs

    pairs = synthetic_pairs(frames=3)
    for device in ([0, 0, 0], [-5, -4, -3], [10**18, 5, 2**40], [7, 7, 7]):
        ht = HostTime(latency_ms=2.0)
        arrival = 1_765_950_000_000_000_000
        for pair, d in zip(pairs, device, strict=True):
            color = replace(pair.color, stamp_ns=d, host_stamp_ns=arrival, metadata={})
            stamped = ht.stamp(replace(pair, color=color, host_stamp=None))
            assert stamped.host_stamp is not None and stamped.host_stamp <= arrival - 2_000_000
            arrival += 200_000_000
        json.dumps(ht.state().as_dict(), allow_nan=False)


@pytest.mark.parametrize("fps", [6.0, 90.0])
def test_a_hardware_clock_wraps_at_six_and_ninety_fps_without_a_reset(fps: float) -> None:
    """RealSense's 32-bit microsecond counter wraps every 71.6 minutes; 3 s after the start
    here. At 6 fps a wrap is 167 ms of device time between frames, at 90 fps 11 ms."""
    from retrocam.host_time import WRAPS_NS

    wrap = WRAPS_NS["hardware_clock"]
    run = simulate(5, 12.0, fps=fps)
    device = (run.device - run.device[0] + wrap - 3 * 10**9) % wrap
    latency = round(LATENCY_MS * 1e6)
    mapper = ClockMapper(latency_ns=latency, wrap_ns=wrap)
    stamps = mapped(Run(run.host, device, run.arrival), mapper)
    assert mapper.resets == 0
    # The wrap changes nothing: the stamps are those of the same clock without one.
    unwrapped = mapped(run, ClockMapper(latency_ns=latency))
    assert np.array_equal(stamps, unwrapped)
    # From 3 s on within 1.5 ms: at 6 fps a 0.5 s block has three frames to find a
    # quick one among (measured 1.03 ms at 4 s on this seed, 0.13 ms from 5 s on).
    assert errors_ms(run, stamps)[int(3 * fps) :].max() < 1.5
    assert np.all(np.diff(stamps) >= 0) and np.all(stamps <= run.arrival - latency)


def test_bursty_arrivals_change_nothing_once_settled() -> None:
    """USB delivering three frames at once: each burst's first two frames arrive a frame
    or two late. They lie above the envelope and do not move it."""
    run = simulate(3, 20.0)
    arrival = run.arrival.copy()
    for i in range(0, len(arrival) - 2, 3):
        arrival[i : i + 3] = arrival[i + 2]
    latency = round(LATENCY_MS * 1e6)
    mapper = ClockMapper(latency_ns=latency)
    stamps = mapped(Run(run.host, run.device, arrival), mapper)
    err = errors_ms(run, stamps)
    # The last frame of each burst arrives as it would have: the envelope is theirs
    # (measured 0.1 ms from 3 s on).
    assert err[int(3 * FPS) :].max() < 1.0
    assert mapper.resets == 0
    assert np.all(np.diff(stamps) >= 0) and np.all(stamps <= arrival - latency)


def test_a_live_camera_with_a_blocking_queue_is_waited_for_by_the_clock() -> None:
    """``queue: block`` on a device makes its results lossless, but it is no recording
    (the daemon announces only cameras that can wait): a device that is unplugged must
    not stop the others, so it is waited for with the deadline.

    ``recent_frames`` 30 (1 s) keeps right counted as delivering across the 50 ms sleep
    even if the machine stalls in it (200 ms seen in CI); with the default 3 frames a
    stall of 50 ms more would make right look gone, and nothing would be waited for."""
    tree = _tree()
    capture = Capture()
    fuser, worker = _fuser(tree, capture, recent_frames=30)
    for seq in (1, 2):
        fuser.submit(_result("left", seq, [_seen_by(tree, "left")]), lossless=True)
        fuser.submit(_result("right", seq, [_seen_by(tree, "right")]), lossless=True)
    time.sleep(0.05)
    fuser.submit(_result("left", 3, [_seen_by(tree, "left")]), lossless=True)  # right is away
    deadline = time.monotonic() + 2.0
    while len(capture.robot) < 3 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert len(capture.robot) == 3  # after one frame interval (33 ms), not at close
    assert fuser.counters()["timeouts"] == 1
    _finish(fuser, worker)
