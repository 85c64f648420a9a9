"""What crosses the pipe between the daemon and a camera's process, and how it is pickled.

A camera process (``camera_process.py``) sends the daemon (``process_runner.py``):

- ``("result", PairResult)``: one pair's result, after the camera's stages;
- ``("status", CameraReport)``: the camera's status, every status period and
  whenever the camera's state changes;
- ``("reply", call_id, ok, value)``: the answer to a control call (``value``
  is the exception when ``ok`` is False);
- ``("end", exit_status, CameraReport)``: its last words, before it exits.

The daemon sends the camera process:

- ``("ack",)``: one result has been handed to the outputs (the process sends
  at most ``WINDOW`` results not yet acknowledged, so a daemon that falls
  behind holds its cameras back instead of piling results up in memory);
- ``("call", call_id, method, args, timeout_s)``: a control call
  (``get_emitter``, ``set_emitter``) to run on the camera's own daemon, which
  waits at most ``timeout_s`` for its camera's thread;
- ``("stop",)``: finish now, as a stop request does.

Messages are pickled by ``dumps``: the frames' metadata (a read-only mapping,
which ``pickle`` refuses) crosses as a dict and comes back read-only, and a
result's images (colour, IR, and the IR as searched) can be left behind (``images=False``) when no output of
the daemon shows or records them. They then arrive as read-only arrays of the
right shape and type with no pixels behind them (every element reads 0), so
the frames stay valid while a pair costs about 10 kB instead of 1-3 MB.
"""

from __future__ import annotations

import copyreg
import io
import pickle
import threading
from dataclasses import dataclass
from multiprocessing.connection import Connection
from types import MappingProxyType
from typing import Any

import numpy as np

from .statistics import CameraStatistics

#: Results a camera process sends ahead of the daemon's acknowledgements.
WINDOW = 4


@dataclass(frozen=True)
class CameraReport:
    """A camera process's account of its camera, as the daemon shows it.

    Attributes:
        status: the camera's entry of the process's own ``Daemon.status()``.
        statistics: the camera's statistics record (``statistics.py``).
        state: the camera runner's state (``camera_runner.py``).
        attempted: the camera's first open has succeeded, failed or is being retried.
    """

    status: dict[str, Any]
    statistics: CameraStatistics
    state: str
    attempted: bool


def _mapping(items: dict[str, Any]) -> MappingProxyType[str, Any]:
    return MappingProxyType(items)


def _no_pixels(shape: tuple[int, ...], dtype: str) -> np.ndarray[Any, Any]:
    """A read-only array of ``shape`` whose elements are all 0, with no memory of its own."""
    return np.broadcast_to(np.zeros((), np.dtype(dtype)), shape)


_DISPATCH: dict[Any, Any] = {
    **copyreg.dispatch_table,
    MappingProxyType: lambda m: (_mapping, (dict(m),)),
}


class _Pickler(pickle.Pickler):
    def __init__(self, file: io.BytesIO, blank: frozenset[int]) -> None:
        super().__init__(file, protocol=pickle.HIGHEST_PROTOCOL)
        self.dispatch_table = _DISPATCH
        self._blank = blank

    def reducer_override(self, obj: Any) -> Any:
        if type(obj) is np.ndarray and id(obj) in self._blank:
            return _no_pixels, (obj.shape, obj.dtype.str)
        return NotImplemented


def dumps(message: tuple[Any, ...], images: bool = True) -> bytes:
    """``message`` pickled; a ``("result", r)`` without ``r``'s images unless ``images``."""
    blank: frozenset[int] = frozenset()
    if not images and message[0] == "result":
        result = message[1]
        pair = result.pair
        blank = frozenset((id(pair.color.image), id(pair.ir.image), id(result.ir_seen)))
    buf = io.BytesIO()
    _Pickler(buf, blank).dump(message)
    return buf.getvalue()


def loads(data: bytes) -> tuple[Any, ...]:
    """A message ``dumps`` made."""
    message = pickle.loads(data)
    if not isinstance(message, tuple) or not message or not isinstance(message[0], str):
        msg = f"not a camera process message: {type(message).__name__}"
        raise ValueError(msg)
    return message


class Link:
    """One end of the pipe: sends from any thread (one at a time), receives on one.

    ``send`` returns False, and never raises, once the other end is gone: a
    process that died is found by its reader, not by every sender.
    """

    def __init__(self, conn: Connection) -> None:
        self.conn = conn
        self._lock = threading.Lock()
        self.broken = False

    def send(self, message: tuple[Any, ...], images: bool = True) -> bool:
        """Send ``message`` (see ``dumps``); False when the pipe is closed or broken."""
        data = dumps(message, images)
        with self._lock:
            if self.broken:
                return False
            try:
                self.conn.send_bytes(data)
            except (OSError, ValueError):
                self.broken = True
                return False
        return True

    def receive(self, timeout: float) -> tuple[Any, ...] | None:
        """The next message, or None when none came within ``timeout`` seconds.

        Raises:
            EOFError: the other end closed the pipe (or its process died).
        """
        if not self.conn.poll(timeout):
            return None
        try:
            return loads(self.conn.recv_bytes())
        except OSError as exc:
            raise EOFError(str(exc)) from exc

    def close(self) -> None:
        """Close this end; later sends return False."""
        with self._lock:
            self.broken = True
            self.conn.close()
