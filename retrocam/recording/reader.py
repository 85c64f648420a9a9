"""Read recordings of any origin through rosbags, with one clear error for a bad file.

``RecordingReader`` opens rosbag2 directories, bare ``.mcap`` / ``.db3``
files and ROS 1 ``.bag`` files. Whatever goes wrong inside rosbags or the
storage (a truncated file, a foreign format, a message that does not
deserialise) becomes a ``RecordingError`` naming the file.
"""

from __future__ import annotations

import contextlib
import json
import logging
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from rosbags.highlevel import AnyReader

from ..errors import RecordingError
from . import salvage
from .messages import transform_of
from .recover import mcap_in
from .tf import TfGraph
from .writer import DESCRIPTION_TOPIC, FORMAT_NAME

log = logging.getLogger(__name__)

TF_TOPICS = ("/tf_static", "/tf")


class RecordingReader:
    """An open recording; use as a context manager.

    An MCAP file (bare or in a rosbag2 directory) is first checked chunk by
    chunk (``salvage.scan``). A finished, intact one is read through rosbags;
    an unfinished or damaged one is read straight from the file, from the
    chunks that passed their checks, and ``damage`` says what was lost.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._reader: Any = None
        #: The check of the MCAP file; None for other storages.
        self.scan: salvage.Scan | None = None
        self._salvaging = False
        self._store: Any = None

    def open(self) -> RecordingReader:
        """Open the recording.

        Raises:
            RecordingError: missing, unreadable or not a bag.
        """
        try:
            exists = self.path.exists()
            mcap = mcap_in(self.path) if exists else None
            files = (
                sorted(self.path.glob("*.mcap")) if mcap is not None and self.path.is_dir() else []
            )
            if len(files) > 1:
                mcap = None  # a split bag: rosbags reads its files together
                if not (self.path / "metadata.yaml").exists():
                    # Not a bag: the record output's directory of segments, say.
                    msg = (
                        f"{self.path}: a directory of {len(files)} MCAP files without a "
                        f"rosbag2 metadata.yaml, not one recording; give one file, "
                        f"such as {files[0]}"
                    )
                    raise RecordingError(msg)
        except OSError as exc:
            msg = f"{self.path}: cannot read the recording: {exc.strerror or exc}"
            raise RecordingError(msg) from None
        if not exists:
            msg = f"{self.path}: no such recording"
            raise RecordingError(msg)
        if mcap is not None and _starts_like_mcap(mcap):
            self.scan = salvage.scan(mcap)
            if not self.scan.clean:
                self._open_salvage(self.scan)
                return self
        try:
            reader = AnyReader([self.path])
            reader.open()
        except Exception as exc:
            if self.scan is not None:
                # The checks passed but rosbags cannot read it: read it the careful way.
                log.warning("%s: rosbags cannot read it (%s)", self.path, _reason(exc))
                self._open_salvage(self.scan)
                return self
            self._raise_open(exc)
        self._reader = reader
        return self

    def _raise_open(self, exc: BaseException) -> None:
        if isinstance(exc, PermissionError):
            msg = f"{self.path}: cannot read the recording: {exc.strerror or exc}"
        else:  # rosbags and its storages raise many types for bad files
            msg = f"{self.path}: not a readable recording ({_reason(exc)})"
        raise RecordingError(msg) from None

    def _open_salvage(self, scan: salvage.Scan) -> None:
        if not scan.channels or not (scan.chunks or scan.loose):
            msg = f"{self.path}: nothing readable ({scan.summary()})"
            raise RecordingError(msg)
        if scan.damage:
            log.warning("%s: %s; reading the chunks that are intact", self.path, scan.summary())
        elif scan.summary_damaged:
            log.warning(
                "%s: its summary (index) is damaged; the data is whole and is read without it",
                self.path,
            )
        elif not scan.finished:
            log.warning(
                "%s was not finished (its writer stopped abruptly); reading it as it is "
                "(retrocam's record output finishes such files when it next starts)",
                self.path,
            )
        from .messages import typestore

        self._store = typestore()
        self._salvaging = True
        self._reader = scan

    @property
    def damaged(self) -> bool:
        """True when part of the file could not be read."""
        return self.scan is not None and bool(self.scan.damage)

    def lost_messages(self, topic: str) -> int:
        """Messages on ``topic`` in damaged chunks, as the message indexes after them count."""
        scan = self.scan
        if scan is None or not scan.damage:
            return 0
        ch = scan.channel_by_topic(topic)
        return 0 if ch is None else scan.lost_messages.get(ch.id, 0)

    def recorded_messages(self, topic: str) -> int | None:
        """The summary's count of messages on ``topic``, when the file has a usable summary."""
        scan = self.scan
        if scan is None or not scan.recorded_messages:
            return None
        ch = scan.channel_by_topic(topic)
        return None if ch is None else scan.recorded_messages.get(ch.id)

    def close(self) -> None:
        """Close; idempotent."""
        if self._reader is not None:
            reader, self._reader = self._reader, None
            if not self._salvaging:
                # Closing a half-broken file must not mask the original problem.
                with contextlib.suppress(Exception):
                    reader.close()
        self._salvaging = False

    def __enter__(self) -> RecordingReader:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def reader(self) -> Any:
        """The underlying rosbags ``AnyReader``."""
        if self._reader is None:
            msg = f"{self.path}: recording is not open"
            raise RecordingError(msg)
        return self._reader

    @property
    def topics(self) -> dict[str, str | None]:
        """Topic name to message type."""
        if self._salvaging:
            scan: salvage.Scan = self.reader
            out: dict[str, str | None] = {}
            for ch in scan.channels.values():
                schema = scan.schemas.get(ch.schema_id)
                out[ch.topic] = schema.name if schema else None
            return out
        return {name: info.msgtype for name, info in self.reader.topics.items()}

    def _salvaged(
        self, topics: Sequence[str], start_ns: int | None = None
    ) -> Iterator[tuple[str, int, str, bytes]]:
        scan: salvage.Scan = self.reader
        wanted = {ch.id: ch for ch in scan.channels.values() if ch.topic in set(topics)}
        types = self.topics
        try:
            for m in salvage.messages(scan, set(wanted)):
                if start_ns is not None and m.log_time < start_ns:
                    continue
                ch = wanted[m.channel_id]
                msgtype = types.get(ch.topic)
                if msgtype is None:
                    continue
                yield ch.topic, m.log_time, msgtype, m.data
        except (
            salvage.BadRecordError,
            ValueError,
            IndexError,
        ) as exc:  # struct.error is a ValueError
            msg = f"{self.path}: damaged recording ({_reason(exc)})"
            raise RecordingError(msg) from None

    def _deserialize(self, raw: bytes, msgtype: str) -> Any:
        if msgtype not in self._store.fielddefs:
            self._register(msgtype)
        return self._store.deserialize_cdr(raw, msgtype)

    def _register(self, msgtype: str) -> None:
        from rosbags.typesys import get_types_from_idl, get_types_from_msg

        scan: salvage.Scan = self.reader
        for schema in scan.schemas.values():
            if schema.name == msgtype:
                text = schema.data.decode(errors="replace")
                if schema.encoding == "ros2idl":
                    self._store.register(get_types_from_idl(text))
                else:
                    self._store.register(get_types_from_msg(text, msgtype))
                return

    def messages(
        self, topics: Sequence[str], start_ns: int | None = None
    ) -> Iterator[tuple[str, int, Any]]:
        """``(topic, log_time_ns, message)`` in log-time order for ``topics``.

        Raises:
            RecordingError: the file is damaged at some point; messages before it were delivered.
        """
        if self._salvaging:
            for topic, log_ns, msgtype, raw in self._salvaged(topics, start_ns):
                try:
                    msg = self._deserialize(raw, msgtype)
                except Exception as exc:
                    msg_ = (
                        f"{self.path}: a {msgtype} on {topic} does not deserialise ({_reason(exc)})"
                    )
                    raise RecordingError(msg_) from None
                yield topic, log_ns, msg
            return
        conns = [c for c in self.reader.connections if c.topic in set(topics)]
        if not conns:
            return
        try:
            for conn, log_ns, raw in self.reader.messages(connections=conns, start=start_ns):
                yield conn.topic, int(log_ns), self.reader.deserialize(raw, conn.msgtype)
        except RecordingError:
            raise
        except Exception as exc:
            msg = f"{self.path}: damaged recording ({_reason(exc)})"
            raise RecordingError(msg) from None

    def log_times(self, topic: str, limit: int) -> list[int]:
        """Log times of the first ``limit`` messages on ``topic`` (without deserialising)."""
        out: list[int] = []
        if self._salvaging:
            for _, log_ns, _, _ in self._salvaged([topic]):
                out.append(log_ns)
                if len(out) >= limit:
                    break
            return out
        conns = [c for c in self.reader.connections if c.topic == topic]
        if not conns:
            return out
        try:
            for _, log_ns, _ in self.reader.messages(connections=conns):
                out.append(int(log_ns))
                if len(out) >= limit:
                    break
        except Exception as exc:
            msg = f"{self.path}: damaged recording ({_reason(exc)})"
            raise RecordingError(msg) from None
        return out

    def first(self, topic: str) -> Any | None:
        """The first message on ``topic``, or None."""
        for _, _, msg in self.messages([topic]):
            return msg
        return None

    def description(self, camera: str | None = None) -> dict[str, Any] | None:
        """The retrocam description of ``camera`` (or the only camera), None for foreign bags."""
        if DESCRIPTION_TOPIC not in self.topics:
            return None
        found = []
        for _, _, msg in self.messages([DESCRIPTION_TOPIC]):
            try:
                desc = json.loads(msg.data)
            except (ValueError, AttributeError):
                continue
            if isinstance(desc, dict) and desc.get("format") == FORMAT_NAME:
                found.append(desc)
        for desc in found:
            if camera is None or desc.get("camera") == camera:
                return desc
        return None

    def tf_graph(self, wanted: tuple[str, str] | None = None) -> TfGraph:
        """Transforms on ``/tf_static`` and ``/tf``.

        With ``wanted = (target, source)`` reading stops as soon as those two
        frames are connected (``/tf`` of a long bag is large).
        """
        graph = TfGraph()
        topics = [t for t in TF_TOPICS if t in self.topics]
        for _, _, msg in self.messages(topics):
            for ts in msg.transforms:
                try:
                    parent, child, T = transform_of(ts)
                except ValueError as exc:  # a damaged or foreign transform: not a pose
                    log.warning("%s: a transform on /tf is left out: %s", self.path, exc)
                    continue
                graph.add(parent, child, T)
            if wanted is not None and graph.lookup(*wanted) is not None:
                break
        return graph


def _starts_like_mcap(path: Path) -> bool:
    """MCAP's magic at the start, or (a damaged start) at the end."""
    try:
        with path.open("rb") as fh:
            if fh.read(8) == salvage.MAGIC:
                return True
            if path.stat().st_size < 16:
                return False
            fh.seek(-8, 2)
            return fh.read(8) == salvage.MAGIC
    except OSError as exc:
        msg = f"{path}: cannot read the recording: {exc.strerror or exc}"
        raise RecordingError(msg) from None


def _reason(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    return text.splitlines()[0][:300]
