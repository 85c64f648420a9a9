"""Recovering a recording whose writer never finished (a crash, SIGKILL, power loss).

An MCAP file is complete only once its writer adds the summary and the footer
at close; rosbags will not open it before. Everything before the last chunk
that reached the disk is intact, though, and the ``mcap`` library reads a file
as a stream of records without the summary. ``recover`` copies every schema,
channel and message up to the first damaged or missing record into a new,
complete MCAP file. What is lost is the chunk that was being written.

The daemon's ``record`` output recovers what it finds left over when it
starts, and ``RecordingReader`` recovers on the fly (into a temporary file)
when asked to open an unfinished recording.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

from ..errors import RecordingError

log = logging.getLogger(__name__)

PARTIAL_SUFFIX = ".partial"


@dataclass(frozen=True)
class Recovered:
    """What ``recover`` saved."""

    path: Path
    messages: int
    channels: int
    complete: bool


def mcap_in(path: Path) -> Path | None:
    """The MCAP file of a recording: the file itself, or the one inside a rosbag2 directory."""
    if path.is_file():
        return path
    if path.is_dir():
        files = sorted(path.glob("*.mcap"))
        return files[0] if files else None
    return None


MAGIC = b"\x89MCAP0\r\n"


def is_unfinished(path: Path) -> bool:
    """True when ``path`` is (or holds) an MCAP file that starts right but lacks its footer."""
    f = mcap_in(path)
    if f is None:
        return False
    with f.open("rb") as fh:
        if fh.read(8) != MAGIC:
            return False
        if f.stat().st_size < 16:
            return True
        fh.seek(-8, 2)
        return fh.read(8) != MAGIC


def recover(source: Path, target: Path) -> Recovered:
    """Copy the readable part of the unfinished MCAP at ``source`` into a new file ``target``.

    Raises:
        RecordingError: nothing readable (not an MCAP file), or ``target`` cannot be written.
    """
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader
    from mcap.writer import CompressionType, Writer

    f = mcap_in(source)
    if f is None:
        msg = f"{source}: no MCAP file to recover"
        raise RecordingError(msg)
    schemas: dict[int, int] = {}
    channels: dict[int, int] = {}
    messages = 0
    complete = True
    try:
        with f.open("rb") as fh, target.open("wb") as out:
            writer = Writer(out, compression=CompressionType.ZSTD)
            writer.start(profile="ros2", library="retrocam recover")
            try:
                for record in StreamReader(fh, skip_magic=False).records:
                    if isinstance(record, Schema):
                        schemas[record.id] = writer.register_schema(
                            record.name, record.encoding, record.data
                        )
                    elif isinstance(record, Channel):
                        channels[record.id] = writer.register_channel(
                            record.topic,
                            record.message_encoding,
                            schemas.get(record.schema_id, 0),
                            record.metadata,
                        )
                    elif isinstance(record, Message) and record.channel_id in channels:
                        writer.add_message(
                            channels[record.channel_id],
                            record.log_time,
                            record.data,
                            record.publish_time,
                            record.sequence,
                        )
                        messages += 1
            except (McapError, EOFError, ValueError) as exc:
                complete = False
                log.debug("%s: stopped reading at a damaged record: %s", f, exc)
            writer.finish()
    except OSError as exc:
        msg = f"{target}: cannot write the recovered recording: {exc.strerror or exc}"
        raise RecordingError(msg) from None
    if not channels:
        target.unlink(missing_ok=True)
        msg = f"{source}: nothing readable to recover (not an MCAP recording?)"
        raise RecordingError(msg)
    return Recovered(target, messages, len(channels), complete)


def recover_leftovers(directory: Path) -> list[Recovered]:
    """Finish every ``NAME.mcap.partial`` recording left in ``directory`` as ``NAME.mcap``."""
    out = []
    for partial in sorted(directory.glob(f"*.mcap{PARTIAL_SUFFIX}")):
        final = partial.with_name(partial.name.removesuffix(PARTIAL_SUFFIX))
        if final.exists():
            continue
        try:
            rec = recover(partial, final)
        except RecordingError as exc:
            log.error("%s", exc)
            continue
        log.warning(
            "%s was not finished (the writer stopped abruptly); recovered %d messages into %s",
            partial,
            rec.messages,
            final,
        )
        _remove(partial)
        out.append(rec)
    return out


def _remove(path: Path) -> None:
    import shutil

    if path.is_dir():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)
