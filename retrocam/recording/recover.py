"""Recovering a recording whose writer never finished (a crash, SIGKILL, power loss).

An MCAP file is complete only once its writer adds the summary and the footer
at close; rosbags will not open it before. Everything before the last chunk
that reached the disk is intact, though. ``recover`` copies every schema,
channel and message of the chunks that pass their checks (``salvage``) into a
new, complete MCAP file. What is lost is the chunk that was being written, and
any chunk that is damaged.

The daemon's ``record`` output recovers what it finds left over when it
starts; a leftover with nothing readable is moved aside to
``NAME.mcap.damaged``. A leftover whose finished copy cannot be written (a
full disk, a read-only file system) is left as it is and tried again at the
next start: nothing is wrong with it, and it would never be finished once
moved aside. ``RecordingReader`` reads unfinished recordings
directly (no copy).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

from ..errors import RecordingError

log = logging.getLogger(__name__)

PARTIAL_SUFFIX = ".partial"
DAMAGED_SUFFIX = ".damaged"


class RecoveredWriteError(RecordingError):
    """The source is readable, but its finished copy could not be written (a full disk)."""


@dataclass(frozen=True)
class Recovered:
    """What ``recover`` saved."""

    path: Path
    messages: int
    channels: int
    #: The source was finished and intact (nothing was lost).
    complete: bool
    #: What the check of the source found, in words ("damaged at byte ...", "not finished").
    damage: str = ""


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
    """Copy the readable part of the unfinished or damaged MCAP at ``source`` into ``target``.

    ``salvage.scan`` finds the chunks that pass their checks; their messages
    are written into a new, finished MCAP file (with chunk CRCs), streamed
    chunk by chunk. ``target`` appears only once it is complete (it is written
    as ``target.recovering`` and renamed).

    Raises:
        RecordingError: nothing readable (not an MCAP file, or no channel survived), or
            ``target`` is a finished file already (it is never replaced).
        RecoveredWriteError: ``target`` cannot be written (the source is left untouched).
    """
    from mcap.writer import CompressionType, Writer

    from . import salvage

    f = mcap_in(source)
    if f is None:
        msg = f"{source}: no MCAP file to recover"
        raise RecordingError(msg)
    if target.exists() and not is_unfinished(target):
        # (An unfinished target is a recovery cut short, and is redone.)
        msg = f"{source}: not recovered into {target.name}, which exists already"
        raise RecordingError(msg)
    scan = salvage.scan(f)
    if not scan.channels or not (scan.chunks or scan.loose):
        msg = f"{source}: nothing readable to recover ({scan.summary()})"
        raise RecordingError(msg)
    temp = target.with_name(target.name + ".recovering")
    schemas: dict[int, int] = {}
    channels: dict[int, int] = {}
    messages = 0
    try:
        with temp.open("wb") as out:
            writer = Writer(out, compression=CompressionType.ZSTD)
            writer.start(profile="ros2", library="retrocam recover")
            for sid, schema in sorted(scan.schemas.items()):
                schemas[sid] = writer.register_schema(schema.name, schema.encoding, schema.data)
            for cid, ch in sorted(scan.channels.items()):
                channels[cid] = writer.register_channel(
                    ch.topic, ch.message_encoding, schemas.get(ch.schema_id, 0), ch.metadata
                )
            for m in salvage.messages(scan):
                if m.channel_id in channels:
                    writer.add_message(
                        channels[m.channel_id], m.log_time, m.data, m.publish_time, m.sequence
                    )
                    messages += 1
            writer.finish()
        temp.replace(target)
    except OSError as exc:
        temp.unlink(missing_ok=True)
        msg = f"{target}: cannot write the recovered recording: {exc.strerror or exc}"
        raise RecoveredWriteError(msg) from None
    return Recovered(target, messages, len(channels), scan.clean, scan.summary())


def recover_leftovers(directory: Path) -> list[Recovered]:
    """Finish every ``NAME.mcap.partial`` recording left in ``directory`` as ``NAME.mcap``.

    Never raises: a leftover that cannot be read is moved aside to
    ``NAME.mcap.damaged`` with the reason logged, so it is not tried again and
    nothing is deleted. One whose finished copy cannot be written stays, to be
    tried at the next start.
    """
    out: list[Recovered] = []
    try:
        partials = sorted(directory.glob(f"*.mcap{PARTIAL_SUFFIX}"))
    except OSError as exc:
        log.error("record: cannot look for unfinished segments in %s: %s", directory, exc)
        return out
    for partial in partials:
        final = partial.with_name(partial.name.removesuffix(PARTIAL_SUFFIX))
        if final.is_file() and _is_empty_dir(partial):
            # Stopped after the finished file was moved into place, before tidying up.
            _remove(partial)
            continue
        try:
            rec = recover(partial, final)
        except RecoveredWriteError as exc:
            log.error("%s; %s stays as it is, to be finished at the next start", exc, partial)
            continue
        except RecordingError as exc:
            _set_aside(partial, final, str(exc))
            continue
        except Exception as exc:  # a leftover must never stop the daemon from starting
            _set_aside(
                partial, final, f"{partial}: cannot be recovered ({type(exc).__name__}: {exc})"
            )
            continue
        log.warning(
            "%s was not finished (the writer stopped abruptly; %s); recovered %d messages into %s",
            partial,
            rec.damage,
            rec.messages,
            final,
        )
        _remove(partial)
        out.append(rec)
    return out


def _set_aside(partial: Path, final: Path, reason: str) -> None:
    """Move an unrecoverable leftover to ``NAME.mcap.damaged`` (``.damaged.2``, ... if taken)."""
    aside = final.with_name(final.name + DAMAGED_SUFFIX)
    n = 1
    while aside.exists():
        n += 1
        aside = final.with_name(f"{final.name}{DAMAGED_SUFFIX}.{n}")
    try:
        partial.rename(aside)
    except OSError as exc:
        log.error("%s; it could not be moved aside either (%s)", reason, exc.strerror or exc)
        return
    log.error("%s; moved it aside to %s", reason, aside)


def _is_empty_dir(path: Path) -> bool:
    try:
        return path.is_dir() and not any(path.iterdir())
    except OSError:
        return False


def _remove(path: Path) -> None:
    import shutil

    if path.is_dir():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)
