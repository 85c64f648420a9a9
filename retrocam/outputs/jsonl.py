"""JSON-lines outputs: the output contract, one line per frame pair, to stdout or a file.

When a camera has a ``mount``, robot-frame results are written too, as lines
of their own (``contract.robot_to_dict``: they have ``frame`` and no
``camera``), interleaved with the pair lines in the order they were produced.
Without a mount no robot lines are written, so the output is what it was.
"""

from __future__ import annotations

import contextlib
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

from ..contract import dumps, result_json, robot_to_dict
from ..errors import RecordingError
from ..result import PairResult
from ..robot.frames import FrameTree
from ..robot.result import RobotResult
from ..schema import check, positive
from .base import Output


@dataclass(frozen=True)
class StdoutOptions:
    """Options of the ``stdout`` output."""

    flush_every: int = field(default=1, metadata={**check(positive), "doc": "lines per flush"})


@dataclass(frozen=True)
class JsonlFileOptions:
    """Options of the ``jsonl`` output."""

    path: Path = field(metadata={"doc": "the file"})
    append: bool = field(default=False, metadata={"doc": "append instead of replacing the file"})
    flush_every: int = field(default=1, metadata={**check(positive), "doc": "lines per flush"})


class _JsonLines(Output):
    takes_robot = True
    takes_color = False

    def __init__(self, stream: TextIO | None, flush_every: int, name: str) -> None:
        self.name = name
        self._robot_lines = False
        self._stream: TextIO | None = stream
        self._flush_every = flush_every
        self._pending = 0
        self.lines = 0

    def write(self, result: PairResult) -> None:
        if self._stream is not None:
            self._write_line(result_json(result))

    def _write_line(self, line: str) -> None:
        """One JSON line (pair or robot); flushed every ``flush_every`` lines."""
        assert self._stream is not None
        try:
            self._stream.write(line + "\n")
            self.lines += 1
            self._pending += 1
            if self._pending >= self._flush_every:
                self.flush()
        except BrokenPipeError:
            # The reader went away (`retrocam run | head`): stop writing, do not crash.
            self._stream = None
        except OSError as exc:
            msg = f"{self.name}: cannot write: {exc.strerror or exc}"
            raise RecordingError(msg) from None

    def attach_frames(self, frames: FrameTree) -> None:
        self._robot_lines = frames.output_frame is not None

    def robot_wanted(self) -> bool:
        return self._robot_lines

    def write_robot(self, result: RobotResult) -> None:
        if self._robot_lines and self._stream is not None:
            self._write_line(dumps(robot_to_dict(result)))

    def flush(self) -> None:
        if self._stream is None:
            return
        try:
            self._stream.flush()
            self._pending = 0
        except BrokenPipeError:
            self._stream = None
        except OSError as exc:
            msg = f"{self.name}: cannot write: {exc.strerror or exc}"
            raise RecordingError(msg) from None

    def close(self) -> None:
        self.flush()


class StdoutOutput(_JsonLines):
    """The output contract on standard output (logs go to standard error)."""

    def __init__(self, options: StdoutOptions | None = None) -> None:
        super().__init__(sys.stdout, (options or StdoutOptions()).flush_every, "stdout")


class JsonlFileOutput(_JsonLines):
    """The output contract in a file.

    A regular file is opened at once, so a path that cannot be written is an
    error at start. A named pipe (FIFO) is opened by the first write, on the
    output's own thread: opening one for writing waits until a reader opens
    it, and that wait must hold up neither the daemon's start nor its stop.
    """

    def __init__(self, options: JsonlFileOptions) -> None:
        self.options = options
        self._file: TextIO | None = None
        super().__init__(None, options.flush_every, f"jsonl:{options.path}")
        if not options.path.is_fifo():
            self._open()

    def _open(self) -> TextIO:
        try:
            stream = self.options.path.open("a" if self.options.append else "w", encoding="utf-8")
        except OSError as exc:
            msg = f"{self.options.path}: cannot open for writing: {exc.strerror or exc}"
            raise RecordingError(msg) from None
        self._file = self._stream = stream
        return stream

    def write(self, result: PairResult) -> None:
        if self._file is None:
            self._open()
        super().write(result)

    def close(self) -> None:
        try:
            super().close()
        finally:
            # Data that could not be written was reported by flush already; a second
            # report of the same failure from close() adds nothing.
            if self._file is not None:
                with contextlib.suppress(OSError):
                    self._file.close()
