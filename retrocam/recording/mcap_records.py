"""MCAP's record layout, read byte by byte: opcodes, field readers, records and chunks.

The low level of ``salvage.py``: it parses what is at a given offset and says
nothing about damage; ``BadRecordError`` means the bytes there are not a record.
The layout is the MCAP specification's (little-endian lengths, opcode and
length before every record, chunks holding records compressed as a whole).
"""

from __future__ import annotations

import mmap
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import RecordingError

MAGIC = b"\x89MCAP0\r\n"

OP_HEADER = 0x01
OP_FOOTER = 0x02
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_MESSAGE_INDEX = 0x07
OP_CHUNK_INDEX = 0x08
OP_STATISTICS = 0x0B
OP_DATA_END = 0x0F
KNOWN_OPS = frozenset({*range(0x01, 0x10)})

#: The largest chunk this reader accepts (a guard against lengths read from garbage).
MAX_CHUNK = 1 << 31


class BadRecordError(Exception):
    """A record that does not parse."""


@dataclass(frozen=True)
class SchemaInfo:
    """A schema record."""

    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class ChannelInfo:
    """A channel record."""

    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]


@dataclass(frozen=True)
class ChunkInfo:
    """A chunk that passed its checks: where its records are and how they are stored."""

    offset: int
    records_start: int
    records_length: int
    compression: str
    uncompressed_size: int
    #: The last log time of the messages it gives.
    end_ns: int = -1
    #: Cut off by the end of the file, or (without a CRC) records that stop parsing: only
    #: the complete records before the break count.
    truncated: bool = False
    #: Why it is ``truncated``.
    reason: str = ""
    #: The channel ids of the messages it gives (so a reader skips chunks it does not need).
    channels: frozenset[int] = frozenset()


def u16(b: Any, o: int) -> int:
    return int(struct.unpack_from("<H", b, o)[0])


def u32(b: Any, o: int) -> int:
    return int(struct.unpack_from("<I", b, o)[0])


def u64(b: Any, o: int) -> int:
    return int(struct.unpack_from("<Q", b, o)[0])


def string_field(b: Any, o: int, end: int) -> tuple[str, int]:
    if o + 4 > end:
        raise BadRecordError("string length past the record")
    n = u32(b, o)
    if o + 4 + n > end:
        raise BadRecordError("string past the record")
    try:
        return bytes(b[o + 4 : o + 4 + n]).decode(), o + 4 + n
    except UnicodeDecodeError:
        raise BadRecordError("string is not UTF-8") from None


def schema_record(b: Any, o: int, end: int) -> SchemaInfo:
    if o + 2 > end:
        raise BadRecordError("short schema")
    sid = u16(b, o)
    name, p = string_field(b, o + 2, end)
    enc, p = string_field(b, p, end)
    if p + 4 > end or p + 4 + u32(b, p) > end:
        raise BadRecordError("schema data past the record")
    return SchemaInfo(sid, name, enc, bytes(b[p + 4 : p + 4 + u32(b, p)]))


def channel_record(b: Any, o: int, end: int) -> ChannelInfo:
    if o + 4 > end:
        raise BadRecordError("short channel")
    cid, sid = u16(b, o), u16(b, o + 2)
    topic, p = string_field(b, o + 4, end)
    enc, p = string_field(b, p, end)
    if p + 4 > end:
        raise BadRecordError("channel metadata past the record")
    mend = p + 4 + u32(b, p)
    if mend > end:
        raise BadRecordError("channel metadata past the record")
    meta: dict[str, str] = {}
    p += 4
    while p < mend:
        k, p = string_field(b, p, mend)
        v, p = string_field(b, p, mend)
        meta[k] = v
    return ChannelInfo(cid, sid, topic, enc, meta)


def decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        return bytes(zstandard.ZstdDecompressor().decompress(data, max_output_size=size))
    if compression == "lz4":
        import lz4.frame  # type: ignore[import-untyped]

        return bytes(lz4.frame.decompress(data))
    raise BadRecordError(f"unsupported chunk compression {compression!r}")


def decompress_prefix(compression: str, data: bytes) -> bytes:
    """What a cut-off compressed chunk still gives: the records of its complete blocks.

    zstd and lz4 frames are made of blocks that decode one by one, so the part
    before a cut decodes to a prefix of the records (empty when the cut is in
    the first block, or the bytes are not a frame at all).
    """
    try:
        if compression == "zstd":
            import zstandard

            return bytes(zstandard.ZstdDecompressor().decompressobj().decompress(data))
        if compression == "lz4":
            import lz4.frame

            return bytes(lz4.frame.LZ4FrameDecompressor().decompress(data))
    except Exception:  # a damaged frame: nothing from it is trusted
        return b""
    return data


def chunk_header(b: Any, o: int, size: int) -> tuple[int, int, int, str, int, int]:
    """(record end, uncompressed size, crc, compression, records start, records length)."""
    if o + 9 > size:
        raise BadRecordError("cut off")
    length = u64(b, o + 1)
    p = o + 9
    if length < 40 or length > MAX_CHUNK:
        raise BadRecordError("implausible chunk length")
    if p + 32 > size:
        raise BadRecordError("cut off")
    usize, crc = u64(b, p + 16), u32(b, p + 24)
    clen = u32(b, p + 28)
    if clen > 16 or usize > MAX_CHUNK:
        raise BadRecordError("implausible chunk header")
    comp, q = string_field(b, p + 28, min(size, p + length))
    if q + 8 > size:
        raise BadRecordError("cut off")
    rlen = u64(b, q)
    if q + 8 + rlen != p + length:
        raise BadRecordError("chunk lengths disagree")
    if comp not in ("", "zstd", "lz4"):
        raise BadRecordError(f"unsupported chunk compression {comp!r}")
    return p + length, usize, crc, comp, q + 8, rlen


def iter_records(data: bytes, complete_only: bool = True) -> Iterator[tuple[int, int, int]]:
    """(opcode, content start, content end) of the records in ``data`` (a chunk's content).

    Stops at the first record that does not fit (a cut-off chunk).
    """
    p, n = 0, len(data)
    while p + 9 <= n:
        op = data[p]
        length = u64(data, p + 1)
        if p + 9 + length > n:
            if complete_only:
                return
            raise BadRecordError("record past the chunk")
        yield op, p + 9, p + 9 + length
        p += 9 + length


# -- scanning -----------------------------------------------------------------------------------


def open_bytes(path: Path) -> tuple[Any, int]:
    """The file's bytes (memory-mapped) and size; ``RecordingError`` when it cannot be read."""
    try:
        with path.open("rb") as fh:
            size = path.stat().st_size
            if size == 0:
                return b"", 0
            return mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ), size
    except OSError as exc:
        msg = f"{path}: cannot read the recording: {exc.strerror or exc}"
        raise RecordingError(msg) from None


def chunk_at(b: Any, o: int, size: int) -> tuple[ChunkInfo, int, bytes]:
    """The chunk at ``o`` if it passes its checks: (info, record end, records)."""
    end, usize, crc, comp, rstart, rlen = chunk_header(b, o, size)
    if end > size:
        # Cut off: the records before the cut are still there (a compressed chunk's in
        # its complete blocks).
        # A compressed chunk cut in its first block gives no records, and is still what a
        # writer stopped mid-chunk leaves: "cut off", not damage.
        data = decompress_prefix(comp, bytes(b[rstart:size]))[:usize]
        data = data[: records_end(data)]
        info = ChunkInfo(o, rstart, size - rstart, comp, usize, -1, True, "cut off inside a chunk")
        return info, size, data
    try:
        data = decompress(comp, bytes(b[rstart : rstart + rlen]), usize)
    except BadRecordError:
        raise
    except Exception as exc:
        raise BadRecordError(f"chunk does not decompress ({type(exc).__name__})") from None
    if len(data) != usize:
        raise BadRecordError("chunk size differs from its header")
    if crc and zlib.crc32(data) != crc:
        raise BadRecordError("chunk CRC mismatch")
    good = records_end(data)
    if good != len(data):
        # Only possible without a CRC (other writers, older retrocam): overwritten records.
        info = ChunkInfo(
            o, rstart, rlen, comp, usize, -1, True, "records inside a chunk do not parse"
        )
        return info, end, data[:good]
    return ChunkInfo(o, rstart, rlen, comp, usize), end, data


def records_end(data: bytes) -> int:
    """How far the records of a chunk's content parse (``len(data)`` when all do)."""
    p, n = 0, len(data)
    while p + 9 <= n:
        op = data[p]
        length = u64(data, p + 1)
        if op not in KNOWN_OPS or p + 9 + length > n or (op == OP_MESSAGE and length < 22):
            return p
        p += 9 + length
    return p


def resync(b: Any, start: int, size: int, before: int | None = None) -> int | None:
    """The offset of the next chunk after ``start`` that passes its checks, or None.

    With ``before``, only a chunk starting before that offset is looked for.
    """
    p = start
    stop = size if before is None else min(before, size)
    while True:
        p = b.find(b"\x06", p, stop)
        if p < 0:
            return None
        try:
            chunk_header(b, p, size)
        except (BadRecordError, struct.error):
            p += 1
            continue
        try:
            chunk_at(b, p, size)
        except (BadRecordError, struct.error):
            p += 1
            continue
        return p


def message_index_counts(b: Any, o: int, size: int, into: dict[int, int]) -> int:
    """Add the counts of the message-index records at ``o`` to ``into``; the offset after them."""
    while o + 9 <= size and b[o] == OP_MESSAGE_INDEX:
        length = u64(b, o + 1)
        if o + 9 + length > size or length < 6:
            break
        cid = u16(b, o + 9)
        nbytes = u32(b, o + 11)
        if nbytes % 16 or 6 + nbytes > length:
            break
        into[cid] = into.get(cid, 0) + nbytes // 16
        o += 9 + length
    return o


@dataclass(frozen=True)
class RawMessage:
    """One message as stored."""

    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: bytes


def message_record(data: Any, s: int, e: int) -> RawMessage:
    if e - s < 22:
        raise BadRecordError("short message")
    return RawMessage(
        u16(data, s),
        u32(data, s + 2),
        u64(data, s + 6),
        u64(data, s + 14),
        bytes(data[s + 22 : e]),
    )
