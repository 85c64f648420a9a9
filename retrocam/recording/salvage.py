"""Read what survives of a damaged or unfinished MCAP file, straight from the file.

``scan`` walks an MCAP file record by record without trusting its summary:
every chunk's CRC is checked (when the writer stored one), and where the
record framing breaks (a truncation, overwritten bytes) the scan searches on
for the next chunk whose header fits and whose CRC matches. A chunk cut off by
a truncation still gives the complete records before the cut. What the scan
cannot read is listed as a damaged region with its reason, and the messages
the damaged chunks held are counted where the file still says how many (the
message indexes after each chunk, the summary's statistics).

``Salvage`` then reads the messages of the good chunks in file order, with no
copy of the file. ``RecordingReader`` uses it for every MCAP file that is
unfinished or damaged; ``recover`` uses it to write a finished copy.
"""

from __future__ import annotations

import mmap
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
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


class _BadRecordError(Exception):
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


@dataclass(frozen=True)
class Damage:
    """A part of the file that could not be read."""

    offset: int
    end: int
    reason: str
    #: The last log time of the messages read before this place (-1: none).
    after_ns: int = -1


@dataclass
class Scan:
    """What ``scan`` found in one MCAP file."""

    path: Path
    size: int
    schemas: dict[int, SchemaInfo] = field(default_factory=dict)
    channels: dict[int, ChannelInfo] = field(default_factory=dict)
    chunks: list[ChunkInfo] = field(default_factory=list)
    #: Messages outside chunks: (offset of the record, its length).
    loose: list[tuple[int, int]] = field(default_factory=list)
    damage: list[Damage] = field(default_factory=list)
    #: Per channel id, messages in damaged chunks (from the message indexes after them).
    lost_messages: dict[int, int] = field(default_factory=dict)
    #: Per channel id, messages the summary's statistics count (None: no usable summary).
    recorded_messages: dict[int, int] | None = None
    #: Per channel id, messages found in the good chunks.
    seen_messages: dict[int, int] = field(default_factory=dict)
    #: Chunk offsets the summary's chunk index lists.
    indexed_chunks: list[int] = field(default_factory=list)
    #: The summary fails its CRC or does not parse (the data section may still be whole).
    summary_damaged: bool = False
    #: Definitions in the summary (used where the data section's are lost).
    summary_schemas: dict[int, SchemaInfo] = field(default_factory=dict)
    summary_channels: dict[int, ChannelInfo] = field(default_factory=dict)
    #: The summary's CRC was stored and matched.
    summary_checked: bool = False
    finished: bool = False

    @property
    def clean(self) -> bool:
        """Finished, nothing damaged, and a summary that agrees: any reader can read it as it is."""
        if not self.finished or self.damage or any(c.truncated for c in self.chunks):
            return False
        if self.summary_checked:
            return True
        # No summary CRC (other writers, older retrocam): the summary must agree with the data.
        return self.indexed_chunks == [c.offset for c in self.chunks] and all(
            self.seen_messages.get(cid, 0) == n for cid, n in (self.recorded_messages or {}).items()
        )

    def channel_by_topic(self, topic: str) -> ChannelInfo | None:
        """The channel of ``topic``, or None."""
        for ch in self.channels.values():
            if ch.topic == topic:
                return ch
        return None

    @property
    def only_cut_off(self) -> bool:
        """The only damage is the end missing (what a writer stopped abruptly leaves)."""
        return (
            len(self.damage) == 1
            and self.damage[0].end == self.size
            and (self.damage[0].reason in ("cut off inside a chunk", "record cut off"))
        )

    def summary(self) -> str:
        """One line on the damage, for logs and errors."""
        if not self.damage:
            return "not finished" if not self.finished else "intact"
        first = self.damage[0]
        more = f" and {len(self.damage) - 1} more place(s)" if len(self.damage) > 1 else ""
        return f"damaged at byte {first.offset} ({first.reason}){more}"


# -- parsing helpers ----------------------------------------------------------------------------


def _u16(b: Any, o: int) -> int:
    return int(struct.unpack_from("<H", b, o)[0])


def _u32(b: Any, o: int) -> int:
    return int(struct.unpack_from("<I", b, o)[0])


def _u64(b: Any, o: int) -> int:
    return int(struct.unpack_from("<Q", b, o)[0])


def _str(b: Any, o: int, end: int) -> tuple[str, int]:
    if o + 4 > end:
        raise _BadRecordError("string length past the record")
    n = _u32(b, o)
    if o + 4 + n > end:
        raise _BadRecordError("string past the record")
    try:
        return bytes(b[o + 4 : o + 4 + n]).decode(), o + 4 + n
    except UnicodeDecodeError:
        raise _BadRecordError("string is not UTF-8") from None


def _schema(b: Any, o: int, end: int) -> SchemaInfo:
    if o + 2 > end:
        raise _BadRecordError("short schema")
    sid = _u16(b, o)
    name, p = _str(b, o + 2, end)
    enc, p = _str(b, p, end)
    if p + 4 > end or p + 4 + _u32(b, p) > end:
        raise _BadRecordError("schema data past the record")
    return SchemaInfo(sid, name, enc, bytes(b[p + 4 : p + 4 + _u32(b, p)]))


def _channel(b: Any, o: int, end: int) -> ChannelInfo:
    if o + 4 > end:
        raise _BadRecordError("short channel")
    cid, sid = _u16(b, o), _u16(b, o + 2)
    topic, p = _str(b, o + 4, end)
    enc, p = _str(b, p, end)
    if p + 4 > end:
        raise _BadRecordError("channel metadata past the record")
    mend = p + 4 + _u32(b, p)
    if mend > end:
        raise _BadRecordError("channel metadata past the record")
    meta: dict[str, str] = {}
    p += 4
    while p < mend:
        k, p = _str(b, p, mend)
        v, p = _str(b, p, mend)
        meta[k] = v
    return ChannelInfo(cid, sid, topic, enc, meta)


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        return bytes(zstandard.ZstdDecompressor().decompress(data, max_output_size=size))
    if compression == "lz4":
        import lz4.frame  # type: ignore[import-untyped]

        return bytes(lz4.frame.decompress(data))
    raise _BadRecordError(f"unsupported chunk compression {compression!r}")


def _chunk_header(b: Any, o: int, size: int) -> tuple[int, int, int, str, int, int]:
    """(record end, uncompressed size, crc, compression, records start, records length)."""
    if o + 9 > size:
        raise _BadRecordError("cut off")
    length = _u64(b, o + 1)
    p = o + 9
    if length < 40 or length > MAX_CHUNK:
        raise _BadRecordError("implausible chunk length")
    if p + 32 > size:
        raise _BadRecordError("cut off")
    usize, crc = _u64(b, p + 16), _u32(b, p + 24)
    clen = _u32(b, p + 28)
    if clen > 16 or usize > MAX_CHUNK:
        raise _BadRecordError("implausible chunk header")
    comp, q = _str(b, p + 28, min(size, p + length))
    if q + 8 > size:
        raise _BadRecordError("cut off")
    rlen = _u64(b, q)
    if q + 8 + rlen != p + length:
        raise _BadRecordError("chunk lengths disagree")
    if comp not in ("", "zstd", "lz4"):
        raise _BadRecordError(f"unsupported chunk compression {comp!r}")
    return p + length, usize, crc, comp, q + 8, rlen


def iter_records(data: bytes, complete_only: bool = True) -> Iterator[tuple[int, int, int]]:
    """(opcode, content start, content end) of the records in ``data`` (a chunk's content).

    Stops at the first record that does not fit (a cut-off chunk).
    """
    p, n = 0, len(data)
    while p + 9 <= n:
        op = data[p]
        length = _u64(data, p + 1)
        if p + 9 + length > n:
            if complete_only:
                return
            raise _BadRecordError("record past the chunk")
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


def _chunk_at(b: Any, o: int, size: int) -> tuple[ChunkInfo, int, bytes]:
    """The chunk at ``o`` if it passes its checks: (info, record end, records)."""
    end, usize, crc, comp, rstart, rlen = _chunk_header(b, o, size)
    if end > size:
        # Cut off: an uncompressed chunk still holds the records before the cut.
        if comp != "":
            raise _BadRecordError("compressed chunk cut off")
        data = bytes(b[rstart:size])
        data = data[: _records_end(data)]
        info = ChunkInfo(o, rstart, size - rstart, comp, usize, -1, True, "cut off inside a chunk")
        return info, size, data
    try:
        data = _decompress(comp, bytes(b[rstart : rstart + rlen]), usize)
    except _BadRecordError:
        raise
    except Exception as exc:
        raise _BadRecordError(f"chunk does not decompress ({type(exc).__name__})") from None
    if len(data) != usize:
        raise _BadRecordError("chunk size differs from its header")
    if crc and zlib.crc32(data) != crc:
        raise _BadRecordError("chunk CRC mismatch")
    good = _records_end(data)
    if good != len(data):
        # Only possible without a CRC (other writers, older retrocam): overwritten records.
        info = ChunkInfo(
            o, rstart, rlen, comp, usize, -1, True, "records inside a chunk do not parse"
        )
        return info, end, data[:good]
    return ChunkInfo(o, rstart, rlen, comp, usize), end, data


def _records_end(data: bytes) -> int:
    """How far the records of a chunk's content parse (``len(data)`` when all do)."""
    p, n = 0, len(data)
    while p + 9 <= n:
        op = data[p]
        length = _u64(data, p + 1)
        if op not in KNOWN_OPS or p + 9 + length > n or (op == OP_MESSAGE and length < 22):
            return p
        p += 9 + length
    return p


def _resync(b: Any, start: int, size: int) -> int | None:
    """The offset of the next chunk after ``start`` that passes its checks, or None."""
    p = start
    while True:
        p = b.find(b"\x06", p, size)
        if p < 0:
            return None
        try:
            _chunk_header(b, p, size)
        except (_BadRecordError, struct.error):
            p += 1
            continue
        try:
            _chunk_at(b, p, size)
        except (_BadRecordError, struct.error):
            p += 1
            continue
        return p


def _message_index_counts(b: Any, o: int, size: int, into: dict[int, int]) -> int:
    """Add the counts of the message-index records at ``o`` to ``into``; the offset after them."""
    while o + 9 <= size and b[o] == OP_MESSAGE_INDEX:
        length = _u64(b, o + 1)
        if o + 9 + length > size or length < 6:
            break
        cid = _u16(b, o + 9)
        nbytes = _u32(b, o + 11)
        if nbytes % 16 or 6 + nbytes > length:
            break
        into[cid] = into.get(cid, 0) + nbytes // 16
        o += 9 + length
    return o


def _add_definitions(scan: Scan, data: Any, start: int, end: int, op: int) -> None:
    if op == OP_SCHEMA:
        s = _schema(data, start, end)
        scan.schemas.setdefault(s.id, s)
    elif op == OP_CHANNEL:
        c = _channel(data, start, end)
        scan.channels.setdefault(c.id, c)


def scan(path: Path) -> Scan:
    """Check every record of the MCAP file at ``path``; see the module docstring.

    Raises:
        RecordingError: the file cannot be read, or does not start like an MCAP file.
    """
    b, size = open_bytes(path)
    result = Scan(path, size)
    try:
        o = 8
        if size < 8 or bytes(b[:8]) != MAGIC:
            ends_right = size >= 16 and bytes(b[size - 8 :]) == MAGIC
            nxt = _resync(b, 0, size) if ends_right else None
            if nxt is None:
                msg = f"{path}: not an MCAP file"
                raise RecordingError(msg)
            # The start is overwritten but the file ends like MCAP: read on from the next chunk.
            result.damage.append(Damage(0, nxt, "the file's start is overwritten"))
            o = nxt
        _read_summary(result, b, size)
        while o < size:
            try:
                if o + 9 > size:
                    raise _BadRecordError("record cut off")
                op = b[o]
                length = _u64(b, o + 1)
                if op not in KNOWN_OPS:
                    raise _BadRecordError(f"unknown record type 0x{op:02x}")
                if op == OP_CHUNK:
                    try:
                        info, end, data = _chunk_at(b, o, size)
                    except _BadRecordError as exc:
                        # The message indexes after a damaged chunk say what it held.
                        try:
                            cend = _chunk_header(b, o, size)[0]
                        except (_BadRecordError, struct.error):
                            raise exc from None
                        if cend <= size:
                            _message_index_counts(b, cend, size, result.lost_messages)
                        raise
                    kept: list[tuple[int, int]] = []  # (channel id, log time)
                    for rop, s, e in iter_records(data):
                        if rop in (OP_SCHEMA, OP_CHANNEL):
                            _add_definitions(result, data, s, e, rop)
                        elif rop == OP_MESSAGE and e - s >= 22:
                            kept.append((_u16(data, s), _u64(data, s + 6)))
                    if info.truncated and kept:
                        # Its last log time may be a pair cut short: ``messages`` leaves it out.
                        last = max(t for _, t in kept)
                        kept = [(c, t) for c, t in kept if t != last]
                    counts: dict[int, int] = {}
                    for cid, _ in kept:
                        counts[cid] = counts.get(cid, 0) + 1
                    for cid, n in counts.items():
                        result.seen_messages[cid] = result.seen_messages.get(cid, 0) + n
                    info = replace(
                        info,
                        end_ns=max((t for _, t in kept), default=-1),
                        channels=frozenset(counts),
                    )
                    result.chunks.append(info)
                    if info.truncated:
                        result.damage.append(
                            Damage(info.offset, end, info.reason, _last_ns(result))
                        )
                        # The message indexes after it count what it held: less what was kept.
                        indexed: dict[int, int] = {}
                        if end < size:
                            _message_index_counts(b, end, size, indexed)
                        for cid, n in indexed.items():
                            lost = max(0, n - counts.get(cid, 0))
                            result.lost_messages[cid] = result.lost_messages.get(cid, 0) + lost
                    o = end
                    continue
                if o + 9 + length > size:
                    raise _BadRecordError("record cut off")
                s, e = o + 9, o + 9 + length
                if op in (OP_SCHEMA, OP_CHANNEL):
                    _add_definitions(result, b, s, e, op)
                elif op == OP_MESSAGE:
                    result.loose.append((s, length))
                    if length >= 2:
                        cid = _u16(b, s)
                        result.seen_messages[cid] = result.seen_messages.get(cid, 0) + 1
                elif op == OP_DATA_END:
                    # The data section is whole up to here: with a summary, the file is finished.
                    result.finished = result.recorded_messages is not None
                    break
                o = e
            except (_BadRecordError, struct.error) as exc:
                reason = str(exc) if isinstance(exc, _BadRecordError) else "record does not parse"
                nxt = _resync(b, o + 1, size)
                result.damage.append(
                    Damage(o, size if nxt is None else nxt, reason, _last_ns(result))
                )
                if nxt is None:
                    break
                o = nxt
        # Definitions found in the data section come first.
        for sid, schema in result.summary_schemas.items():
            result.schemas.setdefault(sid, schema)
        for cid, ch in result.summary_channels.items():
            result.channels.setdefault(cid, ch)
        return result
    finally:
        if isinstance(b, mmap.mmap):
            b.close()


def _last_ns(result: Scan) -> int:
    return max((c.end_ns for c in result.chunks), default=-1)


def _read_summary(result: Scan, b: Any, size: int) -> None:
    """Schemas, channels, chunk index and statistics from the summary, when it can be trusted.

    A stored summary CRC must match; a summary that fails it, or does not
    parse, is left out (``summary_damaged``) and the data section is read
    without it.
    """
    if size < 8 + 29 + 8 or bytes(b[size - 8 :]) != MAGIC:
        return
    footer = size - 8 - 29
    if b[footer] != OP_FOOTER or _u64(b, footer + 1) != 20:
        result.summary_damaged = True
        return
    start = _u64(b, footer + 9)
    crc = _u32(b, footer + 25)
    if start == 0:
        return  # a file without a summary
    if not 8 <= start < footer:
        result.summary_damaged = True
        return
    if crc:
        if zlib.crc32(bytes(b[start : footer + 25])) != crc:
            result.summary_damaged = True
            return
        result.summary_checked = True
    defs = Scan(result.path, size)
    stats: dict[int, int] | None = None
    chunks: list[int] = []
    o = start
    try:
        while o < footer:
            op, length = b[o], _u64(b, o + 1)
            s, e = o + 9, o + 9 + length
            if e > footer:
                raise _BadRecordError("summary record past the footer")
            if op in (OP_SCHEMA, OP_CHANNEL):
                _add_definitions(defs, b, s, e, op)
            elif op == OP_CHUNK_INDEX:
                chunks.append(_u64(b, s + 16))
            elif op == OP_STATISTICS:
                p = s + 8 + 2 + 4 * 4 + 16
                n = _u32(b, p)
                if p + 4 + n > e:
                    raise _BadRecordError("statistics past the record")
                stats = {}
                for q in range(p + 4, p + 4 + n, 10):
                    stats[_u16(b, q)] = _u64(b, q + 2)
            o = e
    except (_BadRecordError, struct.error):
        result.summary_checked = False
        result.summary_damaged = True
        return
    result.summary_schemas = defs.schemas
    result.summary_channels = defs.channels
    result.indexed_chunks = chunks
    result.recorded_messages = stats if stats is not None else {}


# -- reading ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RawMessage:
    """One message as stored."""

    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: bytes


def _message(data: Any, s: int, e: int) -> RawMessage:
    if e - s < 22:
        raise _BadRecordError("short message")
    return RawMessage(
        _u16(data, s),
        _u32(data, s + 2),
        _u64(data, s + 6),
        _u64(data, s + 14),
        bytes(data[s + 22 : e]),
    )


def messages(result: Scan, channel_ids: set[int] | None = None) -> Iterator[RawMessage]:
    """The messages of the good chunks (and loose messages), chunk by chunk in file order.

    A chunk cut off by a truncation gives its complete records, less those of its
    last log time (that pair may miss messages).
    """
    b, size = open_bytes(result.path)
    try:
        items: list[tuple[int, ChunkInfo | tuple[int, int]]] = [
            (c.offset, c) for c in result.chunks
        ]
        items += [(s, (s, n)) for s, n in result.loose]
        for _, item in sorted(items, key=lambda x: x[0]):
            if isinstance(item, tuple):
                s, n = item
                m = _message(b, s, s + n)
                if channel_ids is None or m.channel_id in channel_ids:
                    yield m
                continue
            if channel_ids is not None and not (item.channels & channel_ids):
                continue
            try:
                _, _, data = _chunk_at(b, item.offset, size)
            except (_BadRecordError, struct.error):
                continue  # changed under us; the scan counted it good, so nothing to add
            found = []
            for op, s, e in iter_records(data):
                if op == OP_MESSAGE:
                    try:
                        found.append(_message(data, s, e))
                    except _BadRecordError:
                        break
            if item.truncated and found:
                last = max(m.log_time for m in found)
                found = [m for m in found if m.log_time != last]
            found.sort(key=lambda m: m.log_time)
            for m in found:
                if channel_ids is None or m.channel_id in channel_ids:
                    yield m
    finally:
        if isinstance(b, mmap.mmap):
            b.close()
