"""The record output's files under attack: outside tools, rotation, crashes, full disks, odd input.

Each file is read as a tool that knows nothing of retrocam reads it: the
``mcap`` package (summary, chunk indexes, message indexes, statistics, the
rosbag2 metadata record) and rosbags' AnyReader, and every message is decoded
by the schema its file embeds. The structural check (``_check_structure``)
walks the file record by record and holds the summary against what the chunks
really contain, as ``mcap doctor`` does.
"""

from __future__ import annotations

import dataclasses
import errno
import io
import os
import signal
import subprocess
import sys
import time
import zlib
from collections import Counter
from pathlib import Path
from typing import Any

import lz4.frame  # type: ignore[import-untyped]
import numpy as np
import pytest
import yaml
import zstandard
from hypothesis import given
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader

from retrocam.backends.replay import ReplayCamera
from retrocam.errors import RecordingError
from retrocam.frames import FramePair
from retrocam.outputs.record import RecordOptions, RecordOutput
from retrocam.recording import RecordingWriter, WriterOptions, mcap_records, salvage, writer
from retrocam.recording.recover import recover_leftovers
from retrocam.result import PairResult
from tests.conftest import fusing_processor, write_recording
from tests.recording.test_salvage import (
    PAIRS,
    SWEEP,
    _check_salvage,
    pair_chunks,
    replay,
    small_pairs,  # noqa: F401 (a fixture)
)

#: The IR frames are stamped this much after the colour frames (the device's skew).
IR_SKEW_NS = 3_000_000

#: Per pair of one camera: 2 images, 2 camera_info, 2 metadata, the JSON, /tf, the PoseArray,
#: the MarkerArray and 2 annotations (the pairs here all have markers). Plus ground truth.
PER_PAIR = 13


@pytest.fixture(scope="module")
def results(d435_pairs: list[FramePair]) -> list[PairResult]:
    """Four fused D435 pairs, 33 ms apart, the IR stamped ``IR_SKEW_NS`` after the colour."""
    processor = fusing_processor()
    out = []
    for p in d435_pairs[:4]:
        ir = dataclasses.replace(p.ir, stamp_ns=p.color.stamp_ns + IR_SKEW_NS)
        out.append(processor.process(dataclasses.replace(p, ir=ir)))
    assert all(r.markers for r in out)
    return out


def _record(directory: Path, results: list[PairResult], **options: Any) -> list[Path]:
    out = RecordOutput(RecordOptions(path=directory, **options))
    for r in results:
        out.write(r)
    out.close()
    return out.segments


# -- what an outside tool checks -----------------------------------------------------------


def _records(blob: bytes, start: int, end: int) -> list[tuple[int, int, int]]:
    """(opcode, offset, body length) of every record in ``blob[start:end]``; all must fit."""
    out = []
    pos = start
    while pos < end:
        op, length = blob[pos], int.from_bytes(blob[pos + 1 : pos + 9], "little")
        out.append((op, pos, length))
        pos += 9 + length
    assert pos == end, "records run past their container"
    return out


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "zstd":
        return bytes(zstandard.ZstdDecompressor().decompress(data, max_output_size=size))
    if compression == "lz4":
        return bytes(lz4.frame.decompress(data))
    assert compression == ""
    return data


def _check_structure(path: Path) -> dict[str, int]:
    """``mcap doctor``'s checks; returns the message count per topic from the chunks.

    Every chunk index points at its chunk record with the right length, sizes,
    compression and time range; the chunk decompresses to its uncompressed size
    with its CRC; every message index entry points at a message of its channel
    and log time, and every message is indexed; the statistics, the schemas and
    the channels of the summary are what the chunks hold.
    """
    blob = path.read_bytes()
    assert blob[:8] == blob[-8:] == b"\x89MCAP0\r\n"
    top = {off: (op, n) for op, off, n in _records(blob, 8, len(blob) - 8)}
    with path.open("rb") as fh:
        summary = make_reader(fh, validate_crcs=True).get_summary()
    assert summary is not None and summary.statistics is not None
    assert len(summary.chunk_indexes) == sum(op == 0x06 for op, _ in top.values())
    counts: Counter[int] = Counter()
    schemas_in_chunks: set[int] = set()
    channels_in_chunks: dict[int, int] = {}
    for ci in summary.chunk_indexes:
        op, n = top[ci.chunk_start_offset]
        assert op == 0x06 and ci.chunk_length == 9 + n
        body = blob[ci.chunk_start_offset + 9 : ci.chunk_start_offset + 9 + n]
        start, end, usize = (int.from_bytes(body[k : k + 8], "little") for k in (0, 8, 16))
        crc = int.from_bytes(body[24:28], "little")
        clen = int.from_bytes(body[28:32], "little")
        compression = body[32 : 32 + clen].decode()
        size = int.from_bytes(body[32 + clen : 40 + clen], "little")
        data = body[40 + clen : 40 + clen + size]
        raw = _decompress(compression, data, usize)
        assert len(raw) == usize == ci.uncompressed_size and ci.compressed_size == size
        assert ci.compression == compression and crc == zlib.crc32(raw) != 0
        messages: dict[int, tuple[int, int]] = {}
        for rop, roff, _ in _records(raw, 0, len(raw)):
            if rop == 0x05:
                cid = int.from_bytes(raw[roff + 9 : roff + 11], "little")
                log = int.from_bytes(raw[roff + 15 : roff + 23], "little")
                messages[roff] = (cid, log)
                counts[cid] += 1
            elif rop == 0x03:
                schemas_in_chunks.add(int.from_bytes(raw[roff + 9 : roff + 11], "little"))
            elif rop == 0x04:
                cid = int.from_bytes(raw[roff + 9 : roff + 11], "little")
                channels_in_chunks[cid] = int.from_bytes(raw[roff + 11 : roff + 13], "little")
        logs = [t for _, t in messages.values()]
        assert (ci.message_start_time, ci.message_end_time) == (min(logs), max(logs))
        assert (start, end) == (min(logs), max(logs))
        indexed: set[int] = set()
        index_end = ci.chunk_start_offset + ci.chunk_length
        for cid, at in ci.message_index_offsets.items():
            op, n = top[at]
            assert op == 0x07 and int.from_bytes(blob[at + 9 : at + 11], "little") == cid
            entries = blob[at + 15 : at + 9 + n]
            for k in range(0, len(entries), 16):
                log = int.from_bytes(entries[k : k + 8], "little")
                off = int.from_bytes(entries[k + 8 : k + 16], "little")
                assert messages[off] == (cid, log)
                indexed.add(off)
            index_end = max(index_end, at + 9 + n)
        assert indexed == set(messages), "every message of a chunk is in its message index"
        assert ci.message_index_length == index_end - ci.chunk_start_offset - ci.chunk_length
    stats = summary.statistics
    assert dict(stats.channel_message_counts) == dict(counts)
    assert stats.message_count == sum(counts.values())
    assert stats.chunk_count == len(summary.chunk_indexes)
    # Every channel and schema of the summary was declared in the data, before its messages.
    assert set(summary.channels) == set(channels_in_chunks) == set(counts)
    assert set(summary.schemas) == schemas_in_chunks == set(channels_in_chunks.values())
    return {summary.channels[c].topic: n for c, n in counts.items()}


def _check_rosbag2_metadata(path: Path, counts: dict[str, int], name: str | None = None) -> dict:
    """The metadata record's YAML names the file and holds the real counts and times."""
    with path.open("rb") as fh:
        reader = make_reader(fh)
        (record,) = [m for m in reader.iter_metadata() if m.name == "rosbag2"]
        summary = reader.get_summary()
    assert summary is not None and summary.statistics is not None
    stats = summary.statistics
    info = yaml.safe_load(record.metadata["serialized_metadata"])
    info = info.get("rosbag2_bagfile_information", info)
    assert info["relative_file_paths"] == [name or path.name]
    assert [f["path"] for f in info["files"]] == [name or path.name]
    assert info["storage_identifier"] == "mcap"
    got = {
        t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]
    }
    assert got == counts and info["message_count"] == sum(counts.values())
    assert info["starting_time"]["nanoseconds_since_epoch"] == stats.message_start_time
    assert info["duration"]["nanoseconds"] == stats.message_end_time - stats.message_start_time
    return dict(info)


def _decode_all(path: Path) -> dict[str, list[tuple[int, Any]]]:
    """Every message decoded by its embedded schema (mcap-ros2-support), then by rosbags."""
    out: dict[str, list[tuple[int, Any]]] = {}
    with path.open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            assert schema is not None and schema.encoding == "ros2msg"
            out.setdefault(channel.topic, []).append((message.log_time, decoded))
    with AnyReader([path]) as bag:
        n = 0
        for conn, _, raw in bag.messages():
            bag.deserialize(raw, conn.msgtype)
            n += 1
    assert n == sum(len(v) for v in out.values())
    return out


@pytest.mark.parametrize("chunks", ["zstd", "lz4", "none"])
def test_every_chunk_compression_reads_in_outside_tools(
    tmp_path: Path, results: list[PairResult], chunks: str
) -> None:
    (seg,) = _record(tmp_path, results, compression="png", chunk_compression=chunks)
    counts = _check_structure(seg)
    assert sum(counts.values()) == 2 + PER_PAIR * len(results)
    _check_rosbag2_metadata(seg, counts)
    decoded = _decode_all(seg)
    assert {t: len(v) for t, v in decoded.items()} == counts
    assert len(replay(seg)) == len(results)


def test_annotations_carry_exactly_their_images_header_stamps(
    tmp_path: Path, results: list[PairResult]
) -> None:
    (seg,) = _record(tmp_path, results, compression="none", chunk_compression="lz4")
    decoded = _decode_all(seg)

    def stamps(topic: str) -> list[int]:
        return [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in decoded[topic]]

    for stream, skew in (("color", 0), ("ir", IR_SKEW_NS)):
        want = [r.pair.host_stamp_ns + skew for r in results]
        assert stamps(f"/d435/{stream}/image_raw") == want
        for _, ann in decoded[f"/d435/{stream}/annotations"]:
            times = {a.timestamp.sec * 10**9 + a.timestamp.nanosec for a in ann.points}
            times |= {a.timestamp.sec * 10**9 + a.timestamp.nanosec for a in ann.texts}
            assert len(times) == 1  # every item of one message: its image's stamp
        got = [
            next(iter({a.timestamp.sec * 10**9 + a.timestamp.nanosec for a in ann.points}))
            for _, ann in decoded[f"/d435/{stream}/annotations"]
        ]
        assert got == want


# -- rotation ------------------------------------------------------------------------------


def _check_self_contained(seg: Path, cameras: int = 1) -> dict[str, int]:
    """A finished segment that needs no other: description, /tf_static, schemas, metadata."""
    counts = _check_structure(seg)
    assert counts["/retrocam/recording"] == counts["/tf_static"] == cameras
    _check_rosbag2_metadata(seg, counts)
    _decode_all(seg)
    return counts


def test_a_tiny_max_size_rotates_after_every_pair_and_each_segment_stands_alone(
    tmp_path: Path, results: list[PairResult]
) -> None:
    segments = _record(tmp_path, results, compression="jpeg", max_size_mb=0.001)
    # 1 kB is less than one pair: every pair fills its segment, the next opens a new one.
    assert len(segments) == len(results)
    assert not list(tmp_path.glob("*.partial"))
    # The directory of segments is no bag: the error names a file to give instead.
    with pytest.raises(RecordingError, match=r"a directory of 4 MCAP files .* give one file"):
        replay(tmp_path)
    for seg, r in zip(segments, results, strict=True):
        assert sum(_check_self_contained(seg).values()) == 2 + PER_PAIR
        (got,) = replay(seg)
        assert got.host_stamp_ns == r.pair.host_stamp_ns


def test_a_duration_rotation_mid_run_leaves_finished_segments(
    tmp_path: Path, results: list[PairResult], monkeypatch: pytest.MonkeyPatch
) -> None:
    clock = [1000.0]
    monkeypatch.setattr(time, "monotonic", lambda: clock[0])
    out = RecordOutput(RecordOptions(path=tmp_path, compression="png", max_duration_s=1.0))
    for i, r in enumerate(results):
        clock[0] = 1000.0 + 0.6 * i  # a segment holds the pairs of one second: 2 of them
        out.write(r)
    out.close()
    assert len(out.segments) == 2
    got = []
    for seg in out.segments:
        assert sum(_check_self_contained(seg).values()) == 2 + 2 * PER_PAIR
        got += [p.host_stamp_ns for p in replay(seg)]
    assert got == [r.pair.host_stamp_ns for r in results]


# -- two cameras, many markers, the environment -----------------------------------------------


def test_two_cameras_in_one_file(tmp_path: Path, results: list[PairResult]) -> None:
    rear = [
        dataclasses.replace(r, pair=dataclasses.replace(r.pair, camera_name="rear"))
        for r in results
    ]
    mixed = [x for pair in zip(results, rear, strict=True) for x in pair]
    (seg,) = _record(tmp_path, mixed, compression="png")
    counts = _check_self_contained(seg, cameras=2)
    assert counts["/d435/markers"] == counts["/rear/markers"] == len(results)
    assert counts["/tf"] == 2 * len(results)  # one TFMessage per pair of each camera
    for cam in ("d435", "rear"):
        with ReplayCamera(cam, source=seg, speed=0, camera=cam) as c:
            assert len(list(c.pairs())) == len(results)


def test_200_markers_in_one_pair(tmp_path: Path, results: list[PairResult]) -> None:
    r0 = results[0]
    many = tuple(dataclasses.replace(r0.markers[0], id=i) for i in range(200))
    (seg,) = _record(tmp_path, [dataclasses.replace(r0, markers=many)], compression="jpeg")
    decoded = _decode_all(seg)
    _check_structure(seg)
    assert len(decoded["/tf"][0][1].transforms) == 200
    assert len(decoded["/d435/marker_poses"][0][1].poses) == 200


@pytest.mark.parametrize(
    "distro",
    ["garbage: {[", "x" * 10_000, "jazzy\n  rolling", "\x07", "jazzy\udcff"],
    ids=["yaml", "10kB", "newline", "control", "not-utf8"],
)
def test_any_ros_distro_gives_metadata_that_parses(
    tmp_path: Path, results: list[PairResult], monkeypatch: pytest.MonkeyPatch, distro: str
) -> None:
    monkeypatch.setenv("ROS_DISTRO", distro)
    (seg,) = _record(tmp_path, results[:1], compression="jpeg")
    info = _check_rosbag2_metadata(seg, _check_structure(seg))
    assert isinstance(info["ros_distro"], str)
    # As it was set; bytes that are not UTF-8 (Python's lone surrogates) as U+FFFD.
    assert info["ros_distro"] == distro.strip().replace("\udcff", "\ufffd")
    info["ros_distro"].encode("utf-8")  # text any reader can decode


@pytest.mark.parametrize("name", ["front cam", "1front", "a/b", "front/", "x//y", "ü", ""])
def test_a_camera_name_that_makes_no_ros_topic_is_refused(
    tmp_path: Path, d435_pairs: list[FramePair], name: str
) -> None:
    # A name that is not a ROS name token gives topics ROS 2 refuses ("/front cam/...",
    # "/1front/...") or that retrocam's own replay cannot take apart ("/a/b/color/...").
    pair = dataclasses.replace(d435_pairs[0], camera_name=name)
    path = tmp_path / "rec.mcap"
    with pytest.raises(RecordingError, match="camera name") as exc, RecordingWriter(path) as w:
        w.write_pair(pair)
    assert "\n" not in str(exc.value)
    assert not list(tmp_path.iterdir())  # refused at its first pair: no (empty) recording
    # A writer told its cameras (as ``retrocam record`` does) refuses before making a file.
    other = tmp_path / "other.mcap"
    with pytest.raises(RecordingError, match="camera name"):
        RecordingWriter(other, devices={name: {}}).open()
    assert not other.exists() and not list(tmp_path.glob("other*"))


@pytest.mark.parametrize("out", ["rec.mcap", "bag"])
def test_a_recording_refused_at_its_first_pair_leaves_no_file(
    tmp_path: Path, kinect2_pairs: list[FramePair], out: str
) -> None:
    # ``retrocam record --ir-compression jpeg`` of a Kinect: its IR has 16 bits.
    path = tmp_path / out
    options = WriterOptions(ir="jpeg")
    with pytest.raises(RecordingError, match="16-bit IR"), RecordingWriter(path, options) as w:
        w.write_pair(kinect2_pairs[0])
    assert not list(tmp_path.iterdir())
    with RecordingWriter(path, WriterOptions(ir="png")) as w:  # a second try is not refused
        w.write_pair(kinect2_pairs[0])
    assert len(replay(path)) == 1


def test_a_failure_after_the_first_pair_keeps_the_recording(
    tmp_path: Path, d435_pairs: list[FramePair]
) -> None:
    path = tmp_path / "rec.mcap"
    try:
        with RecordingWriter(path) as w:
            w.write_pair(d435_pairs[0])
            raise KeyboardInterrupt  # (Ctrl-C after the first pair)
    except KeyboardInterrupt:
        pass
    assert len(replay(path)) == 1


# -- crashes and full disks ------------------------------------------------------------------


def test_a_leftover_that_cannot_be_finished_for_a_full_disk_is_kept_for_the_next_start(
    tmp_path: Path, results: list[PairResult], monkeypatch: pytest.MonkeyPatch
) -> None:
    # A segment cut off mid-run (the summary is gone), then a restart on a full disk.
    (seg,) = _record(tmp_path / "made", results, compression="jpeg")
    rec = tmp_path / "rec"
    partial = rec / f"{seg.name}.partial"
    partial.mkdir(parents=True)
    (partial / f"{seg.name}.partial.mcap").write_bytes(seg.read_bytes()[:-2000])
    import mcap.writer

    def full(self: object) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    with monkeypatch.context() as mp:
        mp.setattr(mcap.writer.Writer, "finish", full)
        assert recover_leftovers(rec) == []
    # Nothing is wrong with the leftover: it stays to be finished once there is room.
    assert partial.is_dir() and not list(rec.glob("*.damaged*"))
    assert not list(rec.glob("*.recovering"))
    (done,) = recover_leftovers(rec)
    assert done.path == rec / seg.name and not partial.exists()
    assert len(replay(done.path)) == len(results)


class _Disk:
    """The file system the segments go to: ``full`` makes every write of a chunk fail."""

    full = False

    def __init__(self, real: Any) -> None:
        self._real = real

    def write(self, data: Any) -> int:
        if _Disk.full:
            raise OSError(errno.ENOSPC, "No space left on device")
        return int(self._real.write(data))

    def close(self) -> None:
        # A buffered file flushes at close: on a full disk that fails too, after closing.
        self._real.close()
        if _Disk.full:
            raise OSError(errno.ENOSPC, "No space left on device")

    def __getattr__(self, name: str) -> Any:
        return getattr(self._real, name)


@pytest.fixture
def disk(monkeypatch: pytest.MonkeyPatch) -> type[_Disk]:
    """Every segment's file on ``_Disk``; a chunk closes after every pair."""
    real_init = writer._CrcMcapWriter.__init__

    def init(self: Any, *args: Any) -> None:
        real_init(self, *args)
        self.bio = _Disk(self.bio)

    monkeypatch.setattr(writer._CrcMcapWriter, "__init__", init)
    monkeypatch.setattr(writer, "CHUNK_BYTES", 1)
    monkeypatch.setattr(_Disk, "full", False)
    return _Disk


def test_recording_resumes_in_a_new_segment_once_a_full_disk_has_room(
    tmp_path: Path,
    results: list[PairResult],
    disk: type[_Disk],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from retrocam.outputs import record

    clock = [100.0]
    monkeypatch.setattr(record.time, "monotonic", lambda: clock[0])
    out = RecordOutput(RecordOptions(path=tmp_path, compression="jpeg"))
    for r in results[:3]:
        out.write(r)
    disk.full = True
    with pytest.raises(RecordingError, match="No space left on device"):
        out.write(results[3])
    # Until RETRY_S has passed, each pair fails at once, saying why, and no file is tried.
    clock[0] += 1.0
    with pytest.raises(RecordingError, match=r"not recording since .*No space left"):
        out.write(results[0])
    assert len(list(tmp_path.iterdir())) == 1
    # The retry while the disk is still full: that segment fails at its first chunk, and
    # is removed (nothing of it reached the disk; the next start would set it aside).
    clock[0] += record.RETRY_S
    with pytest.raises(RecordingError, match="No space left on device"):
        out.write(results[0])
    assert len(list(tmp_path.iterdir())) == 1
    disk.full = False  # room again
    clock[0] += record.RETRY_S
    for r in results[:3]:
        out.write(r)
    out.close()
    (first,) = tmp_path.glob("*.partial")  # stays unfinished; finished at the next start
    assert [p.host_stamp_ns for p in replay(first)] == [r.pair.host_stamp_ns for r in results[:3]]
    (second,) = out.segments
    assert second.name.endswith("_0003.mcap")
    assert [p.host_stamp_ns for p in replay(second)] == [r.pair.host_stamp_ns for r in results[:3]]
    _check_self_contained(second)


def test_a_segment_that_cannot_be_created_leaves_nothing(
    tmp_path: Path,
    results: list[PairResult],
    disk: type[_Disk],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    def full_open(self: Any) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(writer._Writer, "open", full_open)
    out = RecordOutput(RecordOptions(path=tmp_path))
    with pytest.raises(RecordingError, match="cannot create recording: No space left"):
        out.write(results[0])
    out.close()
    assert list(tmp_path.iterdir()) == []  # no empty leftover for the next start to set aside


def test_an_unfinished_recording_of_the_same_name_is_kept(
    tmp_path: Path, d435_pairs: list[FramePair]
) -> None:
    # ``retrocam record -o clip.mcap`` killed, then run again: the first run's pairs are
    # in clip.mcap.partial/, and the second run must not delete them.
    partial = tmp_path / "clip.mcap.partial"
    partial.mkdir()
    (partial / "clip.mcap.partial.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\0" * 100)
    with pytest.raises(RecordingError, match="unfinished recording of clip.mcap"):
        RecordingWriter(tmp_path / "clip.mcap").open()
    assert (partial / "clip.mcap.partial.mcap").stat().st_size == 108


def test_a_restart_within_the_same_second_takes_the_next_segment_names(
    tmp_path: Path, results: list[PairResult], monkeypatch: pytest.MonkeyPatch
) -> None:
    from retrocam.outputs import record

    monkeypatch.setattr(record.time, "strftime", lambda *_: "20260101T000000Z")
    first = RecordOutput(RecordOptions(path=tmp_path, compression="jpeg"))
    first.write(results[0])
    first._writer = None  # killed: its segment stays unfinished
    again = RecordOutput(RecordOptions(path=tmp_path, compression="jpeg"))
    assert [r.path.name for r in again.recovered] == ["retrocam_20260101T000000Z_0001.mcap"]
    again.write(results[1])
    again.close()
    assert [p.name for p in again.segments] == ["retrocam_20260101T000000Z_0002.mcap"]
    (pair,) = replay(again.segments[0])
    assert pair.host_stamp_ns == results[1].pair.host_stamp_ns


_KILLED_WRITER = """
import sys, dataclasses, numpy as np
from pathlib import Path
from retrocam.recording import writer
from retrocam.recording.writer import RecordingWriter, WriterOptions
from tests.recording.test_salvage import _small
from tests.conftest import synthetic_pairs
writer.CHUNK_BYTES = 30_000
base = synthetic_pairs("d435", 1)[0]
rng = np.random.default_rng(3)
w = RecordingWriter(Path(sys.argv[1]), WriterOptions(chunk_compression="zstd")).open()
i = 0
while True:
    p = _small(base, rng)
    host = p.color.host_stamp_ns + i * 33_000_000
    c = dataclasses.replace(p.color, host_stamp_ns=host, stamp_ns=p.color.stamp_ns + i * 33_000_000)
    r = dataclasses.replace(p.ir, host_stamp_ns=host, stamp_ns=c.stamp_ns)
    w.write_pair(dataclasses.replace(p, color=c, ir=r, seq=i, host_stamp=host))
    i += 1
    print(i, w.pairs_on_disk, flush=True)
"""


def test_sigkill_mid_zstd_chunk_then_restart_keeps_every_pair_on_disk(tmp_path: Path) -> None:
    rec = tmp_path / "rec"
    seg = rec / "seg.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-c", _KILLED_WRITER, str(seg)],
        stdout=subprocess.PIPE,
        text=True,
        cwd=Path(__file__).resolve().parents[2],
    )
    assert proc.stdout is not None
    on_disk = 0
    for line in proc.stdout:
        written, on_disk = map(int, line.split())
        if on_disk >= 20 and written > on_disk:  # killed with a chunk half full
            break
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(10)
    for line in proc.stdout:  # what it printed before the kill reached it
        written, on_disk = map(int, line.split())
    assert (rec / "seg.mcap.partial").is_dir()
    (done,) = RecordOutput(RecordOptions(path=rec)).recovered
    got = replay(done.path)
    # Everything in the chunks that reached the disk; the open chunk never did. (The kill may
    # land after the writer closed one more chunk for the next pair, before it printed.)
    assert 20 <= on_disk <= len(got) <= written + 1
    _check_structure(done.path)


# -- lz4 chunks: the damage sweeps again ------------------------------------------------------


@pytest.fixture(scope="module")
def stored_lz4(small_pairs: list[FramePair], tmp_path_factory: pytest.TempPathFactory) -> Path:  # noqa: F811
    """16 small pairs, about two to a chunk, lz4 chunks."""
    path = tmp_path_factory.mktemp("lz4") / "rec.mcap"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(writer, "CHUNK_BYTES", 20_000)
        write_recording(path, small_pairs, WriterOptions.preset("png", chunk_compression="lz4"))
    return path


@pytest.fixture(scope="module")
def chunks_lz4(stored_lz4: Path) -> dict[int, list[tuple[int, int]]]:
    return pair_chunks(stored_lz4)


def test_lz4_chunks_hold_the_crc_of_their_records(stored_lz4: Path) -> None:
    data = stored_lz4.read_bytes()
    scan = salvage.scan(stored_lz4)
    assert scan.clean and len(scan.chunks) > 4
    for c in scan.chunks:
        assert c.compression == "lz4"
        records = mcap_records.chunk_at(data, c.offset, len(data))[2]
        assert mcap_records.u32(data, c.offset + 9 + 24) == zlib.crc32(records) != 0
    assert len(replay(stored_lz4)) == PAIRS


@SWEEP
@given(fraction=st.floats(0.0, 1.0))
def test_truncation_anywhere_salvages_every_intact_lz4_chunk(
    tmp_path: Path,
    stored_lz4: Path,
    chunks_lz4: dict[int, list[tuple[int, int]]],
    small_pairs: list[FramePair],  # noqa: F811
    fraction: float,
) -> None:
    data = stored_lz4.read_bytes()
    cut = int(fraction * (len(data) - 1))
    intact = {t for t, chunks in chunks_lz4.items() if all(e <= cut for _, e in chunks)}
    _check_salvage(tmp_path, data[:cut], intact, small_pairs)


@SWEEP
@given(fraction=st.floats(0.0, 1.0), length=st.sampled_from([1, 20, 700, 16384]))
def test_corruption_anywhere_salvages_every_intact_lz4_chunk(
    tmp_path: Path,
    stored_lz4: Path,
    chunks_lz4: dict[int, list[tuple[int, int]]],
    small_pairs: list[FramePair],  # noqa: F811
    fraction: float,
    length: int,
) -> None:
    data = bytearray(stored_lz4.read_bytes())
    at = int(fraction * (len(data) - 1))
    end = min(len(data), at + length)
    data[at:end] = bytes((b ^ 0xA5) for b in data[at:end])
    intact = {t for t, chunks in chunks_lz4.items() if all(e <= at or s >= end for s, e in chunks)}
    if at < 8 and end >= len(data) - 8:
        intact = set()
    _check_salvage(tmp_path, bytes(data), intact, small_pairs)


def test_the_structure_check_catches_a_wrong_message_index(tmp_path: Path) -> None:
    """The checker itself: a message index entry moved by one byte fails it."""
    path = tmp_path / "x.mcap"
    with path.open("wb") as fh:
        from mcap.writer import Writer

        w = Writer(fh)
        w.start()
        s = w.register_schema("a", "ros2msg", b"")
        c = w.register_channel("/a", "cdr", s)
        for t in range(3):
            w.add_message(c, t + 1, b"x" * 10, t + 1)
        w.finish()
    assert _check_structure(path) == {"/a": 3}
    blob = bytearray(path.read_bytes())
    with io.BytesIO(bytes(blob)) as fh:
        ci = make_reader(fh).get_summary().chunk_indexes[0]  # type: ignore[union-attr]
    at = next(iter(ci.message_index_offsets.values())) + 15 + 8  # the first entry's offset
    blob[at] += 1
    path.write_bytes(bytes(blob))
    with pytest.raises((AssertionError, KeyError)):
        _check_structure(path)


def test_a_cut_inside_a_large_lz4_chunk_gives_its_complete_blocks(
    tmp_path: Path,
    small_pairs: list[FramePair],  # noqa: F811
) -> None:
    # Every pair in one chunk of about 200 KiB: lz4 frames hold 64 KiB blocks.
    path = write_recording(
        tmp_path / "one.mcap", small_pairs, WriterOptions.preset("png", chunk_compression="lz4")
    )
    scan = salvage.scan(path)
    (big,) = [c for c in scan.chunks if c.uncompressed_size > 150_000]
    cut = big.records_start + int(0.9 * big.records_length)
    # _check_salvage: every pair delivered is exact (images equal to those written).
    got = _check_salvage(tmp_path, path.read_bytes()[:cut], set(), small_pairs)
    # The complete blocks' pairs (at least two 64 KiB blocks of the 200), less the one cut.
    assert 3 <= got < PAIRS


def test_a_kill_between_finishing_and_tidying_up_is_no_damage(
    tmp_path: Path, results: list[PairResult], caplog: pytest.LogCaptureFixture
) -> None:
    # Killed after the finished file was renamed into place, before its emptied
    # NAME.mcap.partial/ was removed: the recording is whole.
    (seg,) = _record(tmp_path, results[:2], compression="jpeg")
    (tmp_path / f"{seg.name}.partial").mkdir()
    with caplog.at_level("WARNING"):
        assert recover_leftovers(tmp_path) == []
    assert sorted(p.name for p in tmp_path.iterdir()) == [seg.name]
    assert "ERROR" not in caplog.text and len(replay(seg)) == 2


def test_recovery_never_replaces_a_finished_file(tmp_path: Path, results: list[PairResult]) -> None:
    (seg,) = _record(tmp_path, results[:2], compression="jpeg")
    before = seg.read_bytes()
    partial = tmp_path / f"{seg.name}.partial"
    partial.mkdir()
    (partial / f"{seg.name}.partial.mcap").write_bytes(before[:-3000])
    recover_leftovers(tmp_path)
    assert seg.read_bytes() == before
    # The leftover is kept (set aside, with the reason), not deleted.
    (aside,) = tmp_path.glob("*.damaged")
    assert (aside / f"{seg.name}.partial.mcap").stat().st_size == len(before) - 3000


def test_a_marker_with_a_non_finite_covariance_writes_no_nan(
    tmp_path: Path, results: list[PairResult]
) -> None:
    # A pose itself cannot hold NaN (``Transform`` refuses it); its covariance can. Live
    # ROS 2 leaves such a marker out of /tf and the pose topics; so does the recording.
    from retrocam.recording.detections import write_detections

    r0 = results[0]
    bad = dataclasses.replace(r0.markers[0], cov=np.full((6, 6), np.nan))
    result = dataclasses.replace(r0, markers=(bad, *r0.markers[1:]))
    path = tmp_path / "rec.mcap"
    with RecordingWriter(path) as w:
        w.write_pair(result.pair, finish=False)
        write_detections(w, result, lambda i: f"d435_marker_{i}")
        w.finish_pair()
    decoded = _decode_all(path)
    kept = sorted(m.id for m in r0.markers[1:])
    children = [t.child_frame_id for t in decoded["/tf"][0][1].transforms]
    assert children == [f"d435_marker_{i}" for i in kept]
    assert len(decoded["/d435/marker_poses"][0][1].poses) == len(kept)

    def numbers(msg: Any) -> list[float]:
        """Every float in a decoded message (mcap-ros2-support's classes have slots)."""
        if isinstance(msg, float):
            return [msg]
        if isinstance(msg, (list, tuple)):
            return [x for v in msg for x in numbers(v)]
        slots = getattr(type(msg), "__slots__", ())
        return [x for name in slots for x in numbers(getattr(msg, name))]

    for topic in ("/tf", "/d435/marker_poses", "/d435/marker_visuals"):
        values = numbers(decoded[topic][0][1])
        assert len(values) >= 7 and np.isfinite(values).all(), topic


@pytest.mark.parametrize(
    ("options", "warned"),
    [
        ({"compression": "none", "jpeg_quality": 50}, True),
        ({"compression": "png", "jpeg_quality": 50, "chunk_compression": "lz4"}, True),
        ({"compression": "jpeg", "jpeg_quality": 50, "chunk_compression": "zstd"}, False),
        ({"compression": "none", "chunk_compression": "none"}, False),
    ],
)
def test_options_that_validate_but_do_nothing_are_named(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, options: dict[str, Any], warned: bool
) -> None:
    # JPEG images in zstd chunks are valid and sensible (zstd still packs the rest of the
    # pair; docs/recordings.md has the figures); a JPEG quality without JPEG does nothing.
    with caplog.at_level("WARNING"):
        RecordOutput(RecordOptions(path=tmp_path, **options)).close()
    assert ("jpeg_quality 50 has no effect" in caplog.text) is warned


def test_a_pair_larger_than_rosbags_chunk_limit_stays_in_one_chunk(
    tmp_path: Path, results: list[PairResult]
) -> None:
    # Raw D435 colour is 2.7 MB, past the 1 MiB at which rosbags closes a chunk by itself
    # (between a pair's colour and IR, once). A pair's messages stay together: a damaged
    # chunk takes whole pairs, and "pairs on disk" counts whole pairs.
    (seg,) = _record(tmp_path, results, compression="none", chunk_compression="zstd")
    scan = salvage.scan(seg)
    blob = seg.read_bytes()
    setup = {
        c.id for c in scan.channels.values() if c.topic in ("/tf_static", "/retrocam/recording")
    }
    chunks_of: dict[int, set[int]] = {}
    for k, c in enumerate(scan.chunks):
        data = mcap_records.chunk_at(blob, c.offset, scan.size)[2]
        for op, s, _ in salvage.iter_records(data):
            if op == salvage.OP_MESSAGE and mcap_records.u16(data, s) not in setup:
                chunks_of.setdefault(mcap_records.u64(data, s + 6), set()).add(k)
    assert sorted(chunks_of) == [r.pair.host_stamp_ns for r in results]
    assert all(len(ks) == 1 for ks in chunks_of.values()), chunks_of
    _check_structure(seg)
