"""The daemon on Zenoh, end to end on loopback: poses, status, control, ROS 2 messages.

Real Zenoh sessions throughout: the daemon's, and a second one playing the
user's machine that subscribes and queries.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
import zenoh

from retrocam.cli.zenoh_client import client_config
from retrocam.config import parse_config
from retrocam.daemon import Daemon
from retrocam.frames import FramePair
from retrocam.result import PairResult
from retrocam.ros2 import messages as ros2
from retrocam.transport.zenoh_config import ZenohOptions
from retrocam.transport.zenoh_session import open_session
from tests.conftest import FAKES, REPO, fusing_processor, wait_until


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextmanager
def daemon_on_zenoh(cameras: dict[str, Any]) -> Iterator[tuple[Daemon, int]]:
    """A running daemon with these cameras and a zenoh output on a free loopback port."""
    port = free_port()
    cfg = parse_config(
        {
            "cameras": cameras,
            "markers": {"sizes_m": {23: 0.10}},
            "outputs": [{"zenoh": {"listen": [f"tcp/127.0.0.1:{port}"], "connect": []}}],
        },
        "test",
        REPO,
    )
    d = Daemon(cfg)
    t = threading.Thread(target=d.run, daemon=True)
    t.start()
    assert d.ready.wait(15)
    try:
        yield d, port
    finally:
        d.request_stop()
        t.join(10)


def client(port: int) -> zenoh.Session:
    return open_session(ZenohOptions(listen=(), connect=(f"tcp/127.0.0.1:{port}",)))


@pytest.fixture
def running() -> Iterator[tuple[Daemon, int, dict[str, list[Any]]]]:
    """A daemon with a live synthetic D435 (emitter) and a looping Kinect replay, on Zenoh."""
    port = free_port()
    cfg = parse_config(
        {
            "cameras": {
                "front": {"backend": "synthetic", "preset": "d435", "fps": 10, "emitter": "off"},
                "side": {"backend": "replay", "source": str(FAKES / "kinect2.mcap"), "loop": True},
            },
            "markers": {"sizes_m": {23: 0.10}},
            # ros2: true is the bridge layout (the earlier boolean, still accepted); no router
            "outputs": [
                {"zenoh": {"listen": [f"tcp/127.0.0.1:{port}"], "connect": [], "ros2": True}}
            ],
            "daemon": {"status_period_s": 0.3},
        },
        "test",
        REPO,
    )
    got: dict[str, list[Any]] = {}
    lock = threading.Lock()
    user = client(port)

    def on_sample(sample: Any) -> None:
        with lock:
            got.setdefault(str(sample.key_expr), []).append(sample.payload.to_bytes())

    sub = user.declare_subscriber("retrocam/**", on_sample)
    d = Daemon(cfg)
    t = threading.Thread(target=d.run, daemon=True)
    t.start()
    assert d.ready.wait(15.0)
    try:
        yield d, port, got
    finally:
        d.request_stop()
        t.join(5.0)
        sub.undeclare()
        user.close()
    assert not t.is_alive()


def wait_keys(
    got: dict[str, list[Any]], keys: list[str], n: int = 3, timeout: float = 20.0
) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if all(len(got.get(k, [])) >= n for k in keys):
            return
        time.sleep(0.05)
    raise AssertionError(
        f"not received: {[k for k in keys if len(got.get(k, [])) < n]}; got {sorted(got)}"
    )


def test_poses_status_and_ros2_messages_reach_a_subscriber(
    running: tuple[Daemon, int, dict[str, list[Any]]],
) -> None:
    _d, _, got = running
    keys = [
        "retrocam/front/markers",
        "retrocam/side/markers",
        "retrocam/front/status",
        "retrocam/status",
        "retrocam/front/marker_poses",
        "retrocam/front/marker_ids",
    ]
    wait_keys(got, keys)
    line = json.loads(got["retrocam/side/markers"][0])
    assert set(line) == {
        "camera",
        "stamp_ns",
        "host_stamp_ns",
        "stamp_source",
        "seq",
        "emitter",
        "skew_ns",
        "markers",
    }
    assert line["camera"] == "side" and {m["id"] for m in line["markers"]} == {7, 23}
    front = [json.loads(b) for b in got["retrocam/front/markers"]]
    status = json.loads(got["retrocam/status"][-1])
    assert set(status["cameras"]) == {"front", "side"}
    cam = status["cameras"]["front"]
    assert cam["state"] == "streaming" and cam["emitter"]["mode"] == "off"
    assert {"p50", "p90", "p99"} <= set(cam["latency_ms"])
    # The ROS 2 messages decode as what a ROS 2 node would receive, and match the JSON.
    poses = ros2.decode(got["retrocam/front/marker_poses"][0], ros2.POSES_TYPE)
    ids = ros2.decode(got["retrocam/front/marker_ids"][0], ros2.IDS_TYPE)
    # The subscriber's keys are declared one after the other, so the first message of
    # each may come from different pairs: compare with the JSON line of the same stamp.
    stamp = poses.header.stamp.sec * 1_000_000_000 + poses.header.stamp.nanosec
    same = [f for f in front if f["host_stamp_ns"] == stamp]
    assert same, f"no JSON line of stamp {stamp} among {[f['host_stamp_ns'] for f in front]}"
    first = same[0]
    assert list(ids.data) == [m["id"] for m in first["markers"]]
    assert poses.header.frame_id == "front_color_optical_frame"
    for pose, m in zip(poses.poses, first["markers"], strict=True):
        # The JSON contract rounds to micrometres; the CDR message carries full doubles.
        assert [pose.position.x, pose.position.y, pose.position.z] == pytest.approx(
            m["t"], abs=1e-6
        )


def test_emitter_control_and_status_queries(
    running: tuple[Daemon, int, dict[str, list[Any]]],
) -> None:
    _d, port, _ = running
    user = client(port)
    try:

        def ask(selector: str, payload: bytes | None = None) -> tuple[bool, Any]:
            replies = list(
                user.get(selector, payload=payload, timeout=3.0)
                if payload
                else user.get(selector, timeout=3.0)
            )
            assert len(replies) == 1
            r = replies[0]
            if r.ok is not None:
                return True, json.loads(r.ok.payload.to_bytes())
            return False, json.loads(r.err.payload.to_bytes())

        assert ask("retrocam/front/emitter") == (
            True,
            {"camera": "front", "mode": "off", "laser_power_mw": 150.0},
        )
        ok, state = ask("retrocam/front/emitter?mode=interleaved;laser_power_mw=210")
        assert ok and state["mode"] == "interleaved" and state["laser_power_mw"] == 210.0
        ok, state = ask("retrocam/front/emitter", json.dumps({"mode": "on"}).encode())
        assert ok and state["mode"] == "on"
        ok, err = ask("retrocam/front/emitter?mode=on;laser_power_mw=100")
        assert not ok and "steps of 30" in err["error"]
        ok, err = ask("retrocam/side/emitter")
        assert not ok and "has no switchable IR projector" in err["error"]
        ok, err = ask("retrocam/nope/emitter")
        assert not ok and "no camera 'nope'" in err["error"]
        ok, status = ask("retrocam/side/status")
        assert ok and status["camera"] == "side" and status["backend"] == "replay"
        ok, status = ask("retrocam/status")
        assert ok and set(status["cameras"]) == {"front", "side"}
    finally:
        user.close()


def test_the_command_line_tools_talk_to_the_daemon(
    running: tuple[Daemon, int, dict[str, list[Any]]],
) -> None:
    _, port, _ = running
    connect = ["--connect", f"tcp/127.0.0.1:{port}"]

    def cli(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "retrocam", *args, *connect],
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )

    out = cli("listen", "retrocam/side/markers", "--count", "2")
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert len(lines) == 2 and all(line.startswith("retrocam/side/markers {") for line in lines)
    out = cli("emitter", "front", "interleaved", "--laser-power", "90")
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "front: interleaved, 90 mW"
    out = cli("emitter", "side", "on")
    assert (
        out.returncode == 1
        and "has no switchable IR projector" in out.stderr
        and "Traceback" not in out.stderr
    )
    out = cli("status")
    assert out.returncode == 0, out.stderr
    assert "front" in out.stdout and "streaming" in out.stdout and "interleaved" in out.stdout


def test_status_without_a_daemon_is_one_clear_line() -> None:
    port = free_port()
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "retrocam",
            "status",
            "--connect",
            f"tcp/127.0.0.1:{port}",
            "--timeout",
            "0.5",
        ],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert out.returncode != 0
    assert "Traceback" not in out.stderr
    assert out.stderr.strip().splitlines()[-1].startswith("retrocam: error:")


def test_the_default_zenoh_configuration_stays_on_the_machine_and_off_7447() -> None:
    cfg = ZenohOptions()
    assert cfg.mode == "peer" and cfg.multicast_scouting is False and cfg.gossip_scouting
    # It listens on a loopback port of its own, and leaves 7447 to a router it connects to.
    assert cfg.listen == ("tcp/127.0.0.1:7448",)
    assert cfg.connect == ("tcp/localhost:7447",)
    assert cfg.ros2 == "rmw_zenoh"


def _client(*argv: str) -> ZenohOptions:
    from retrocam.cli.main import build_parser

    return client_config(build_parser().parse_args(["status", *argv]))


def test_clients_find_the_daemon_where_it_listens(tmp_path: Path) -> None:
    # Default: the daemon's own loopback endpoint, which works with or without a router.
    cfg = _client()
    assert cfg.connect == ("tcp/127.0.0.1:7448",) and cfg.listen == ()
    assert not cfg.gossip_scouting
    # A daemon listening on every address is reached on loopback.
    conf = tmp_path / "all.yaml"
    conf.write_text(
        "cameras: {c: {backend: synthetic, preset: d435}}\n"
        "outputs: [{zenoh: {listen: [tcp/0.0.0.0:7500, 'tcp/[::]:7501']}}]\n"
    )
    assert _client("-c", str(conf)).connect == ("tcp/127.0.0.1:7500", "tcp/[::1]:7501")
    # A port the system picks cannot be known: the client goes through the router, by gossip.
    conf.write_text(
        "cameras: {c: {backend: synthetic, preset: d435}}\n"
        "outputs: [{zenoh: {listen: [tcp/localhost:0]}}]\n"
    )
    cfg = _client("-c", str(conf))
    assert cfg.connect == ("tcp/localhost:7447",) and cfg.gossip_scouting
    assert _client("--connect", "tcp/10.0.0.2:7448").connect == ("tcp/10.0.0.2:7448",)


def test_a_port_in_use_is_one_clear_line(tmp_path: Path) -> None:
    port = free_port()
    holder = open_session(ZenohOptions(listen=(f"tcp/127.0.0.1:{port}",)))
    try:
        cfg = tmp_path / "z.yaml"
        cfg.write_text(
            "cameras:\n  c: {backend: synthetic, preset: d435, frames: 2, speed: 0}\noutputs: []\n"
            f"zenoh: {{enabled: true, listen: [tcp/127.0.0.1:{port}]}}\n"
        )
        out = subprocess.run(
            [sys.executable, "-m", "retrocam", "run", "-c", str(cfg)],
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
    finally:
        holder.close()
    assert out.returncode == 1
    assert "Traceback" not in out.stderr
    assert "retrocam: error: zenoh: cannot open a session" in out.stderr
    assert f"tcp/127.0.0.1:{port} is already in use by another process" in out.stderr
    # The top-level zenoh: section of earlier versions still works, and says it is deprecated.
    assert "the top-level section is deprecated" in out.stderr


def test_results_nobody_subscribes_to_are_not_serialised(
    monkeypatch: pytest.MonkeyPatch, d435_pairs: list[FramePair]
) -> None:
    # The contract's JSON costs about 1 ms a pair; a robot that reads only the ROS 2
    # topics (or nothing at all yet) should not pay it after the first. Once a
    # subscriber matches the key, every result from then on reaches it.
    import retrocam.outputs.zenoh as zenoh_output

    serialised: list[int] = []
    real = zenoh_output.result_json

    def counting(result: PairResult) -> str:
        serialised.append(result.pair.seq)
        return real(result)

    monkeypatch.setattr(zenoh_output, "result_json", counting)
    processor = fusing_processor()
    count = 60
    results = [
        processor.process(replace(d435_pairs[i % len(d435_pairs)], seq=i)) for i in range(count)
    ]
    assert all(r.markers for r in results)
    port = free_port()
    out = zenoh_output.ZenohOutput(ZenohOptions(listen=(f"tcp/127.0.0.1:{port}",), connect=()))
    got: list[int] = []
    user = None
    try:
        user = client(port)
        for r in results[:5]:
            out.write(r)
        # The first result on a new key always goes out (a subscriber behind a router
        # would otherwise miss it: the test below); nothing after it, with no subscriber.
        assert serialised == [0]
        sub = user.declare_subscriber(
            "retrocam/*/markers", lambda s: got.append(json.loads(s.payload.to_bytes())["seq"])
        )
        # Declarations travel to the output's session asynchronously: write until the
        # first result is taken (up to 9 s), then every later one must arrive.
        i = 5
        while len(serialised) < 2 and i < count - 10:
            out.write(results[i])
            i += 1
            time.sleep(0.2)
        assert len(serialised) == 2, "the subscriber was never matched"
        first = serialised[1]
        for r in results[i:]:
            out.write(r)
        deadline = time.monotonic() + 5.0
        while len(got) < count - first and time.monotonic() < deadline:
            time.sleep(0.02)
        assert got == list(range(first, count))
        assert serialised[1:] == got
        sub.undeclare()
        # Once the subscriber has gone (and Zenoh has said so), nothing is serialised again.
        quiet, deadline = 0, time.monotonic() + 10.0
        while quiet < 5 and time.monotonic() < deadline:
            before = len(serialised)
            out.write(results[0])
            quiet = quiet + 1 if len(serialised) == before else 0
            time.sleep(0.05)
        assert quiet == 5, "results were still serialised after the subscriber left"
    finally:
        if user is not None:
            user.close()
        out.close()


def test_a_subscriber_waiting_behind_a_router_gets_the_first_result(
    d435_pairs: list[FramePair],
) -> None:
    # Behind a router, a publisher's matching status reads False for about a millisecond
    # after it is declared, though the subscriber's declaration is long known; the first
    # put on a new key therefore always goes out.
    from retrocam.outputs.zenoh import ZenohOutput

    router_at = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(ZenohOptions(mode="router", listen=(router_at,), connect=()))
    user = open_session(ZenohOptions(mode="client", listen=(), connect=(router_at,)))
    got: list[int] = []
    sub = user.declare_subscriber(
        "retrocam/**", lambda s: got.append(json.loads(s.payload.to_bytes())["seq"])
    )
    out = None
    try:
        time.sleep(0.5)  # the subscriber's declaration reaches the router
        out = ZenohOutput(ZenohOptions(listen=(), connect=(router_at,)))
        time.sleep(0.5)  # and the output's session, through it
        processor = fusing_processor()
        for i in range(4):
            out.write(processor.process(replace(d435_pairs[i], seq=i)))
            time.sleep(0.05)
        deadline = time.monotonic() + 5.0
        while len(got) < 4 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert got == [0, 1, 2, 3]
    finally:
        sub.undeclare()
        if out is not None:
            out.close()
        user.close()
        router.close()


def test_a_publishers_matching_follows_subscribers_coming_and_going() -> None:
    # The outputs read a publisher's matching from a listener instead of asking Zenoh
    # per message; it must still follow a subscriber that arrives and one that leaves.
    from retrocam.transport.zenoh_matching import Matching

    port = free_port()
    session = open_session(ZenohOptions(listen=(f"tcp/127.0.0.1:{port}",), connect=()))
    user = client(port)
    try:
        pub = session.declare_publisher("retrocam/cam/markers")
        matching = Matching(pub)
        assert matching.matching is False
        for _ in range(2):
            sub = user.declare_subscriber("retrocam/*/markers", lambda s: None)
            assert wait_until(lambda: matching.matching, 5.0)
            sub.undeclare()
            assert wait_until(lambda: not matching.matching, 5.0)
        # A publisher declared while a subscriber is there matches from the start.
        sub = user.declare_subscriber("retrocam/**", lambda s: None)
        assert wait_until(lambda: pub.matching_status.matching, 5.0)
        late = Matching(session.declare_publisher("retrocam/other/markers"))
        assert wait_until(lambda: late.matching, 1.0)
        sub.undeclare()
        assert wait_until(lambda: not late.matching, 5.0)  # it holds its publisher
        matching.close()
        matching.close()  # idempotent
        late.close()
    finally:
        user.close()
        session.close()


def test_matching_keeps_a_change_reported_while_the_status_is_read() -> None:
    # Zenoh calls the listener on a thread of its own; should it report a change while
    # Matching reads the status at construction, the older answer must not win.
    from retrocam.transport.zenoh_matching import Matching

    class Status:
        def __init__(self, matching: bool) -> None:
            self.matching = matching

    class Publisher:
        """A publisher whose listener reports a subscriber while the status is read."""

        def declare_matching_listener(self, handler: Any) -> Any:
            self.handler = handler
            return self

        @property
        def matching_status(self) -> Status:
            self.handler(Status(True))  # the subscriber arrives during the read
            return Status(False)  # what the read saw just before

        def undeclare(self) -> None:
            self.undeclared = True

    pub = Publisher()
    matching = Matching(pub)
    assert matching.matching is True
    pub.handler(Status(False))
    assert matching.matching is False
    matching.close()
    assert pub.undeclared

    class Failing(Publisher):
        """A publisher whose status cannot be read (its session closing meanwhile)."""

        @property
        def matching_status(self) -> Status:
            raise RuntimeError("session closed")

    failing = Failing()
    with pytest.raises(RuntimeError):
        Matching(failing)
    assert failing.undeclared  # the listener declared for it is not left behind


def test_matching_listeners_start_no_thread_each() -> None:
    # zenoh-python's default handler runs every listener on a Python thread of its own:
    # a daemon with hundreds of per-marker topics would carry hundreds of threads.
    from pathlib import Path

    from retrocam.transport.zenoh_matching import Matching

    def threads() -> int:
        return len(list(Path("/proc/self/task").iterdir()))

    session = open_session(ZenohOptions(listen=(f"tcp/127.0.0.1:{free_port()}",), connect=()))
    try:
        before = threads()
        held = [Matching(session.declare_publisher(f"retrocam/cam/t{k}")) for k in range(40)]
        assert threads() - before < 5
        for m in held:
            m.close()
    finally:
        session.close()
