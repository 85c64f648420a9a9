"""The live view attacked: options that validate but make no sense, hostile and vanishing
clients, a slow camera, values JSON cannot carry, and what a Foxglove app relies on.

Each test states what a user would otherwise see. The server runs on port 0, so the
tests never collide with each other or with a daemon on 8765.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import socket
import struct
import subprocess
import sys
import time
from typing import Any

import cv2
import foxglove
import numpy as np
import pytest
from foxglove.channels import ImageAnnotationsChannel

from retrocam.errors import ConfigError, RetrocamError
from retrocam.foxglove.images import output_size, shown_image
from retrocam.foxglove.logs import BURST, CONNECTION_LINES
from retrocam.foxglove.options import FoxgloveOptions
from retrocam.frames import FramePair
from retrocam.outputs import foxglove as fox_output
from retrocam.outputs.foxglove import FoxgloveOutput
from retrocam.outputs.registry import parse_outputs
from retrocam.result import PairResult
from tests.conftest import REPO, fusing_processor

from . import proto
from .client import FoxgloveClient
from .conftest import start, subscribed, wait_until
from .raw import StalledClient, frame


def _stamp_ns(d: dict[str, Any]) -> int:
    return int(d.get("seconds", 0)) * 1_000_000_000 + int(d.get("nanos", 0))


def _lifetime_s(entity: dict[str, Any]) -> float:
    life = entity.get("lifetime", {})
    return int(life.get("seconds", 0)) + int(life.get("nanos", 0)) / 1e9


# -- options ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("options", "needle"),
    [
        ({"image_rate_hz": 1e6}, "image_rate_hz"),
        ({"image_rate_hz": -5}, "image_rate_hz"),
        ({"image_scale": 1e-6}, "image_scale"),
        ({"image_scale": 100}, "image_scale"),
        ({"jpeg_quality": 0}, "jpeg_quality"),
        ({"port": -1}, "port"),
        ({"max_width": -1}, "max_width"),
        ({"max_width": 6}, "between 64 and 100000"),  # 6-pixel images
        # A backlog of millions would let one stalled client hold gigabytes of JPEGs.
        ({"client_backlog": 1_000_000}, "client_backlog"),
        ({"client_backlog": 2**64}, "client_backlog"),
    ],
)
def test_options_that_would_make_no_sense_are_one_line(
    options: dict[str, object], needle: str
) -> None:
    with pytest.raises(ConfigError) as err:
        parse_outputs([{"foxglove": options}])
    assert needle in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize(
    ("host", "needle"),
    [
        ("no-such-host.invalid", "no-such-host.invalid"),  # does not resolve
        ("192.0.2.1", "192.0.2.1"),  # not an address of this machine (TEST-NET-1)
    ],
)
def test_a_host_that_cannot_be_bound_is_one_line_at_start(host: str, needle: str) -> None:
    with pytest.raises(RetrocamError) as err:
        start(host=host)
    msg = str(err.value)
    assert msg.startswith("foxglove: cannot listen on ws://") and needle in msg
    assert "\n" not in msg


def test_an_ipv6_loopback_host_serves_a_client() -> None:
    if not socket.has_ipv6:
        pytest.skip("no IPv6 on this machine")
    try:
        out = start(host="::1")
    except RetrocamError as exc:
        pytest.skip(f"IPv6 loopback unavailable: {exc}")
    try:
        assert out.url == f"ws://[::1]:{out.port}"
        with FoxgloveClient(out.url) as client:
            client.pump(0.3)
            assert client.server_info["name"] == "retrocam"
    finally:
        out.close()


# -- the scene: a slow camera's markers, a marker that goes -------------------------------------


def test_a_slow_camera_s_markers_stay_drawn_until_its_next_pair_and_no_longer(
    d435_results: list[PairResult], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Foxglove's 3D panel drops an entity ``lifetime`` after it received it. A camera
    that delivers a pair every 1.2 s (a loaded machine, a low frame rate) with a fixed
    0.5 s lifetime would blink: drawn for 0.5 s, then gone for 0.7 s. The lifetime must
    outlast the camera's interval with room for jitter, and stay bounded, so the last
    markers still go soon after the camera stops. A marker not in the newest pair goes
    at once: each update first deletes everything older on its topic."""
    now = [500.0]
    monkeypatch.setattr(fox_output, "_clock", lambda: now[0])
    cam = d435_results[0].pair.camera_name
    out = start(streams=())
    try:
        with subscribed(out, d435_results[0], f"/{cam}/markers") as client:
            for i, r in enumerate(d435_results[1:5]):
                now[0] = 500.0 + 1.2 * (i + 1)
                out.write(r)
            gone = dataclasses.replace(d435_results[5], markers=())
            now[0] += 1.2
            out.write(gone)
            client.recv_until({f"/{cam}/markers": 5})
    finally:
        out.close()
    updates = [m.message for m in client.messages(f"/{cam}/markers")]
    lifetimes = [_lifetime_s(e) for u in updates[1:-1] for e in u["entities"]]
    assert lifetimes, "the steady pairs carry markers"
    # At least twice the interval (a pair 100 % late is still bridged), at most 5 s.
    assert all(2 * 1.2 <= life <= 5.0 for life in lifetimes), lifetimes
    assert updates[-1]["deletions"][0]["type"] == 1 and updates[-1].get("entities", []) == []


def test_a_fast_camera_keeps_the_short_lifetime(
    d435_results: list[PairResult], monkeypatch: pytest.MonkeyPatch
) -> None:
    """At 30 pairs per second the markers go half a second after the camera stops."""
    now = [800.0]
    monkeypatch.setattr(fox_output, "_clock", lambda: now[0])
    cam = d435_results[0].pair.camera_name
    out = start(streams=())
    try:
        with subscribed(out, d435_results[0], f"/{cam}/markers") as client:
            for i in range(12):
                now[0] = 800.0 + (i + 1) / 30.0
                out.write(d435_results[i % len(d435_results)])
            client.recv_until({f"/{cam}/markers": 12})
    finally:
        out.close()
    last = client.messages(f"/{cam}/markers")[-1].message
    assert [_lifetime_s(e) for e in last["entities"]] == pytest.approx(
        [0.5] * len(last["entities"]), abs=1e-9
    )


# -- status -------------------------------------------------------------------------------------


def test_status_with_nan_infinity_and_numpy_values_is_strict_json(
    output: FoxgloveOutput, d435_results: list[PairResult]
) -> None:
    """Foxglove parses JSON messages strictly (``JSON.parse``): a bare ``NaN`` makes the
    whole status unreadable. Non-finite numbers go as null; numpy scalars as numbers."""
    with subscribed(output, d435_results[0], "/retrocam/status") as client:
        output.write_status(
            {
                "latency_ms": {"p50": float("nan"), "p99": float("inf")},
                "fps": np.float32(29.5),
                "pairs": np.int64(12),
                "skew": [float("-inf"), 1.5],
            }
        )
        client.recv_until({"/retrocam/status": 1})
    (msg,) = client.messages("/retrocam/status")
    assert msg.message == {
        "latency_ms": {"p50": None, "p99": None},
        "fps": 29.5,
        "pairs": 12,
        "skew": [None, 1.5],
    }


# -- clients ------------------------------------------------------------------------------------


_CONNECTION_FLOOD = """
import logging, socket, struct, sys, time
logging.basicConfig(level=logging.INFO, stream=sys.stdout, format="%(name)s|%(message)s")
from retrocam.outputs.foxglove import FoxgloveOptions, FoxgloveOutput
out = FoxgloveOutput(FoxgloveOptions(port=0))
hello = (
    b"GET / HTTP/1.1\\r\\nHost: x\\r\\nUpgrade: websocket\\r\\nConnection: Upgrade\\r\\n"
    b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\\r\\nSec-WebSocket-Version: 13\\r\\n"
    b"Sec-WebSocket-Protocol: foxglove.sdk.v1\\r\\n\\r\\n"
)
# Clients that connect properly: each waits for the server's info, so the server has
# registered it before it leaves (leaving right after the 101 races the registration).
for _ in range(60):
    with socket.create_connection(("127.0.0.1", out.port), timeout=5) as s:
        s.sendall(hello)
        got = b""
        while b"serverInfo" not in got:
            chunk = s.recv(4096)
            assert chunk, "closed before the server's info"
            got += chunk
        assert got.startswith(b"HTTP/1.1 101")
# Clients that reset before the handshake is done, or send no handshake at all.
for i in range(60):
    s = socket.create_connection(("127.0.0.1", out.port), timeout=5)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    s.sendall(hello if i % 2 else b"GET / HTTP/1.1\\r\\n\\r\\n")
    s.close()
time.sleep(0.5)
out.close()
"""


def test_a_connection_flood_is_not_a_flood_of_log_lines() -> None:
    """The SDK logs two INFO lines per connection, and an ERROR line for one that goes
    before its handshake is done; a client reconnecting (or resetting) in a loop must not
    fill the robot's journal with them (a few are logged, the rest counted).

    In a process of its own: the SDK's Rust logging caches each logger's level when it
    first logs, so INFO set later in a test run would never reach it (nor the limit).
    """
    run = subprocess.run(
        [sys.executable, "-c", _CONNECTION_FLOOD],
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
        cwd=REPO,
    )
    assert run.returncode == 0, run.stderr[-2000:]
    lines = run.stdout.splitlines()
    server = [ln.split("|", 1)[1] for ln in lines if ln.startswith("foxglove.websocket.server|")]
    about = [ln for ln in server if ln.startswith(CONNECTION_LINES)]
    # 240 or more without the limit; the first lines are the registrations, which
    # the first clients waited for.
    assert 1 <= len(about) <= BURST, about
    assert about[0].startswith("Registered client"), about
    others = [ln for ln in server if not ln.startswith(CONNECTION_LINES)]
    assert any(ln.startswith("Started server") for ln in others)  # the server's own lines stay
    assert len(others) <= 3, others  # nothing else per connection slipped past the limit


def test_a_reused_subscription_id_is_refused_and_the_first_one_stays(
    output: FoxgloveOutput, d435_results: list[PairResult]
) -> None:
    cam = d435_results[0].pair.camera_name
    output.write(d435_results[0])
    with FoxgloveClient(output.url) as client:
        client.wait_for_topics({f"/{cam}/markers", "/tf"})
        topics = client.topics()
        first = topics[f"/{cam}/markers"]
        client.by_sub[7] = first
        client.ws.send(
            json.dumps(
                {
                    "op": "subscribe",
                    "subscriptions": [
                        {"id": 7, "channelId": first.id},
                        {"id": 7, "channelId": topics["/tf"].id},
                    ],
                }
            )
        )
        wait_until(lambda: output.listener.subscribes >= 1)
        for r in d435_results[1:3]:
            output.write(r)
        client.recv_until({f"/{cam}/markers": 2})
        assert client.messages("/tf") == []  # the second was never made
        assert any("already used" in s["message"] for s in client.statuses)


def test_a_10_mb_text_frame_and_unknown_opcodes_change_nothing_for_others(
    output: FoxgloveOutput, d435_results: list[PairResult]
) -> None:
    cam = d435_results[0].pair.camera_name
    markers = f"/{cam}/markers"
    with subscribed(output, d435_results[0], markers) as good:
        hostile = StalledClient(output.port, [])
        hostile.sock.settimeout(10)
        # The server may close on it; either way the others go on.
        with contextlib.suppress(OSError):
            hostile.sock.sendall(frame(b"x" * 10_000_000))
        for op in (0x00, 0x02, 0x7F, 0xFF):
            try:
                hostile.sock.sendall(frame(bytes([op]) + b"\x00" * 40, opcode=0x2))
            except OSError:
                break
        hostile.close()
        for r in d435_results[1:4]:
            output.write(r)
        good.recv_until({markers: 3})


def test_subscribers_that_vanish_with_a_reset_leave_the_writer_and_the_others_going(
    d435_results: list[PairResult],
) -> None:
    output = start(image_rate_hz=1000.0)
    try:
        _vanishing_subscribers(output, d435_results)
    finally:
        output.close()


def _vanishing_subscribers(output: FoxgloveOutput, d435_results: list[PairResult]) -> None:
    cam = d435_results[0].pair.camera_name
    with subscribed(output, d435_results[0], f"/{cam}/color/image/compressed") as good:
        ids = [c.id for c in good.channels.values()]
        for _ in range(3):
            gone = StalledClient(output.port, ids)
            wait_until(lambda: output.listener.subscribes >= 1 + len(ids))
            output.write(d435_results[1])
            # SO_LINGER 0: close sends a TCP reset, as a crashed laptop's stack would.
            gone.sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
            gone.close()
        t0 = time.perf_counter()
        for r in d435_results[2:6]:
            output.write(r)
        assert time.perf_counter() - t0 < 2.0
        good.recv_until({f"/{cam}/color/image/compressed": 4})


def test_fifty_clients_at_once_all_get_the_markers(
    output: FoxgloveOutput, d435_results: list[PairResult]
) -> None:
    cam = d435_results[0].pair.camera_name
    output.write(d435_results[0])
    clients = [FoxgloveClient(output.url) for _ in range(50)]
    try:
        before = output.listener.subscribes
        for c in clients:
            c.wait_for_topics({"/tf"})
            c.subscribe("/tf")
        wait_until(lambda: output.listener.subscribes >= before + 50)
        output.write(d435_results[1])
        for c in clients:
            c.recv_until({"/tf": 1})
            tf = c.messages("/tf")[0].message["transforms"]
            assert {t["child_frame_id"] for t in tf} == {
                f"{cam}_marker_{m.id}" for m in d435_results[1].markers
            }
    finally:
        for c in clients:
            c.close()


def test_closing_with_five_subscribers_and_a_stalled_one_is_quick_and_frees_the_port(
    d435_results: list[PairResult],
) -> None:
    """What SIGTERM and a reload (SIGHUP) do: close the output and, for a reload, bind
    the same port again at once, while viewers are connected."""
    out = start(image_rate_hz=1000.0)
    port = out.port
    clients = [subscribed(out, d435_results[0]) for _ in range(5)]
    stalled = StalledClient(port, [c.id for c in clients[0].channels.values()])
    for r in d435_results * 3:
        out.write(r)
    t0 = time.perf_counter()
    out.close()
    took = time.perf_counter() - t0
    again = FoxgloveOutput(FoxgloveOptions(port=port))
    try:
        assert again.port == port
        assert took < 3.0, took
    finally:
        again.close()
        stalled.close()
        for c in clients:
            c.close()


# -- images ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(("scale", "max_width"), [(0.37, 0), (1.0, 961), (0.05, 0), (1.0, 333)])
def test_a_point_of_the_scaled_image_is_where_its_annotation_is(
    scale: float, max_width: int
) -> None:
    """Annotations are scaled as ``(u + 0.5) * s`` in Foxglove's pixels; the image is scaled
    by area. A bright block's centroid in the sent image lands on its annotation to
    0.1 px (the block's quantisation at non-integer factors)."""
    img = np.zeros((720, 1280, 3), np.uint8)
    cx, cy = 500, 300
    img[cy - 4 : cy + 5, cx - 4 : cx + 5] = 255
    pair = FramePair.__new__(FramePair)  # only .color.image is read for the colour stream
    result = PairResult.__new__(PairResult)
    object.__setattr__(result, "pair", pair)
    object.__setattr__(pair, "color", type("F", (), {"image": img})())
    shown = shown_image(result, "color", scale, max_width)
    ow, oh = output_size(1280, 720, scale, max_width)
    assert shown.image.shape[:2] == (oh, ow)
    grey = cv2.cvtColor(shown.image, cv2.COLOR_BGR2GRAY).astype(np.float64)
    ys, xs = np.mgrid[:oh, :ow]
    centroid = np.array([(xs * grey).sum(), (ys * grey).sum()]) / grey.sum() + 0.5
    annotation = (np.array([cx, cy]) + 0.5) * np.array(shown.scale)
    np.testing.assert_allclose(centroid, annotation, rtol=0, atol=0.1)


@pytest.mark.parametrize("value", [0, 65535])
def test_kinect_ir_of_one_value_is_sent_and_says_so(
    kinect2_pairs: list[FramePair], value: int
) -> None:
    proc = fusing_processor()
    first = proc.process(kinect2_pairs[0])
    flat = dataclasses.replace(
        kinect2_pairs[1],
        ir=dataclasses.replace(
            kinect2_pairs[1].ir, image=np.full_like(kinect2_pairs[1].ir.image, value)
        ),
    )
    result = proc.process(flat)
    cam = result.pair.camera_name
    out = start(streams=("ir",))
    try:
        with subscribed(out, first) as client:
            out.write(result)
            client.recv_until({f"/{cam}/ir/image/compressed": 1, f"/{cam}/ir/annotations": 1})
    finally:
        out.close()
    msg = client.messages(f"/{cam}/ir/image/compressed")[-1].message
    shown = cv2.imdecode(np.frombuffer(msg["data"], np.uint8), cv2.IMREAD_UNCHANGED)
    assert shown is not None, "not a JPEG"
    assert shown.shape == flat.ir.image.shape
    assert int(shown.max()) - int(shown.min()) <= 2  # one value in, one value out
    texts = [t["text"] for t in client.messages(f"/{cam}/ir/annotations")[-1].message["texts"]]
    assert any(f"raw IR all {value}" in t for t in texts), texts


def test_every_message_of_a_stream_carries_its_image_s_stamp_and_frame(
    output: FoxgloveOutput, d435_results: list[PairResult]
) -> None:
    """The Image panel pairs annotations to images by stamp and the 3D panel places the
    image by its calibration's frame: colour and IR each keep their own."""
    first, result = d435_results[0], d435_results[1]
    cam = result.pair.camera_name
    with subscribed(output, first) as client:
        output.write(result)
        want = {f"/{cam}/{s}/{k}": 1 for s in ("color", "ir") for k in ("image/compressed",)}
        want |= {f"/{cam}/{s}/{k}": 1 for s in ("color", "ir") for k in ("annotations",)}
        want |= {f"/{cam}/{s}/camera_info": 1 for s in ("color", "ir")}
        client.recv_until({**want, f"/{cam}/markers": 1, "/tf": 1})
    pair = result.pair
    for stream, frame_ in (("color", pair.color), ("ir", pair.ir)):
        stamp = pair.host_stamp_ns + (frame_.stamp_ns - pair.color.stamp_ns)
        image = client.messages(f"/{cam}/{stream}/image/compressed")[-1].message
        notes = client.messages(f"/{cam}/{stream}/annotations")[-1].message
        info = client.messages(f"/{cam}/{stream}/camera_info")[-1].message
        assert _stamp_ns(image["timestamp"]) == stamp
        assert _stamp_ns(notes["timestamp"]) == stamp
        assert all(_stamp_ns(p["timestamp"]) == stamp for p in notes["points"])
        assert _stamp_ns(info["timestamp"]) == stamp
        assert info["frame_id"] == image["frame_id"] == f"{cam}_{stream}_optical_frame"
    scene = client.messages(f"/{cam}/markers")[-1].message
    assert {_stamp_ns(e["timestamp"]) for e in scene["entities"]} == {pair.host_stamp_ns}
    tf = client.messages("/tf")[-1].message["transforms"]
    assert {_stamp_ns(t["timestamp"]) for t in tf} == {pair.host_stamp_ns}


def test_without_mounts_robot_results_are_not_wanted_and_markers_stay_per_camera(
    d435_results: list[PairResult],
) -> None:
    """No camera mounted: there is no output frame, so ``/markers`` would only repeat the
    camera's own topic in its optical frame. It is never advertised; the camera's
    markers and its frame tree (without a mount edge) are."""
    from retrocam.frame_ids import CameraFrames
    from retrocam.geometry import Transform
    from retrocam.robot.frames import CameraPlacement, FrameTree
    from retrocam.robot.result import RobotMarker, RobotResult

    cam = d435_results[0].pair.camera_name
    out = start(streams=())
    out.attach_frames(FrameTree.build({cam: CameraPlacement(CameraFrames.of(cam), None)}))
    try:
        assert not out.robot_wanted()
        T = Transform.from_euler_xyz((0.0, 0.0, 0.0), (0.0, 0.0, 1.0))
        robot = RobotResult(f"{cam}_color_optical_frame", 1, (RobotMarker(7, T, None, 0.15, ()),))
        out.write_robot(robot)
        with subscribed(out, d435_results[0], f"/{cam}/markers", "/tf_static") as client:
            out.write(d435_results[1])
            client.recv_until({f"/{cam}/markers": 1, "/tf_static": 1})
            assert "/markers" not in client.topics()
    finally:
        out.close()
    static = {
        (t["parent_frame_id"], t["child_frame_id"])
        for t in client.messages("/tf_static")[-1].message["transforms"]
    }
    assert (f"{cam}_link", f"{cam}_color_frame") in static
    assert not any(parent == "base_link" for parent, _ in static)


def test_labels_at_the_image_s_edges_are_moved_onto_the_image() -> None:
    """Foxglove draws a text annotation above and right of its position (its bottom-left
    corner): a marker at the top edge would have its label above the image, one at the
    right edge would have it run off. Such labels are moved in; others stay put."""
    from retrocam.foxglove.messages import CHAR_WIDTH, image_annotations
    from retrocam.view.overlay import ImageOverlay, MarkerOverlay

    def quad(x: float, y: float) -> np.ndarray:
        return np.array([[x, y], [x + 40, y], [x + 40, y + 40], [x, y + 40]], dtype=np.float64)

    markers = (
        MarkerOverlay(1, quad(300.0, 2.0), None, True, ("color",), 0.8),  # top edge
        MarkerOverlay(2, quad(1275.0, 300.0), None, True, ("color",), 1.2),  # right edge
        MarkerOverlay(3, quad(600.0, 400.0), None, False),  # inside
    )
    overlay = ImageOverlay("color", 1280, 720, markers, "", 1_000)
    scale = (0.5, 0.5)
    texts = _texts(image_annotations(overlay, scale))
    w, h = 640.0, 360.0
    for t in texts:
        x, y, font, text = t
        assert x >= 0.0 and x + CHAR_WIDTH * font * len(text) <= w + 1e-9, t
        assert font <= y <= h, t
    inside = next(t for t in texts if t[3] == "3")
    assert inside[:2] == pytest.approx(((600.0 + 0.5) * 0.5, (400.0 + 0.5) * 0.5), abs=1e-9)
    top = next(t for t in texts if t[3].startswith("1 · "))
    assert top[0] == pytest.approx((300.0 + 0.5) * 0.5, abs=1e-9)  # only moved down


def _texts(notes: Any) -> list[tuple[float, float, float, str]]:
    """(x, y, font size, text) of each text annotation, read back as a client does."""
    ch = ImageAnnotationsChannel("/decode", context=foxglove.Context())
    schema = ch.schema()
    assert schema is not None
    types = proto.descriptor_set(bytes(schema.data))
    msg = proto.decode(types, "foxglove.ImageAnnotations", notes.encode())
    return [
        (
            t["position"].get("x", 0.0),
            t["position"].get("y", 0.0),
            t["font_size"],
            t["text"],
        )
        for t in msg["texts"]
    ]


def test_a_reload_with_a_viewer_connected_binds_the_port_again_every_time() -> None:
    """A reload closes the output and binds its port again at once. The SDK's ``stop``
    returns a moment before its sockets are gone, so with a client connected the new
    bind failed with 'Address already in use' about one time in eight (20 of 150)."""
    for _ in range(40):
        first = start()
        client = FoxgloveClient(first.url)
        client.pump(0.02)
        first.close()
        again = FoxgloveOutput(FoxgloveOptions(port=first.port))
        again.close()
        client.close()


def test_requests_for_capabilities_the_server_does_not_offer_are_refused(
    output: FoxgloveOutput,
) -> None:
    """The server offers no capability (``serverInfo.capabilities`` is empty): a client
    cannot publish, read or set parameters, call services or fetch files from it."""
    with FoxgloveClient(output.url) as client:
        client.pump(0.2)
        assert client.server_info["capabilities"] == []
        for request in (
            {
                "op": "advertise",
                "channels": [{"id": 1, "topic": "/x", "encoding": "json", "schemaName": "x"}],
            },
            {"op": "getParameters", "parameterNames": ["a"], "id": "1"},
            {"op": "setParameters", "parameters": [{"name": "a", "value": 1}]},
            {"op": "subscribeConnectionGraph"},
            {"op": "fetchAsset", "uri": "file:///etc/passwd", "requestId": 1},
        ):
            client.ws.send(json.dumps(request))
        client.ws.send(struct.pack("<BI", 1, 1) + b'{"a": 1}')  # client message data
        client.ws.send(struct.pack("<BII", 2, 1, 1) + b"x")  # a service call
        deadline = time.monotonic() + 5.0
        while len(client.statuses) < 7 and time.monotonic() < deadline:
            client.pump(0.05)
        refused = [s["message"] for s in client.statuses]
        for capability in ("clientPublish", "parameters", "connection graph", "assets"):
            assert any(f"support {capability} capability" in m for m in refused), refused
        assert all(s["level"] == 2 for s in client.statuses)  # errors
        assert not any("root:" in m for m in refused)  # no file content came back
    with FoxgloveClient(output.url) as after:
        after.pump(0.2)
        assert after.server_info["name"] == "retrocam"
