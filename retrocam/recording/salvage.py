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
from .mcap_records import (
    KNOWN_OPS,
    MAGIC,
    OP_CHANNEL,
    OP_CHUNK,
    OP_CHUNK_INDEX,
    OP_DATA_END,
    OP_FOOTER,
    OP_MESSAGE,
    OP_SCHEMA,
    OP_STATISTICS,
    BadRecordError,
    ChannelInfo,
    ChunkInfo,
    RawMessage,
    SchemaInfo,
    channel_record,
    chunk_at,
    chunk_header,
    iter_records,
    message_index_counts,
    message_record,
    open_bytes,
    resync,
    schema_record,
    u16,
    u32,
    u64,
)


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


def _add_definitions(scan: Scan, data: Any, start: int, end: int, op: int) -> None:
    if op == OP_SCHEMA:
        s = schema_record(data, start, end)
        scan.schemas.setdefault(s.id, s)
    elif op == OP_CHANNEL:
        c = channel_record(data, start, end)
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
            nxt = resync(b, 0, size) if ends_right else None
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
                    raise BadRecordError("record cut off")
                op = b[o]
                length = u64(b, o + 1)
                if op not in KNOWN_OPS:
                    raise BadRecordError(f"unknown record type 0x{op:02x}")
                if op == OP_CHUNK:
                    try:
                        info, end, data = chunk_at(b, o, size)
                    except BadRecordError as exc:
                        # The message indexes after a damaged chunk say what it held.
                        try:
                            cend = chunk_header(b, o, size)[0]
                        except (BadRecordError, struct.error):
                            raise exc from None
                        if cend <= size:
                            message_index_counts(b, cend, size, result.lost_messages)
                        raise
                    kept: list[tuple[int, int]] = []  # (channel id, log time)
                    for rop, s, e in iter_records(data):
                        if rop in (OP_SCHEMA, OP_CHANNEL):
                            _add_definitions(result, data, s, e, rop)
                        elif rop == OP_MESSAGE and e - s >= 22:
                            kept.append((u16(data, s), u64(data, s + 6)))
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
                            message_index_counts(b, end, size, indexed)
                        for cid, n in indexed.items():
                            lost = max(0, n - counts.get(cid, 0))
                            result.lost_messages[cid] = result.lost_messages.get(cid, 0) + lost
                    o = end
                    continue
                if o + 9 + length > size:
                    raise BadRecordError("record cut off")
                s, e = o + 9, o + 9 + length
                # An overwritten length must not carry the scan over good chunks: a record
                # that is not a chunk holds none, so a chunk that passes its checks inside it
                # means the length is wrong.
                if resync(b, s, size, before=e) is not None:
                    raise BadRecordError(f"record type 0x{op:02x} has a damaged length")
                if op in (OP_SCHEMA, OP_CHANNEL):
                    _add_definitions(result, b, s, e, op)
                elif op == OP_MESSAGE:
                    result.loose.append((s, length))
                    if length >= 2:
                        cid = u16(b, s)
                        result.seen_messages[cid] = result.seen_messages.get(cid, 0) + 1
                elif op == OP_DATA_END:
                    # The data section is whole up to here: with a summary, the file is finished.
                    result.finished = result.recorded_messages is not None
                    break
                o = e
            except (BadRecordError, struct.error) as exc:
                reason = str(exc) if isinstance(exc, BadRecordError) else "record does not parse"
                nxt = resync(b, o + 1, size)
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
    if b[footer] != OP_FOOTER or u64(b, footer + 1) != 20:
        result.summary_damaged = True
        return
    start = u64(b, footer + 9)
    crc = u32(b, footer + 25)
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
            op, length = b[o], u64(b, o + 1)
            s, e = o + 9, o + 9 + length
            if e > footer:
                raise BadRecordError("summary record past the footer")
            if op in (OP_SCHEMA, OP_CHANNEL):
                _add_definitions(defs, b, s, e, op)
            elif op == OP_CHUNK_INDEX:
                chunks.append(u64(b, s + 16))
            elif op == OP_STATISTICS:
                p = s + 8 + 2 + 4 * 4 + 16
                n = u32(b, p)
                if p + 4 + n > e:
                    raise BadRecordError("statistics past the record")
                stats = {}
                for q in range(p + 4, p + 4 + n, 10):
                    stats[u16(b, q)] = u64(b, q + 2)
            o = e
    except (BadRecordError, struct.error):
        result.summary_checked = False
        result.summary_damaged = True
        return
    result.summary_schemas = defs.schemas
    result.summary_channels = defs.channels
    result.indexed_chunks = chunks
    result.recorded_messages = stats if stats is not None else {}


# -- reading ------------------------------------------------------------------------------------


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
                m = message_record(b, s, s + n)
                if channel_ids is None or m.channel_id in channel_ids:
                    yield m
                continue
            if channel_ids is not None and not (item.channels & channel_ids):
                continue
            try:
                _, _, data = chunk_at(b, item.offset, size)
            except (BadRecordError, struct.error):
                continue  # changed under us; the scan counted it good, so nothing to add
            found = []
            for op, s, e in iter_records(data):
                if op == OP_MESSAGE:
                    try:
                        found.append(message_record(data, s, e))
                    except BadRecordError:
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
