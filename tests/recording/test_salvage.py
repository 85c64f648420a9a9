"""Damaged and unfinished recordings: what is salvaged, what is counted lost, and never a traceback."""

from __future__ import annotations

import dataclasses
import logging
import shutil
import tempfile
import zlib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from retrocam.backends.replay import ReplayCamera
from retrocam.camera_model import CameraModel
from retrocam.errors import RecordingError, RetrocamError
from retrocam.frames import FramePair
from retrocam.outputs.record import RecordOptions, RecordOutput
from retrocam.recording import RecordingReader, WriterOptions, mcap_records, salvage, writer
from retrocam.result import PairResult
from tests.conftest import synthetic_pairs, write_recording

PAIRS = 16


def _small(pair: FramePair, rng: np.random.Generator) -> FramePair:
    """``pair`` with small noise images (incompressible), so a recording has many chunks."""

    def frame(f: object, shape: tuple[int, ...]) -> object:
        image = rng.integers(0, 256, shape, dtype=np.uint8)
        model = CameraModel.pinhole(shape[1], shape[0], 60.0)
        return dataclasses.replace(f, image=image, model=model)  # type: ignore[type-var]

    return dataclasses.replace(
        pair,
        color=frame(pair.color, (48, 64, 3)),  # type: ignore[arg-type]
        ir=frame(pair.ir, (48, 64)),  # type: ignore[arg-type]
    )


@pytest.fixture(scope="module")
def small_pairs() -> list[FramePair]:
    rng = np.random.default_rng(7)
    base = synthetic_pairs("d435", 2)
    out = []
    for i in range(PAIRS):
        p = _small(base[i % 2], rng)
        stamp = p.color.stamp_ns + i * 33_000_000
        host = p.color.host_stamp_ns + i * 33_000_000
        color = dataclasses.replace(p.color, stamp_ns=stamp, host_stamp_ns=host, seq=i)
        ir = dataclasses.replace(p.ir, stamp_ns=stamp, host_stamp_ns=host, seq=i)
        # Logged (and header-stamped) at the pair's host stamp: one log time per pair.
        out.append(dataclasses.replace(p, color=color, ir=ir, seq=i, host_stamp=host))
    return out


@pytest.fixture(scope="module")
def stored(small_pairs: list[FramePair], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A recording of 16 small pairs, about two pairs to a chunk, chunks uncompressed (the
    damage sweeps know where each pair's bytes are; test_salvage_zstd.py has zstd chunks)."""
    path = tmp_path_factory.mktemp("stored") / "rec.mcap"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(writer, "CHUNK_BYTES", 20_000)
        write_recording(path, small_pairs, WriterOptions.preset("png", chunk_compression="none"))
    return path


def replay(path: Path, **options: object) -> list[FramePair]:
    with ReplayCamera("cam", source=path, speed=0, **options) as cam:
        return list(cam.pairs())


def pair_chunks(path: Path) -> dict[int, list[tuple[int, int]]]:
    """Per pair (its log time), the (start, end) of every chunk record it needs.

    That is the chunks holding its messages, and the one holding the description
    and ``/tf_static`` (every pair needs the IR->colour transform).
    """
    scan = salvage.scan(path)
    blob = path.read_bytes()
    setup = {
        c.id for c in scan.channels.values() if c.topic in ("/tf_static", "/retrocam/recording")
    }
    out: dict[int, list[tuple[int, int]]] = {}
    common: list[tuple[int, int]] = []
    for c in scan.chunks:
        end = c.records_start + c.records_length
        data = mcap_records.chunk_at(blob, c.offset, scan.size)[2]
        for op, s, _ in salvage.iter_records(data):
            if op == salvage.OP_MESSAGE:
                if mcap_records.u16(data, s) in setup:
                    common.append((c.offset, end))
                    continue
                out.setdefault(mcap_records.u64(data, s + 6), []).append((c.offset, end))
    return {t: chunks + common for t, chunks in out.items()}


# -- 1. leftovers ------------------------------------------------------------------------------


def _leftover(directory: Path, name: str, data: bytes) -> Path:
    partial = directory / f"{name}.partial"
    partial.mkdir(parents=True)
    (partial / f"{name}.partial.mcap").write_bytes(data)
    return partial


def test_a_damaged_leftover_is_salvaged_into_a_finished_file_at_start(
    tmp_path: Path, stored: Path, caplog: pytest.LogCaptureFixture
) -> None:
    data = bytearray(stored.read_bytes())
    # Overwrite bytes in the middle (what made the old recovery raise struct.error), and cut the end.
    middle = len(data) // 2
    data[middle : middle + 64] = b"\xff" * 64
    rec = tmp_path / "rec"
    partial = _leftover(rec, "seg.mcap", bytes(data[: len(data) - 5000]))
    out = RecordOutput(RecordOptions(path=rec))  # must not raise
    out.close()
    final = rec / "seg.mcap"
    assert not partial.exists()
    assert [r.path for r in out.recovered] == [final]
    reader = RecordingReader(final).open()
    assert reader.scan is not None and reader.scan.clean  # finished, with chunk CRCs
    reader.close()
    got = replay(final)
    assert 4 <= len(got) < PAIRS
    assert "recovered" in caplog.text and "damaged at byte" in caplog.text


def test_an_unreadable_leftover_is_moved_aside_with_a_reason(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    rec = tmp_path / "rec"
    _leftover(rec, "seg.mcap", b"\x89MCAP0\r\n" + b"garbage" * 100)
    with caplog.at_level(logging.ERROR):
        out = RecordOutput(RecordOptions(path=rec))
    out.close()
    assert not (rec / "seg.mcap").exists()
    assert (rec / "seg.mcap.damaged").is_dir()
    assert "nothing readable" in caplog.text and "moved it aside" in caplog.text
    caplog.clear()
    RecordOutput(RecordOptions(path=rec)).close()  # nothing is tried again
    assert "seg.mcap" not in caplog.text


def test_a_half_written_recovery_is_redone(tmp_path: Path, stored: Path) -> None:
    rec = tmp_path / "rec"
    _leftover(rec, "seg.mcap", stored.read_bytes()[:-3000])
    (rec / "seg.mcap").write_bytes(stored.read_bytes()[:5000])  # a recovery cut short
    RecordOutput(RecordOptions(path=rec)).close()
    assert len(replay(rec / "seg.mcap")) == PAIRS


def test_replaying_a_partial_makes_no_copy(
    tmp_path: Path, stored: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    partial = _leftover(tmp_path, "seg.mcap", stored.read_bytes()[:-3000])
    temp = tmp_path / "tmp"
    temp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(temp))
    assert len(replay(partial)) == PAIRS
    assert not list(temp.iterdir())
    assert not [p for p in tmp_path.iterdir() if p.name not in ("seg.mcap.partial", "tmp")]


# -- 2. losses are counted, and fail the replay unless accepted --------------------------------


def test_zeroed_bytes_lose_pairs_that_are_counted_and_fail_the_replay(
    tmp_path: Path, stored: Path, caplog: pytest.LogCaptureFixture
) -> None:
    data = bytearray(stored.read_bytes())
    middle = len(data) // 2
    data[middle : middle + 16384] = bytes(16384)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(
        RecordingError, match=r"recording damaged after pair \d+: \d+ of 16 pairs lost"
    ):
        replay(bad)
    got = replay(bad, accept_damage=True)
    assert 0 < len(got) < PAIRS
    assert f"{PAIRS - len(got)} of 16 pairs lost" in caplog.text


def test_the_writer_stores_chunk_crcs(stored: Path) -> None:
    from mcap.reader import make_reader

    data = stored.read_bytes()
    scan = salvage.scan(stored)
    assert len(scan.chunks) > 4
    for c in scan.chunks:
        crc = mcap_records.u32(data, c.offset + 9 + 24)
        assert crc != 0
        assert crc == zlib.crc32(data[c.records_start : c.records_start + c.records_length])
    with stored.open("rb") as fh:
        assert sum(1 for _ in make_reader(fh, validate_crcs=True).iter_messages()) > PAIRS


def test_a_corrupted_jpeg_is_a_lost_pair_not_an_ir_only_pair(
    tmp_path: Path, d435_pairs: list[FramePair], monkeypatch: pytest.MonkeyPatch
) -> None:
    from retrocam.recording import writer as writer_module

    real = writer_module.compress_image
    calls = {"n": 0}

    def broken(image, stamp_ns, frame_id, fmt, quality=90):  # type: ignore[no-untyped-def]
        msg = real(image, stamp_ns, frame_id, fmt, quality)
        if fmt == "jpeg":
            calls["n"] += 1
            if calls["n"] == 3:  # the third colour image: a JPEG cut short (valid chunk CRC)
                msg.data = msg.data[:200]
        return msg

    monkeypatch.setattr(writer_module, "compress_image", broken)
    path = write_recording(tmp_path / "j.mcap", d435_pairs, WriterOptions.preset("jpeg"))
    with pytest.raises(RecordingError, match="after pair 2: 1 of 6 pairs lost"):
        replay(path)
    got = replay(path, accept_damage=True)
    assert [p.color.seq for p in got] == [0, 1, 3, 4, 5]


def test_a_flipped_byte_in_a_jpeg_fails_its_chunk_crc(
    tmp_path: Path, d435_pairs: list[FramePair]
) -> None:
    # Uncompressed chunks, so the JPEG is found in the file (a zstd chunk: test_salvage_zstd.py).
    options = WriterOptions.preset("jpeg", chunk_compression="none")
    path = write_recording(tmp_path / "j.mcap", d435_pairs, options)
    data = bytearray(path.read_bytes())
    at = data.index(b"\xff\xd8\xff", len(data) // 2) + 500  # inside a JPEG in the middle
    data[at] ^= 0x55
    path.write_bytes(bytes(data))
    with pytest.raises(RecordingError, match="chunk CRC mismatch"):
        replay(path)


# -- 3. never a traceback ----------------------------------------------------------------------


def test_an_unreadable_file_is_one_line(
    tmp_path: Path, stored: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    copy = tmp_path / "r.mcap"
    shutil.copy(stored, copy)
    real_open = Path.open

    def denied(self: Path, *a: object, **k: object):  # type: ignore[no-untyped-def]
        if self == copy:
            raise PermissionError(13, "Permission denied", str(self))
        return real_open(self, *a, **k)  # type: ignore[arg-type]

    monkeypatch.setattr(Path, "open", denied)
    with pytest.raises(RecordingError, match="cannot read the recording: Permission denied"):
        replay(copy)


def test_a_truncation_inside_the_first_chunk_gives_the_pairs_before_the_cut(
    tmp_path: Path, stored: Path
) -> None:
    # chunks[0] holds the description and /tf_static; chunks[1] the first pairs.
    first = salvage.scan(stored).chunks[1]
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(stored.read_bytes()[: first.records_start + first.records_length - 100])
    with pytest.raises(RecordingError, match="recording damaged after pair 1: an unknown number"):
        replay(cut)
    assert [p.color.seq for p in replay(cut, accept_damage=True)] == [0]


def test_ground_truth_that_is_not_a_pose_is_a_lost_pair(
    tmp_path: Path, d435_pairs: list[FramePair], monkeypatch: pytest.MonkeyPatch
) -> None:
    from retrocam.recording import writer as writer_module

    real = writer_module.transform_stamped
    calls = {"n": 0}

    def bad(T, parent, child, stamp):  # type: ignore[no-untyped-def]
        ts = real(T, parent, child, stamp)
        if "marker_" in child:
            calls["n"] += 1
            if calls["n"] == 1:
                ts.transform.rotation.w = 0.0  # what overwritten bytes make of a quaternion
                ts.transform.rotation.x = 0.0
                ts.transform.rotation.y = 0.0
                ts.transform.rotation.z = 0.0
        return ts

    monkeypatch.setattr(writer_module, "transform_stamped", bad)
    path = write_recording(tmp_path / "t.mcap", d435_pairs)
    with pytest.raises(RecordingError, match="1 of 6 pairs lost"):
        replay(path)


def _check_salvage(tmp_path: Path, blob: bytes, intact: set[int], pairs: list[FramePair]) -> int:
    """Replay ``blob``: no traceback, every pair logged at an ``intact`` time back, all exact."""
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(blob)
    by_log = {p.color.host_stamp_ns: p for p in pairs}  # what the writer logs each pair at
    try:
        got = replay(bad, accept_damage=True)
    except RetrocamError as exc:  # RecordingError, or ConfigError when /tf_static is lost
        error = str(exc)
    else:
        error = None
    if error is not None:
        assert "\n" not in error
        assert not intact, f"{error}; but pairs {sorted(intact)} lie in intact chunks"
        return 0
    by_stamp = {p.color.stamp_ns: p for p in pairs}
    assert {by_log[t].color.stamp_ns for t in intact} <= {p.color.stamp_ns for p in got}
    for p in got:  # nothing damaged is delivered
        want = by_stamp[p.color.stamp_ns]
        assert np.array_equal(p.color.image, want.color.image)
        assert np.array_equal(p.ir.image, want.ir.image)
    SALVAGED.append(len(got))
    return len(got)


#: Pairs salvaged per example of the sweeps (for the record; ``-s`` prints nothing).
SALVAGED: list[int] = []


SWEEP = settings(
    max_examples=150,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)


@pytest.mark.parametrize("cut", [-1, 20, 9, 7, 0])
def test_the_cuts_that_gave_tracebacks_give_pairs_or_one_line(
    tmp_path: Path, stored: Path, small_pairs: list[FramePair], cut: int
) -> None:
    data = stored.read_bytes()
    end = len(data) + cut if cut < 0 else cut
    intact = {
        t for t, chunks in pair_chunks_cached(stored).items() if all(e <= end for _, e in chunks)
    }
    assert _check_salvage(tmp_path, data[:end], intact, small_pairs) == len(intact)
    assert (cut == -1) == (len(intact) == PAIRS)


def test_an_overwritten_length_between_chunks_loses_no_chunk(
    tmp_path: Path, stored: Path, small_pairs: list[FramePair]
) -> None:
    """A message index after a chunk whose length is overwritten must not carry the scan on.

    Its new length still fits in the file, so a scan that trusted it jumped into
    the middle of a later chunk and lost the good chunks it stepped over.
    """
    data = bytearray(stored.read_bytes())
    first = salvage.scan(stored).chunks[0]
    index_at = first.records_start + first.records_length  # the first message index record
    assert data[index_at] == 0x07
    data[index_at + 2] ^= 0xA5  # the length's second byte: the record now reaches far on
    got = _check_salvage(tmp_path, bytes(data), set(pair_chunks_cached(stored)), small_pairs)
    assert got == PAIRS


@SWEEP
@given(fraction=st.floats(0.0, 1.0))
def test_truncation_anywhere_salvages_every_intact_chunk(
    tmp_path: Path, stored: Path, small_pairs: list[FramePair], fraction: float
) -> None:
    data = stored.read_bytes()
    cut = int(fraction * (len(data) - 1))
    intact = {
        t for t, chunks in pair_chunks_cached(stored).items() if all(e <= cut for _, e in chunks)
    }
    _check_salvage(tmp_path, data[:cut], intact, small_pairs)


@SWEEP
@given(fraction=st.floats(0.0, 1.0), length=st.sampled_from([1, 20, 700, 16384]))
def test_corruption_anywhere_salvages_every_intact_chunk(
    tmp_path: Path, stored: Path, small_pairs: list[FramePair], fraction: float, length: int
) -> None:
    data = bytearray(stored.read_bytes())
    at = int(fraction * (len(data) - 1))
    end = min(len(data), at + length)
    data[at:end] = bytes((b ^ 0xA5) for b in data[at:end])
    intact = {
        t
        for t, chunks in pair_chunks_cached(stored).items()
        if all(e <= at or s >= end for s, e in chunks)
    }
    if at < 8 and end >= len(data) - 8:
        intact = set()
    _check_salvage(tmp_path, bytes(data), intact, small_pairs)


_CHUNKS: dict[Path, dict[int, list[tuple[int, int]]]] = {}


def pair_chunks_cached(path: Path) -> dict[int, list[tuple[int, int]]]:
    if path not in _CHUNKS:
        _CHUNKS[path] = pair_chunks(path)
    return _CHUNKS[path]


class _Full:
    """A file on a disk that has just filled up."""

    def __init__(self, real: object) -> None:
        self._real = real

    def write(self, *_: object) -> int:
        raise OSError(28, "No space left on device")

    def __getattr__(self, name: str) -> object:
        return getattr(self._real, name)


def test_a_full_disk_counts_the_pairs_that_reached_the_file(
    tmp_path: Path,
    small_pairs: list[FramePair],
    monkeypatch: pytest.MonkeyPatch,
    caplog: pytest.LogCaptureFixture,
) -> None:
    monkeypatch.setattr(writer, "CHUNK_BYTES", 20_000)
    out = RecordOutput(RecordOptions(path=tmp_path / "rec", compression="png", poses=False))
    for pair in small_pairs[:10]:
        out.write(PairResult(pair, (), (), ()))
    w = out._writer
    assert w is not None and w._writer is not None
    storage = w._writer.storage

    storage.bio = _Full(storage.bio)
    with pytest.raises(RecordingError, match="No space left"):  # noqa: PT012 (the pair it fails on)
        for pair in small_pairs[10:]:
            out.write(PairResult(pair, (), (), ()))
    out.close()
    partial = next((tmp_path / "rec").glob("*.partial"))
    on_disk = len(replay(partial))
    assert w.pairs_on_disk == on_disk < w.pairs_written
    assert f"{on_disk} of {w.pairs_written} pairs reached the file" in caplog.text


def test_retrocam_replay_exits_1_on_damage_unless_accepted(tmp_path: Path, stored: Path) -> None:
    import subprocess
    import sys

    data = bytearray(stored.read_bytes())
    middle = len(data) // 2
    data[middle : middle + 64] = bytes(64)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))

    def run(*extra: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "retrocam", "replay", str(bad), "--json", *extra],
            capture_output=True,
            text=True,
            timeout=120,
            check=False,
        )

    failed = run()
    assert failed.returncode == 1, failed.stderr
    assert "Traceback" not in failed.stderr
    assert "recording damaged after pair" in failed.stderr and "--accept-damage" in failed.stderr
    accepted = run("--accept-damage")
    assert accepted.returncode == 0, accepted.stderr
    lost = PAIRS - len(accepted.stdout.splitlines())
    assert 0 < lost < PAIRS
    assert f"{lost} of 16 pairs lost" in accepted.stderr


@pytest.mark.parametrize("fraction", [0.3, 0.5, 0.7])
def test_zeroed_bytes_in_a_recording_without_crcs_are_counted(
    tmp_path: Path, fraction: float, caplog: pytest.LogCaptureFixture
) -> None:
    from tests.conftest import FAKES

    # fakes/d435.mcap predates the chunk CRCs: the record structure is what gives it away.
    data = bytearray((FAKES / "d435.mcap").read_bytes())
    at = int(len(data) * fraction)
    data[at : at + 65536] = bytes(65536)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(RecordingError, match=r"after pair \d+: \d+ of 16 pairs lost"):
        replay(bad)
    got = replay(bad, accept_damage=True)
    assert f"{16 - len(got)} of 16 pairs lost" in caplog.text
