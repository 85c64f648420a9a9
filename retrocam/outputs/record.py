"""The ``record`` output: the raw pairs and the fused poses as retrocam recordings, rotated.

::

    outputs:
      - record: {path: /data/retrocam, max_size_mb: 2048, max_duration_s: 600, compression: jpeg}

Each segment is one MCAP file, ``<path>/<prefix>_<UTC start>_<n>.mcap``, in
retrocam's recording layout (``retrocam replay`` plays it), plus the fused
result of every pair on ``/<camera>/markers`` as JSON and, for Foxglove and
``ros2 bag``, as typed messages: ``/tf``, ``/<camera>/marker_poses``,
``/<camera>/marker_visuals`` and the image annotations
(``recording/detections.py``; ``tf``, ``marker_topics`` and ``annotations``
choose them, ``poses: false`` leaves out every detection topic). Chunks are
zstd-compressed unless ``chunk_compression`` says otherwise. A new segment
starts when the current one reaches ``max_size_mb`` (the file's size as
written, counted without a file-system call per pair) or ``max_duration_s``.

While a segment is written it lives in ``NAME.mcap.partial/``. On SIGTERM or
SIGINT the daemon closes it properly. After a SIGKILL or a power cut the
partial segment lacks its MCAP summary; everything up to the last chunk that
reached the disk is still there. ``retrocam replay`` reads it as it is, and
this output finishes it into ``NAME.mcap`` when it next starts. A full disk is
an output error: logged, counted, and the daemon exits 1 at the end, while
acquisition carries on. The failed segment stays unfinished, and a new segment
is tried ``RETRY_S`` after each failure, so recording resumes once there is
room; the pairs in between are counted as failed writes.
"""

from __future__ import annotations

import glob
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from ..contract import result_json
from ..errors import RecordingError
from ..recording import RecordingWriter, WriterOptions
from ..recording.detections import TypedDetections, write_detections
from ..recording.mcap_file import ChunkCompression
from ..recording.recover import recover_leftovers
from ..result import PairResult
from ..ros2.tf import StaticTf
from ..schema import check, in_range, positive
from .base import Output

if TYPE_CHECKING:
    from ..robot.frames import FrameTree

log = logging.getLogger(__name__)

#: After a segment failed (a full disk), the seconds before a new segment is tried: one file
#: system call per pair would be cheap, but an empty segment per attempt would litter.
RETRY_S = 5.0


def file_prefix(value: str) -> str | None:
    """Check: a plain file-name prefix: the segments stay in ``path``, where recovery looks."""
    if not value or value.strip() != value:
        return "must be a non-empty name without leading or trailing spaces"
    if "/" in value or "\\" in value or value in (".", "..") or "\0" in value:
        return "must be a plain name: no '/' and not '.' or '..'"
    return None


@dataclass(frozen=True)
class RecordOptions:
    """Options of the ``record`` output."""

    path: Path = field(metadata={"doc": "directory for the segments"})
    prefix: str = field(
        default="retrocam",
        metadata={**check(file_prefix), "doc": "segments: PREFIX_<start>_<n>.mcap"},
    )
    max_size_mb: float = field(
        default=1024.0,
        metadata={**check(positive), "doc": "a new segment once the file is this large"},
    )
    max_duration_s: float = field(
        default=600.0, metadata={**check(positive), "doc": "a new segment after this long"}
    )
    compression: Literal["none", "png", "jpeg"] = field(
        default="jpeg",
        metadata={"doc": "none: raw; png: lossless; jpeg: colour JPEG, IR lossless PNG"},
    )
    jpeg_quality: int = field(
        default=90, metadata={**check(in_range(1, 100)), "doc": "JPEG quality of colour images"}
    )
    chunk_compression: ChunkCompression = field(
        default="zstd",
        metadata={"doc": "MCAP chunk compression: zstd, lz4 or none (docs/recordings.md)"},
    )
    poses: bool = field(
        default=True,
        metadata={"doc": "also record the fused results (false: no detection topics at all)"},
    )
    tf: bool = field(
        default=True,
        metadata={"doc": "the markers on /tf, colour optical frame -> <prefix>marker_<id>"},
    )
    marker_topics: bool = field(
        default=True,
        metadata={"doc": "/<camera>/marker_poses (PoseArray) and marker_visuals (MarkerArray)"},
    )
    annotations: bool = field(
        default=True,
        metadata={
            "doc": "foxglove_msgs/ImageAnnotations on /<camera>/color/annotations and ir/..."
        },
    )


def _log_failed(w: RecordingWriter) -> None:
    # Count what reached the file, not what was handed to the writer.
    log.error(
        "record: %s stopped after a write failed; %d of %d pairs reached the file, "
        "which stays unfinished as %s.partial (finished when this output next starts)",
        w.path,
        w.pairs_on_disk,
        w.pairs_written,
        w.path.name,
    )


class RecordOutput(Output):
    """Writes every result's pair (and its fused poses) into rotating segments."""

    def __init__(self, options: RecordOptions) -> None:
        self.options = options
        self.directory = Path(options.path)
        self.name = f"record:{self.directory}"
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            msg = f"record: cannot create {self.directory}: {exc.strerror or exc}"
            raise RecordingError(msg) from None
        if options.compression != "jpeg" and options.jpeg_quality != 90:
            # Valid, but a sign of a misread option: only ``compression: jpeg`` stores JPEG.
            log.warning(
                "record: jpeg_quality %d has no effect with compression: %s (only jpeg stores "
                "JPEG images)",
                options.jpeg_quality,
                options.compression,
            )
        self.recovered = recover_leftovers(self.directory)
        self._writer: RecordingWriter | None = None
        self._started = 0.0
        #: After a failure: no new segment before this time (monotonic), and why.
        self._retry_at = 0.0
        self._failure = ""
        self._segment = 0
        self.segments: list[Path] = []
        self._stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        self._typed = TypedDetections(options.tf, options.marker_topics, options.annotations)
        #: Names the markers' TF frames as the live ROS 2 output does (the tree's prefixes).
        self._frames = StaticTf()

    def attach_frames(self, frames: FrameTree) -> None:
        """Name the markers' TF frames with the cameras' configured frame prefixes."""
        self._frames.attach(frames)

    def _segment_path(self) -> Path:
        """The next segment's name that no file takes yet, finished, unfinished or set aside.

        (A daemon restarted within the second it started last has the same start stamp.)
        """
        while True:
            self._segment += 1
            name = f"{self.options.prefix}_{self._stamp}_{self._segment:04d}.mcap"
            if not any(self.directory.glob(glob.escape(name) + "*")):
                return self.directory / name

    def _open_segment(self) -> RecordingWriter:
        now = time.monotonic()
        if now < self._retry_at:
            msg = (
                f"record: not recording since {self._failure}; a new segment is tried "
                f"in {self._retry_at - now:.0f} s"
            )
            raise RecordingError(msg)
        path = self._segment_path()
        writer = RecordingWriter(
            path,
            WriterOptions.preset(
                self.options.compression, self.options.jpeg_quality, self.options.chunk_compression
            ),
        )
        try:
            writer.open()
        except RecordingError as exc:
            self._failed_now(str(exc))
            raise
        self._writer = writer
        self._started = time.monotonic()
        log.info("record: writing %s", path)
        return writer

    def _rotate_if_due(self) -> None:
        w = self._writer
        if w is None:
            return
        too_big = w.size_bytes >= self.options.max_size_mb * 1e6
        too_long = time.monotonic() - self._started >= self.options.max_duration_s
        if too_big or too_long:
            self._close_segment()

    def _failed_now(self, reason: str) -> None:
        self._retry_at = time.monotonic() + RETRY_S
        self._failure = reason

    def _close_segment(self) -> None:
        w, self._writer = self._writer, None
        if w is None:
            return
        if w.failed:
            if w.pairs_on_disk == 0:
                # Failed at its first chunk (a disk still full): nothing to keep or recover.
                w.discard()
                log.error("record: %s failed before any pair reached it; removed", w.path)
                return
            _log_failed(w)
            return
        try:
            w.close()
        except RecordingError:
            _log_failed(w)
            raise
        self.segments.append(w.path)
        log.info("record: finished %s (%d pairs)", w.path, w.pairs_on_disk)

    def write(self, result: PairResult) -> None:
        """Record one pair and its result."""
        self._rotate_if_due()
        writer = self._writer or self._open_segment()
        try:
            self._write(writer, result)
        except RecordingError as exc:
            if writer.failed:  # the segment stopped (a full disk): a new one later
                self._close_segment()
                self._failed_now(str(exc))
            raise

    def _write(self, writer: RecordingWriter, result: PairResult) -> None:
        # The pair's detections go into its chunk: a damaged chunk takes them together.
        writer.write_pair(result.pair, finish=False)
        if self.options.poses:
            writer.write_markers(
                result.pair.camera_name,
                result.pair.host_stamp_ns,  # the pair's own log time
                result_json(result),
            )
            if self._typed.any:
                cam = result.pair.camera_name
                write_detections(writer, result, self._frames.frames(cam).marker, self._typed)
        writer.finish_pair()

    def flush(self) -> None:
        """Chunks reach the disk as they fill; nothing more to push."""

    def close(self) -> None:
        """Finish the current segment; idempotent."""
        self._close_segment()
