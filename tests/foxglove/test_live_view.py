"""The live view as a Foxglove client sees it: every message decoded by its advertised schema."""

from __future__ import annotations

import dataclasses
from typing import Any

import cv2
import numpy as np
import pytest

from retrocam.camera_model import CameraModel
from retrocam.frame_ids import CameraFrames
from retrocam.frames import FramePair
from retrocam.geometry import Transform
from retrocam.outputs import foxglove as fox_output
from retrocam.outputs.foxglove import FoxgloveOutput
from retrocam.result import PairResult
from retrocam.robot.config import MountConfig
from retrocam.robot.frames import CameraPlacement, FrameTree
from retrocam.robot.result import RobotMarker, RobotResult
from retrocam.ros2.tf import StaticTf
from tests.conftest import fusing_processor

from .client import FoxgloveClient, Received
from .conftest import start, subscribed


def _xyz(d: dict[str, Any]) -> np.ndarray:
    # proto3 leaves zeros off the wire
    return np.array([d.get("x", 0.0), d.get("y", 0.0), d.get("z", 0.0)])


def _quat(d: dict[str, Any]) -> np.ndarray:
    return np.array([d.get("x", 0.0), d.get("y", 0.0), d.get("z", 0.0), d.get("w", 0.0)])


def _stamp_ns(d: dict[str, Any]) -> int:
    return int(d.get("seconds", 0)) * 1_000_000_000 + int(d.get("nanos", 0))


def _jpeg(r: Received) -> np.ndarray:
    assert r.message["format"] == "jpeg"
    img = cv2.imdecode(np.frombuffer(r.message["data"], np.uint8), cv2.IMREAD_UNCHANGED)
    assert img is not None, "not a JPEG"
    return img


def _same_axes(q1: np.ndarray, q2: np.ndarray) -> bool:
    return bool(min(np.abs(q1 - q2).max(), np.abs(q1 + q2).max()) < 1e-12)


def test_images_annotations_scene_and_transforms_decode_to_the_results(
    output: FoxgloveOutput, d435_results: list[PairResult]
) -> None:
    first, result = d435_results[0], d435_results[1]
    cam = result.pair.camera_name
    with subscribed(output, first) as client:
        output.write(result)
        client.recv_until(
            {
                f"/{cam}/color/image/compressed": 1,
                f"/{cam}/ir/image/compressed": 1,
                f"/{cam}/color/annotations": 1,
                f"/{cam}/ir/annotations": 1,
                f"/{cam}/markers": 1,
                "/tf": 1,
                "/tf_static": 1,
            }
        )
        # Every channel is a typed protobuf channel with the Foxglove schema name.
        by_topic = client.topics()
        assert by_topic[f"/{cam}/color/image/compressed"].schema_name == "foxglove.CompressedImage"
        assert by_topic[f"/{cam}/markers"].schema_name == "foxglove.SceneUpdate"
        assert by_topic["/tf"].schema_name == "foxglove.FrameTransforms"
        assert {c.encoding for c in by_topic.values()} == {"protobuf", "json"}

    pair = result.pair
    frames = CameraFrames.of(cam)
    # Images: JPEG of the right size, in the stream's optical frame, at the pair's stamp;
    # the content is the image (JPEG at quality 80 keeps it within a few levels on average).
    color = client.messages(f"/{cam}/color/image/compressed")[-1]
    assert color.message["frame_id"] == frames.color_optical
    assert _stamp_ns(color.message["timestamp"]) == pair.host_stamp_ns
    img = _jpeg(color)
    assert img.shape == pair.color.image.shape
    assert np.abs(img.astype(float) - pair.color.image).mean() < 3.0
    ir = client.messages(f"/{cam}/ir/image/compressed")[-1]
    assert ir.message["frame_id"] == frames.ir_optical
    assert result.ir_seen is not None
    assert _jpeg(ir).shape == result.ir_seen.shape

    # Annotations: each detected quad is a LINE_LOOP of the detector's corners moved by
    # half a pixel (Foxglove's pixel origin), exactly: the wire carries doubles.
    for stream, dets in (("color", result.color), ("ir", result.ir)):
        notes = client.messages(f"/{cam}/{stream}/annotations")[-1].message
        loops = [p for p in notes["points"] if p["type"] == 2]  # LINE_LOOP
        assert len(loops) == len(dets) > 0
        for det, loop in zip(sorted(dets, key=lambda d: d.id), loops, strict=True):
            drawn = np.array([[p["x"], p["y"]] for p in loop["points"]])
            np.testing.assert_allclose(drawn, det.corners_px + 0.5, rtol=0, atol=1e-9)
        # Three axes per published marker, from one origin, in red, green and blue.
        axes = [p for p in notes["points"] if p["type"] == 4]  # LINE_LIST
        assert len(axes) == 3 * len(result.markers)
        reds = [a["outline_color"].get("r", 0.0) for a in axes[:3]]
        assert reds == [1.0, 0.0, 0.0]
        labels = [t["text"] for t in notes["texts"]]
        assert all(any(lab.startswith(f"{d.id} · ") for lab in labels) for d in dets)
        assert _stamp_ns(notes["timestamp"]) == _stamp_ns(
            client.messages(f"/{cam}/{stream}/image/compressed")[-1].message["timestamp"]
        )

    # Scene: one entity per fused marker, a square of its size, its id as text.
    scene = client.messages(f"/{cam}/markers")[-1].message
    assert scene["deletions"][0]["type"] == 1  # ALL: what is not seen now disappears
    entities = {e["id"]: e for e in scene["entities"]}
    assert set(entities) == {f"{cam}/{m.id}" for m in result.markers}
    for m in result.markers:
        e = entities[f"{cam}/{m.id}"]
        assert e["frame_id"] == frames.color_optical
        size = next(sp.detection.size_m for sp in (m.color, m.ir) if sp is not None)
        cube = e["cubes"][0]
        assert cube["size"]["x"] == pytest.approx(size) and cube["size"]["y"] == pytest.approx(size)
        np.testing.assert_allclose(_xyz(cube["pose"]["position"]), m.T_color_marker.t, atol=1e-12)
        assert e["texts"][0]["text"] == str(m.id)

    # /tf: one edge per marker from the colour optical frame, named as the ROS 2 output does.
    tf = client.messages("/tf")[-1].message["transforms"]
    assert {(t["parent_frame_id"], t["child_frame_id"]) for t in tf} == {
        (frames.color_optical, frames.marker(m.id)) for m in result.markers
    }
    for t, m in zip(tf, result.markers, strict=True):
        np.testing.assert_allclose(_xyz(t["translation"]), m.T_color_marker.t, atol=1e-12)
        assert _same_axes(_quat(t["rotation"]), m.T_color_marker.quat)

    # /tf_static: the camera's tree, with the IR frames placed from the pair's extrinsics.
    static = StaticTf()
    static.update(cam, pair.T_color_ir)
    want = {(e.parent, e.child): e.transform for e in static.edges()}
    got = client.messages("/tf_static")[-1].message["transforms"]
    assert {(t["parent_frame_id"], t["child_frame_id"]) for t in got} == set(want)
    for t in got:
        T = want[(t["parent_frame_id"], t["child_frame_id"])]
        np.testing.assert_allclose(_xyz(t["translation"]), T.t, atol=1e-12)
        assert _same_axes(_quat(t["rotation"]), T.quat)
        assert _stamp_ns(t.get("timestamp", {})) == 0  # valid at every time


def test_kinect_ir_shows_the_tone_mapped_image_not_a_black_one(
    kinect2_pairs: list[FramePair],
) -> None:
    from retrocam.detect import MarkerDetector
    from retrocam.detector_config import MarkersConfig
    from retrocam.dictionary import load_dictionary
    from retrocam.pipeline.processor import PairProcessor

    m = MarkersConfig(sizes_m={7: 0.15, 23: 0.10})
    d = load_dictionary(m.dictionary)
    proc = PairProcessor(MarkerDetector(d, m, stream="color"), MarkerDetector(d, m, stream="ir"))
    # A dim scene, as real Kinect IR mostly is: 16-bit values up to ~4000 of 65535.
    dim = [
        dataclasses.replace(p, ir=dataclasses.replace(p.ir, image=p.ir.image // 16))
        for p in kinect2_pairs[:2]
    ]
    first, result = (proc.process(p) for p in dim)
    raw = result.pair.ir.image
    assert raw.dtype == np.uint16
    # A viewer showing the raw image's top 8 bits would show black.
    assert (raw >> 8).max() < 16
    assert {d.id for d in result.ir} == {7, 23}  # the detector's tone map finds the markers
    client = _ir_view_of(first, result)
    cam = result.pair.camera_name
    shown = _jpeg(client.messages(f"/{cam}/ir/image/compressed")[-1])
    assert result.ir_seen is not None
    assert shown.shape == raw.shape
    # The tone-mapped image: its percentiles span the range, the foil shows white.
    assert np.percentile(shown, 99.5) > 200
    assert np.abs(shown.astype(float) - result.ir_seen).mean() < 3.0
    notes = client.messages(f"/{cam}/ir/annotations")[-1].message
    state = [t["text"] for t in notes["texts"] if "percentile" in t["text"]]
    assert state == [result.ir_seen_as]  # the state line names the tone map
    # Only the configured stream is advertised.
    assert f"/{cam}/color/image/compressed" not in client.topics()


def _ir_view_of(first: PairResult, result: PairResult) -> FoxgloveClient:
    """A client of an IR-only live view (subscribed once ``first`` is written) that has
    received ``result``'s IR image and annotations."""
    out = start(streams=("ir",))
    try:
        with subscribed(out, first) as client:
            out.write(result)
            cam = result.pair.camera_name
            client.recv_until({f"/{cam}/ir/image/compressed": 1, f"/{cam}/ir/annotations": 1})
    finally:
        out.close()
    return client


def test_a_skipped_ir_frame_shows_the_raw_ir_tone_mapped_and_says_so(
    kinect2_pairs: list[FramePair],
) -> None:
    proc = fusing_processor()
    first = proc.process(kinect2_pairs[0])
    skipped = proc.process(kinect2_pairs[1], detect_ir=False)
    assert skipped.ir_seen is None
    client = _ir_view_of(first, skipped)
    cam = skipped.pair.camera_name
    shown = _jpeg(client.messages(f"/{cam}/ir/image/compressed")[-1])
    assert np.percentile(shown, 99.5) > 200
    texts = [t["text"] for t in client.messages(f"/{cam}/ir/annotations")[-1].message["texts"]]
    assert any("IR detection skipped" in t and "shown as percentile" in t for t in texts)


def test_scaled_images_carry_annotations_and_intrinsics_scaled_with_them(
    d435_results: list[PairResult],
) -> None:
    first, result = d435_results[0], d435_results[1]
    h, w = result.pair.color.image.shape[:2]
    out = start(max_width=320, streams=("color",))
    try:
        cam = result.pair.camera_name
        with subscribed(out, first) as client:
            out.write(result)
            client.recv_until(
                {
                    f"/{cam}/color/image/compressed": 1,
                    f"/{cam}/color/annotations": 1,
                    f"/{cam}/color/camera_info": 1,
                }
            )
    finally:
        out.close()
    img = _jpeg(client.messages(f"/{cam}/color/image/compressed")[-1])
    assert img.shape[1] == 320 and img.shape[0] == round(h * 320 / w)
    sx, sy = img.shape[1] / w, img.shape[0] / h
    loops = [
        p
        for p in client.messages(f"/{cam}/color/annotations")[-1].message["points"]
        if p["type"] == 2
    ]
    for det, loop in zip(sorted(result.color, key=lambda d: d.id), loops, strict=True):
        drawn = np.array([[p["x"], p["y"]] for p in loop["points"]])
        np.testing.assert_allclose(drawn, (det.corners_px + 0.5) * [sx, sy], rtol=0, atol=1e-9)
    # The intrinsics sent are those of the scaled image: a point projects through them
    # (the lens's distortion included) onto the scaled image where the full-size model
    # puts it, in OpenCV's pixel convention, to a millionth of a pixel.
    info = client.messages(f"/{cam}/color/camera_info")[-1].message
    model = result.pair.color.model
    assert model is not None
    assert (info["width"], info["height"]) == (img.shape[1], img.shape[0])
    assert info["frame_id"] == f"{cam}_color_optical_frame"
    assert info["distortion_model"] == model.distortion_model
    sent = CameraModel(
        info["width"],
        info["height"],
        np.array(info["K"]).reshape(3, 3),
        info["distortion_model"],
        np.array(info.get("D", [0.0] * len(model.D))),
    )
    pts = np.array([[0.1, -0.05, 0.8], [-0.3, 0.2, 1.5], [0.0, 0.0, 2.0]])
    want = (model.project(pts) + 0.5) * [sx, sy] - 0.5
    np.testing.assert_allclose(sent.project(pts), want, rtol=0, atol=1e-6)


def test_nothing_is_built_for_channels_nobody_subscribes_to(
    output: FoxgloveOutput, d435_results: list[PairResult], monkeypatch: pytest.MonkeyPatch
) -> None:
    calls: list[str] = []

    def counting(name: str, fn: Any) -> Any:
        def wrapper(*a: Any, **k: Any) -> Any:
            calls.append(name)
            return fn(*a, **k)

        return wrapper

    for name in ("shown_image", "encode_jpeg", "image_overlay", "pair_markers"):
        monkeypatch.setattr(fox_output, name, counting(name, getattr(fox_output, name)))
    for r in d435_results:
        output.write(r)  # nobody connected
    assert calls == [] and output.sent == {}
    cam = d435_results[0].pair.camera_name
    # A connected client that subscribes to the markers only: no image work at all.
    with subscribed(output, d435_results[0], f"/{cam}/markers") as client:
        for r in d435_results:
            output.write(r)
        client.recv_until({f"/{cam}/markers": len(d435_results)})
    assert set(calls) == {"pair_markers"}
    assert set(output.sent) == {"scene"}


def test_images_are_limited_to_the_rate_per_camera_and_stream(
    d435_results: list[PairResult], monkeypatch: pytest.MonkeyPatch
) -> None:
    now = [100.0]
    monkeypatch.setattr(fox_output, "_clock", lambda: now[0])
    out = start(image_rate_hz=10.0, streams=("color",))
    try:
        cam = d435_results[0].pair.camera_name
        with subscribed(out, d435_results[0], f"/{cam}/color/image/compressed", f"/{cam}/markers"):
            out.sent.clear()
            # 3 s of a 30 Hz camera, with a millisecond of jitter.
            rng = np.random.default_rng(3)
            for i in range(90):
                now[0] = 200.0 + i / 30.0 + rng.uniform(-0.001, 0.001)
                out.write(d435_results[i % len(d435_results)])
    finally:
        out.close()
    assert out.sent["color_image"] == 30  # every third frame
    assert out.sent["scene"] == 90  # markers are not limited


def test_a_late_subscriber_gets_the_frame_tree(
    output: FoxgloveOutput, d435_results: list[PairResult]
) -> None:
    with subscribed(output, d435_results[0], "/tf_static") as early:
        output.write(d435_results[1])
        early.recv_until({"/tf_static": 1})
        with subscribed(output, d435_results[2], "/tf_static") as late:
            output.write(d435_results[3])
            late.recv_until({"/tf_static": 1})
        assert late.messages("/tf_static")[0].message == early.messages("/tf_static")[0].message


def test_robot_results_go_to_the_output_frame_with_the_mount_in_the_tree(
    d435_results: list[PairResult],
) -> None:
    cam = d435_results[0].pair.camera_name
    mount = MountConfig(xyz=(0.2, 0.0, 0.5), rpy=(0.0, 0.3, 0.0))
    tree = FrameTree.build({cam: CameraPlacement(CameraFrames.of(cam), mount)})
    out = start()
    out.attach_frames(tree)
    T = Transform.from_euler_xyz((0.1, 0.2, 0.3), (1.0, 0.1, 0.4))
    robot = RobotResult(
        "base_link", 1_700_000_000_500_000_000, (RobotMarker(23, T, None, 0.1, ()),)
    )
    try:
        out.write_robot(robot)  # advertises /markers
        with subscribed(out, d435_results[0], "/markers", "/tf", "/tf_static") as client:
            out.write_robot(robot)
            out.write_robot(dataclasses.replace(robot, frame_id=f"{cam}_color_optical_frame"))
            client.recv_until({"/markers": 1, "/tf_static": 1})
            client.pump(0.3)
    finally:
        out.close()
    scene = client.messages("/markers")
    assert len(scene) == 1  # the unmounted-frame result is left to the camera's topics
    (entity,) = scene[0].message["entities"]
    assert entity["id"] == "fused/23" and entity["frame_id"] == "base_link"
    assert entity["cubes"][0]["size"]["x"] == pytest.approx(0.1)
    fused = [
        m
        for m in client.messages("/tf")
        if m.message["transforms"][0]["child_frame_id"] == "marker_23"
    ]
    assert len(fused) == 1
    assert fused[0].message["transforms"][0]["parent_frame_id"] == "base_link"
    static = {
        (t["parent_frame_id"], t["child_frame_id"])
        for t in client.messages("/tf_static")[-1].message["transforms"]
    }
    assert ("base_link", f"{cam}_link") in static and (f"{cam}_link", f"{cam}_ir_frame") in static


def test_status_is_json(output: FoxgloveOutput, d435_results: list[PairResult]) -> None:
    with subscribed(output, d435_results[0], "/retrocam/status") as client:
        assert client.topics()["/retrocam/status"].encoding == "json"
        output.write_status({"cameras": {"d435": {"state": "streaming"}}, "uptime_s": 1.5})
        client.recv_until({"/retrocam/status": 1})
    assert client.messages("/retrocam/status")[0].message == {
        "cameras": {"d435": {"state": "streaming"}},
        "uptime_s": 1.5,
    }


def test_closing_disconnects_clients(d435_results: list[PairResult]) -> None:
    out = start()
    client = FoxgloveClient(out.url)
    client.pump(0.2)
    assert client.server_info["name"] == "retrocam"
    out.close()
    out.close()  # idempotent
    from websockets.exceptions import ConnectionClosed

    with pytest.raises(ConnectionClosed):
        client.pump(3.0)
