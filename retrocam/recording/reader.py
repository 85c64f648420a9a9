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
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from rosbags.highlevel import AnyReader

from ..errors import RecordingError
from .messages import transform_of
from .recover import is_unfinished, recover
from .tf import TfGraph
from .writer import DESCRIPTION_TOPIC, FORMAT_NAME

log = logging.getLogger(__name__)

TF_TOPICS = ("/tf_static", "/tf")


class RecordingReader:
    """An open recording; use as a context manager."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._reader: Any = None
        self._recovered_dir: tempfile.TemporaryDirectory[str] | None = None

    def open(self) -> RecordingReader:
        """Open the recording.

        Raises:
            RecordingError: missing, unreadable or not a bag.
        """
        if not self.path.exists():
            msg = f"{self.path}: no such recording"
            raise RecordingError(msg)
        source = self.path
        if is_unfinished(self.path):
            source = self._recover()
        try:
            reader = AnyReader([source])
            reader.open()
        except Exception as exc:  # rosbags and its storages raise many types for bad files
            msg = f"{self.path}: not a readable recording ({_reason(exc)})"
            raise RecordingError(msg) from None
        self._reader = reader
        return self

    def _recover(self) -> Path:
        """Read an unfinished recording through a recovered copy in a temporary directory."""
        self._recovered_dir = tempfile.TemporaryDirectory(prefix="retrocam-recovered-")
        target = Path(self._recovered_dir.name) / "recovered.mcap"
        rec = recover(self.path, target)
        log.warning(
            "%s was not finished (its writer stopped abruptly); reading the %d complete "
            "messages (retrocam's record output finishes such files when it next starts)",
            self.path,
            rec.messages,
        )
        return target

    def close(self) -> None:
        """Close; idempotent."""
        if self._reader is not None:
            reader, self._reader = self._reader, None
            # Closing a half-broken file must not mask the original problem.
            with contextlib.suppress(Exception):
                reader.close()
        if self._recovered_dir is not None:
            self._recovered_dir.cleanup()
            self._recovered_dir = None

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
        return {name: info.msgtype for name, info in self.reader.topics.items()}

    def messages(
        self, topics: Sequence[str], start_ns: int | None = None
    ) -> Iterator[tuple[str, int, Any]]:
        """``(topic, log_time_ns, message)`` in log-time order for ``topics``.

        Raises:
            RecordingError: the file is damaged at some point; messages before it were delivered.
        """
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
        conns = [c for c in self.reader.connections if c.topic == topic]
        out: list[int] = []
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
                parent, child, T = transform_of(ts)
                graph.add(parent, child, T)
            if wanted is not None and graph.lookup(*wanted) is not None:
                break
        return graph


def _reason(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    return text.splitlines()[0][:300]
