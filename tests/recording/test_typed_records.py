"""The record output's typed messages, read as an outside tool reads them.

The files are read with the ``mcap`` package's reader and mcap-ros2-support's
decoders, which know nothing of retrocam: they decode by the schemas the file
embeds. rosbags' AnyReader and ``retrocam replay`` read the same files.
"""

from __future__ import annotations

import dataclasses
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from retrocam.backends.replay import ReplayCamera
from retrocam.contract import result_json
from retrocam.frame_ids import CameraFrames
from retrocam.frames import FramePair
from retrocam.geometry import Transform
from retrocam.outputs.record import RecordOptions, RecordOutput
from retrocam.recording import RecordingWriter
from retrocam.recording.tf import TfGraph
from retrocam.result import PairResult
from retrocam.robot.frames import CameraPlacement, FrameTree
from retrocam.view.overlay import AXIS_RGB, pair_overlays
from tests.conftest import fusing_processor

#: The IR frames are stamped this much after the colour frames, so that the two streams'
#: header stamps differ and an annotation can only match its own image.
IR_SKEW_NS = 3_000_000


def _skewed(pair: FramePair) -> FramePair:
    ir = dataclasses.replace(pair.ir, stamp_ns=pair.color.stamp_ns + IR_SKEW_NS)
    return dataclasses.replace(pair, ir=ir)


@pytest.fixture(scope="module")
def results(d435_pairs: list[FramePair]) -> list[PairResult]:
    processor = fusing_processor()
    out = [processor.process(_skewed(p)) for p in d435_pairs]
    assert all(r.markers and r.color and r.ir for r in out)  # the scene's markers are seen
    return out


def _record(directory: Path, results: list[PairResult], **options: Any) -> Path:
    out = RecordOutput(RecordOptions(path=directory, compression="png", **options))
    for r in results:
        out.write(r)
    out.close()
    assert len(out.segments) == 1
    return out.segments[0]


@pytest.fixture(scope="module")
def recording(results: list[PairResult], tmp_path_factory: pytest.TempPathFactory) -> Path:
    with pytest.MonkeyPatch.context() as mp:
        mp.delenv("ROS_DISTRO", raising=False)
        return _record(tmp_path_factory.mktemp("rec"), results)


def _decoded(path: Path) -> dict[str, list[tuple[int, Any]]]:
    """Per topic, (log time, decoded message) of every message, by the embedded schemas."""
    out: dict[str, list[tuple[int, Any]]] = defaultdict(list)
    with path.open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, channel, message, decoded in reader.iter_decoded_messages():
            out[channel.topic].append((message.log_time, decoded))
    return out


@pytest.fixture(scope="module")
def decoded(recording: Path) -> dict[str, list[tuple[int, Any]]]:
    return _decoded(recording)


def _ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def test_every_channel_has_a_ros2_schema_that_decodes_every_message(
    recording: Path, decoded: dict[str, list[tuple[int, Any]]], results: list[PairResult]
) -> None:
    with recording.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None and summary.statistics is not None
    for channel in summary.channels.values():
        schema = summary.schemas[channel.schema_id]
        assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
    counts = summary.statistics.channel_message_counts
    by_topic = {c.topic: counts.get(c.id, 0) for c in summary.channels.values()}
    # iter_decoded_messages raised if a message did not decode; all of them came through.
    assert {t: len(m) for t, m in decoded.items()} == by_topic
    types = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    n = len(results)
    for topic, msgtype, count in (
        ("/tf", "tf2_msgs/msg/TFMessage", n),
        ("/d435/marker_poses", "geometry_msgs/msg/PoseArray", n),
        ("/d435/marker_visuals", "visualization_msgs/msg/MarkerArray", n),
        ("/d435/color/annotations", "foxglove_msgs/msg/ImageAnnotations", n),
        ("/d435/ir/annotations", "foxglove_msgs/msg/ImageAnnotations", n),
        ("/d435/markers", "std_msgs/msg/String", n),  # the JSON stays
    ):
        assert types[topic] == msgtype
        assert by_topic[topic] == count


def test_the_json_is_the_output_contract(
    decoded: dict[str, list[tuple[int, Any]]], results: list[PairResult]
) -> None:
    assert [m.data for _, m in decoded["/d435/markers"]] == [result_json(r) for r in results]


def test_annotations_are_the_detected_corners_on_the_image_with_their_stamp(
    decoded: dict[str, list[tuple[int, Any]]], results: list[PairResult]
) -> None:
    by_log = {r.pair.host_stamp_ns: r for r in results}
    for stream, index in (("color", 0), ("ir", 1)):
        images = {
            _ns(m.header.stamp): m for _, m in decoded[f"/d435/{stream}/image_raw/compressed"]
        }
        other = "ir" if stream == "color" else "color"
        other_stamps = {
            _ns(m.header.stamp) for _, m in decoded[f"/d435/{other}/image_raw/compressed"]
        }
        for log_ns, ann in decoded[f"/d435/{stream}/annotations"]:
            result = by_log[log_ns]
            overlay = pair_overlays(result)[index]
            stamps = {_ns(a.timestamp) for a in (*ann.points, *ann.texts)}
            assert len(stamps) == 1
            (stamp,) = stamps
            # Foxglove matches an annotation to the image whose header stamp equals its own.
            assert stamp in images and stamp not in other_stamps
            assert images[stamp].header.frame_id == f"d435_{stream}_optical_frame"
            dets = result.color if stream == "color" else result.ir
            loops = [a for a in ann.points if a.type == 2]
            assert len(loops) == len(dets)
            for det, loop in zip(sorted(dets, key=lambda d: d.id), loops, strict=True):
                got = np.array([[p.x, p.y] for p in loop.points])
                # Foxglove's pixel origin is the top-left pixel's corner: OpenCV's plus half a
                # pixel, exactly (float64 on both sides).
                np.testing.assert_allclose(got, np.asarray(det.corners_px) + 0.5, atol=1e-9)
            axes = [a for a in ann.points if a.type == 4]
            drawn = [m for m in overlay.markers if m.axes_px is not None]
            assert len(axes) == len(drawn) == len(result.markers)
            for m, a in zip(drawn, axes, strict=True):
                o, x, y, z = np.asarray(m.axes_px) + 0.5
                got = np.array([[p.x, p.y] for p in a.points])
                np.testing.assert_allclose(got, [o, x, o, y, o, z], atol=1e-9)
                # One colour per segment: x, y, z as every viewer draws them.
                assert [(c.r, c.g, c.b) for c in a.outline_colors] == list(AXIS_RGB)
            labels = {t.text for t in ann.texts}
            assert {m.label for m in overlay.markers} <= labels


def _graph(decoded: dict[str, list[tuple[int, Any]]], upto_ns: int) -> TfGraph:
    g = TfGraph()
    for topic in ("/tf_static", "/tf"):
        for log_ns, msg in decoded[topic]:
            if log_ns != upto_ns and topic == "/tf":
                continue
            for ts in msg.transforms:
                t, q = ts.transform.translation, ts.transform.rotation
                T = Transform.from_quat((q.x, q.y, q.z, q.w), (t.x, t.y, t.z))
                g.add(ts.header.frame_id, ts.child_frame_id, T)
    return g


def test_tf_from_the_colour_frame_to_each_marker_is_the_published_pose(
    decoded: dict[str, list[tuple[int, Any]]], results: list[PairResult]
) -> None:
    for result in results:
        log_ns = result.pair.host_stamp_ns
        graph = _graph(decoded, log_ns)
        for m in result.markers:
            # The live ROS 2 output's name for a camera's marker (frame_ids.marker_frame).
            T = graph.lookup("d435_color_optical_frame", f"d435_marker_{m.id}")
            assert T is not None
            # Through float64 messages: equal to rounding.
            np.testing.assert_allclose(T.t, m.T_color_marker.t, atol=1e-12)
            np.testing.assert_allclose(T.R, m.T_color_marker.R, atol=1e-12)
            # The IR optical frame hangs off /tf_static: the pose in it is T_ir_color @ pose.
            T_ir = graph.lookup("d435_ir_optical_frame", f"d435_marker_{m.id}")
            assert T_ir is not None
            want = result.pair.T_color_ir.inverse() @ m.T_color_marker
            np.testing.assert_allclose(T_ir.t, want.t, atol=1e-9)
    stamps = {_ns(ts.header.stamp) for _, msg in decoded["/tf"] for ts in msg.transforms}
    assert stamps == {r.pair.host_stamp_ns for r in results}


def test_posearray_and_markerarray_hold_the_published_poses(
    decoded: dict[str, list[tuple[int, Any]]], results: list[PairResult]
) -> None:
    poses = dict(decoded["/d435/marker_poses"])
    visuals = dict(decoded["/d435/marker_visuals"])
    for r in results:
        pa = poses[r.pair.host_stamp_ns]
        assert pa.header.frame_id == "d435_color_optical_frame"
        assert _ns(pa.header.stamp) == r.pair.host_stamp_ns
        got = np.array([[p.position.x, p.position.y, p.position.z] for p in pa.poses])
        np.testing.assert_allclose(got, [m.T_color_marker.t for m in r.markers], atol=1e-12)
        ma = visuals[r.pair.host_stamp_ns]
        assert ma.markers[0].action == 3  # DELETEALL first: stale drawings go
        assert [(m.ns, m.id) for m in ma.markers[1:]] == [
            (ns, m.id) for m in r.markers for ns in ("d435", "d435/ids")
        ]


def test_chunks_are_zstd_compressed_with_crcs(recording: Path) -> None:
    with recording.open("rb") as fh:
        reader = make_reader(fh, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None
        assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
        assert sum(1 for _ in reader.iter_messages()) > 0  # every chunk's CRC checked


def _rosbag2_metadata(path: Path) -> dict[str, Any]:
    with path.open("rb") as fh:
        (meta,) = [m for m in make_reader(fh).iter_metadata() if m.name == "rosbag2"]
    return dict(yaml.safe_load(meta.metadata["serialized_metadata"]))


def test_the_metadata_names_the_finished_file_and_no_fake_distro(recording: Path) -> None:
    info = _rosbag2_metadata(recording)
    assert info["relative_file_paths"] == [recording.name]
    assert [f["path"] for f in info["files"]] == [recording.name]
    assert "partial" not in str(info)
    assert info["ros_distro"] == ""  # ROS_DISTRO unset: what rosbag2 itself writes then


def test_ros_distro_comes_from_the_environment(
    tmp_path: Path, d435_pairs: list[FramePair], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("ROS_DISTRO", "jazzy")
    single = tmp_path / "one.mcap"
    with RecordingWriter(single) as w:
        w.write_pair(d435_pairs[0])
    assert _rosbag2_metadata(single)["ros_distro"] == "jazzy"
    # A rosbag2 directory: metadata.yaml and the embedded record say the same.
    bag = tmp_path / "clip"
    with RecordingWriter(bag) as w:
        w.write_pair(d435_pairs[0])
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["ros_distro"] == "jazzy"
    assert info["relative_file_paths"] == ["clip.mcap"] and (bag / "clip.mcap").is_file()
    embedded = _rosbag2_metadata(bag / "clip.mcap")
    assert embedded["ros_distro"] == "jazzy"
    assert embedded["relative_file_paths"] == ["clip.mcap"]


def test_retrocam_replay_gives_back_the_pairs_exactly(
    recording: Path, results: list[PairResult]
) -> None:
    with ReplayCamera("d435", source=recording, speed=0) as cam:
        got = list(cam.pairs())
    assert len(got) == len(results)
    for pair, r in zip(got, results, strict=True):
        want = r.pair
        assert np.array_equal(pair.color.image, want.color.image)
        assert np.array_equal(pair.ir.image, want.ir.image)
        assert (pair.color.stamp_ns, pair.ir.stamp_ns) == (want.color.stamp_ns, want.ir.stamp_ns)
        assert pair.T_color_ir.almost_equal(want.T_color_ir, atol_m=1e-12, atol_rad=1e-12)
        assert {m.id for m in pair.truth} == {m.id for m in want.truth}
    # The same images give the same detections: the typed topics changed nothing replayed.
    processor = fusing_processor()
    again = [processor.process(p) for p in got]
    assert [len(r.markers) for r in again] == [len(r.markers) for r in results]
    for a, b in zip(again, results, strict=True):
        for ma, mb in zip(a.markers, b.markers, strict=True):
            np.testing.assert_allclose(ma.T_color_marker.t, mb.T_color_marker.t, atol=1e-12)


def test_rosbags_anyreader_reads_every_message(recording: Path) -> None:
    from rosbags.highlevel import AnyReader

    with AnyReader([recording]) as reader:
        n = 0
        for conn, _, raw in reader.messages():
            msg: Any = reader.deserialize(raw, conn.msgtype)
            if conn.topic.endswith("/annotations"):
                assert msg.points and msg.points[0].type == 2
            n += 1
        assert n == reader.message_count


@pytest.mark.parametrize("kind", ["lz4", "none"])
def test_other_chunk_compressions_read_everywhere(
    tmp_path: Path, results: list[PairResult], kind: str
) -> None:
    from rosbags.highlevel import AnyReader

    path = _record(tmp_path, results[:2], chunk_compression=kind)
    with path.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    assert {c.compression for c in summary.chunk_indexes} == {"" if kind == "none" else kind}
    assert len(_decoded(path)["/d435/ir/annotations"]) == 2
    with AnyReader([path]) as reader:
        assert sum(1 for _ in reader.messages()) == reader.message_count
    with ReplayCamera("d435", source=path, speed=0) as cam:
        assert len(list(cam.pairs())) == 2


def test_each_kind_of_typed_message_can_be_left_out(
    tmp_path: Path, results: list[PairResult]
) -> None:
    def topics(**options: Any) -> set[str]:
        directory = tmp_path / str(len(list(tmp_path.iterdir())))
        return set(_decoded(_record(directory, results[:2], **options)))

    typed = {
        "/tf",
        "/d435/marker_poses",
        "/d435/marker_visuals",
        "/d435/color/annotations",
        "/d435/ir/annotations",
    }
    assert topics() >= typed | {"/d435/markers"}
    assert not topics(tf=False, marker_topics=False, annotations=False) & typed
    assert "/d435/markers" in topics(tf=False, marker_topics=False, annotations=False)
    assert topics(tf=False) & typed == typed - {"/tf"}
    assert topics(annotations=False) & typed == {
        "/tf",
        "/d435/marker_poses",
        "/d435/marker_visuals",
    }
    assert not topics(poses=False) & (typed | {"/d435/markers"})


def test_marker_frames_take_the_cameras_frame_prefix(
    tmp_path: Path, results: list[PairResult]
) -> None:
    out = RecordOutput(RecordOptions(path=tmp_path, compression="png"))
    out.attach_frames(FrameTree.build({"d435": CameraPlacement(CameraFrames.of("d435", "cam1_"))}))
    for r in results[:2]:
        out.write(r)
    out.close()
    children = {
        ts.child_frame_id for _, m in _decoded(out.segments[0])["/tf"] for ts in m.transforms
    }
    assert children == {f"cam1_marker_{m.id}" for m in results[0].markers}


def test_a_pair_without_markers_clears_the_drawings(
    tmp_path: Path, d435_pairs: list[FramePair]
) -> None:
    path = _record(tmp_path, [PairResult(d435_pairs[0], (), (), ())])
    got = _decoded(path)
    assert "/tf" not in got  # no marker, no transform (as the live /tf)
    ((_, poses),) = got["/d435/marker_poses"]
    assert poses.poses == []
    ((_, visuals),) = got["/d435/marker_visuals"]
    assert [m.action for m in visuals.markers] == [3]
    ((_, ann),) = got["/d435/color/annotations"]
    assert ann.points == [] and ann.texts == []


def test_segments_rotate_on_the_compressed_file_size(
    tmp_path: Path, results: list[PairResult]
) -> None:
    # Raw images: about 3 MB of messages per pair that zstd makes about 0.9 MB.
    out = RecordOutput(RecordOptions(path=tmp_path, compression="none", max_size_mb=2.0))
    for r in results:
        out.write(r)
    out.close()
    sizes = [p.stat().st_size for p in out.segments]
    # A segment closes at the pair that takes it past 2 MB: it holds at least two pairs,
    # which the raw message bytes (above 2 MB after one pair) would not have allowed.
    assert 1 < len(sizes) < len(results)
    assert all(s < 2e6 + 1.2e6 for s in sizes)  # over by at most one pair (< 1.2 MB)


def test_a_pairs_detections_share_its_chunk(recording: Path) -> None:
    """A damaged chunk takes a pair's images and its detections together, not one of them."""
    from retrocam.recording import mcap_records, salvage

    scan = salvage.scan(recording)
    data = recording.read_bytes()
    topic = {c.id: c.topic for c in scan.channels.values()}
    chunk_of: dict[tuple[str, int], int] = {}
    for c in scan.chunks:
        records = mcap_records.chunk_at(data, c.offset, len(data))[2]
        for op, s, e in mcap_records.iter_records(records):
            if op == mcap_records.OP_MESSAGE:
                m = mcap_records.message_record(records, s, e)
                chunk_of[(topic[m.channel_id], m.log_time)] = c.offset
    images = {t: off for (name, t), off in chunk_of.items() if name.endswith("compressed")}
    assert images
    for (name, t), off in chunk_of.items():
        if name in ("/tf", "/d435/markers") or name.endswith(("annotations", "marker_poses")):
            assert off == images[t], name


def test_kinect_ir_annotations_say_the_tone_map_on_the_16_bit_image(
    tmp_path: Path, kinect2_pairs: list[FramePair]
) -> None:
    from retrocam.detect import MarkerDetector
    from retrocam.detector_config import MarkersConfig
    from retrocam.dictionary import load_dictionary
    from retrocam.pipeline.processor import PairProcessor

    m = MarkersConfig(sizes_m={7: 0.15, 23: 0.10})
    d = load_dictionary(m.dictionary)
    processor = PairProcessor(
        MarkerDetector(d, m, stream="color"), MarkerDetector(d, m, stream="ir")
    )
    result = processor.process(kinect2_pairs[0])
    assert result.ir, "the Kinect's IR sees the markers"
    path = _record(tmp_path, [result])
    got = _decoded(path)
    ((_, image),) = got["/kinect2/ir/image_raw/compressed"]
    assert image.format.startswith("16UC1")  # the raw 16-bit IR, losslessly
    ((_, ann),) = got["/kinect2/ir/annotations"]
    assert _ns(ann.texts[-1].timestamp) == _ns(image.header.stamp)
    assert "percentile" in ann.texts[-1].text  # the state line names the tone map
    assert len([a for a in ann.points if a.type == 2]) == len(result.ir)
