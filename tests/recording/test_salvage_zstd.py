"""Damaged and unfinished recordings with zstd chunks (the default): the key salvage cases again.

``test_salvage.py`` sweeps recordings with uncompressed chunks; here the same
small pairs are written with zstd chunks, so every check, decompression and
resynchronisation goes through the compressed path: the chunk CRC covers the
uncompressed records, a damaged compressed chunk is lost whole, and a chunk
cut off by a truncation still gives the records of its complete zstd blocks.
"""

from __future__ import annotations

import zlib
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from retrocam.errors import RecordingError
from retrocam.frames import FramePair
from retrocam.outputs.record import RecordOptions, RecordOutput
from retrocam.recording import WriterOptions, mcap_records, salvage, writer
from tests.conftest import write_recording
from tests.recording.test_salvage import (
    PAIRS,
    SWEEP,
    _check_salvage,
    _leftover,
    pair_chunks,
    replay,
    small_pairs,  # noqa: F401 (a fixture)
)


@pytest.fixture(scope="module")
def stored_zstd(small_pairs: list[FramePair], tmp_path_factory: pytest.TempPathFactory) -> Path:  # noqa: F811
    """16 small pairs, about two to a chunk, zstd chunks."""
    path = tmp_path_factory.mktemp("zstd") / "rec.mcap"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(writer, "CHUNK_BYTES", 20_000)
        write_recording(path, small_pairs, WriterOptions.preset("png"))
    return path


@pytest.fixture(scope="module")
def chunks_zstd(stored_zstd: Path) -> dict[int, list[tuple[int, int]]]:
    return pair_chunks(stored_zstd)


def test_chunks_are_zstd_with_the_crc_of_their_records(stored_zstd: Path) -> None:
    data = stored_zstd.read_bytes()
    scan = salvage.scan(stored_zstd)
    assert scan.clean and len(scan.chunks) > 4
    for c in scan.chunks:
        assert c.compression == "zstd"
        records = mcap_records.chunk_at(data, c.offset, len(data))[2]
        assert len(records) == c.uncompressed_size
        assert mcap_records.u32(data, c.offset + 9 + 24) == zlib.crc32(records) != 0
    assert len(replay(stored_zstd)) == PAIRS


@pytest.mark.parametrize("cut", [-1, 20, 9, 0])
def test_cuts_give_pairs_or_one_line(
    tmp_path: Path,
    stored_zstd: Path,
    chunks_zstd: dict[int, list[tuple[int, int]]],
    small_pairs: list[FramePair],  # noqa: F811
    cut: int,
) -> None:
    data = stored_zstd.read_bytes()
    end = len(data) + cut if cut < 0 else cut
    intact = {t for t, chunks in chunks_zstd.items() if all(e <= end for _, e in chunks)}
    assert _check_salvage(tmp_path, data[:end], intact, small_pairs) == len(intact)


@SWEEP
@given(fraction=st.floats(0.0, 1.0))
def test_truncation_anywhere_salvages_every_intact_zstd_chunk(
    tmp_path: Path,
    stored_zstd: Path,
    chunks_zstd: dict[int, list[tuple[int, int]]],
    small_pairs: list[FramePair],  # noqa: F811
    fraction: float,
) -> None:
    data = stored_zstd.read_bytes()
    cut = int(fraction * (len(data) - 1))
    intact = {t for t, chunks in chunks_zstd.items() if all(e <= cut for _, e in chunks)}
    _check_salvage(tmp_path, data[:cut], intact, small_pairs)


@SWEEP
@given(fraction=st.floats(0.0, 1.0), length=st.sampled_from([1, 20, 700, 16384]))
def test_corruption_anywhere_salvages_every_intact_zstd_chunk(
    tmp_path: Path,
    stored_zstd: Path,
    chunks_zstd: dict[int, list[tuple[int, int]]],
    small_pairs: list[FramePair],  # noqa: F811
    fraction: float,
    length: int,
) -> None:
    data = bytearray(stored_zstd.read_bytes())
    at = int(fraction * (len(data) - 1))
    end = min(len(data), at + length)
    data[at:end] = bytes((b ^ 0xA5) for b in data[at:end])
    intact = {t for t, chunks in chunks_zstd.items() if all(e <= at or s >= end for s, e in chunks)}
    if at < 8 and end >= len(data) - 8:
        intact = set()
    _check_salvage(tmp_path, bytes(data), intact, small_pairs)


def test_a_flipped_byte_in_a_zstd_chunk_loses_that_chunk_only(
    tmp_path: Path,
    stored_zstd: Path,
    small_pairs: list[FramePair],  # noqa: F811
) -> None:
    scan = salvage.scan(stored_zstd)
    victim = scan.chunks[len(scan.chunks) // 2]
    data = bytearray(stored_zstd.read_bytes())
    data[victim.records_start + victim.records_length // 2] ^= 0x55
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    damage = salvage.scan(bad).damage
    assert [d.offset for d in damage] == [victim.offset]
    # zstd's own checks or the CRC of the records: either way the chunk is not used.
    assert damage[0].reason in ("chunk CRC mismatch", "chunk does not decompress (ZstdError)")
    with pytest.raises(RecordingError, match=r"recording damaged after pair \d+: \d+ of 16"):
        replay(bad)
    lost = {
        t
        for t, chunks in pair_chunks(stored_zstd).items()
        if (victim.offset, victim.records_start + victim.records_length) in chunks
    }
    assert 0 < len(lost) < PAIRS
    assert _check_salvage(
        tmp_path, bytes(data), set(pair_chunks(stored_zstd)) - lost, small_pairs
    ) == PAIRS - len(lost)


def test_a_cut_inside_a_large_zstd_chunk_gives_its_complete_blocks(
    tmp_path: Path,
    small_pairs: list[FramePair],  # noqa: F811
) -> None:
    # Every pair in one chunk of about 200 KiB: two zstd blocks (at most 128 KiB each).
    path = write_recording(tmp_path / "one.mcap", small_pairs, WriterOptions.preset("png"))
    scan = salvage.scan(path)
    (big,) = [c for c in scan.chunks if c.uncompressed_size > 150_000]
    cut = big.records_start + int(0.9 * big.records_length)
    # _check_salvage: every pair delivered is exact (images equal to those written).
    got = _check_salvage(tmp_path, path.read_bytes()[:cut], set(), small_pairs)
    # The first block's pairs (about 128 KiB of the 200), less the one it cuts through.
    assert 3 <= got < PAIRS


def test_a_zstd_leftover_is_finished_at_start(tmp_path: Path, stored_zstd: Path) -> None:
    rec = tmp_path / "rec"
    _leftover(rec, "seg.mcap", stored_zstd.read_bytes()[:-3000])  # the summary is gone
    out = RecordOutput(RecordOptions(path=rec))
    out.close()
    assert [r.path.name for r in out.recovered] == ["seg.mcap"]
    assert len(replay(rec / "seg.mcap")) == PAIRS
