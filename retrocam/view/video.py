"""The annotated video: every pair (or every N-th) as one frame, through OpenCV.

A frame is the colour image and the IR image the detector searched side by
side at the same height (at most ``VIDEO_HEIGHT`` rows), each with its overlay
drawn, under a strip of text: the pair, its time, and each marker's id,
distance and sources.

**Containers.** The video is written by OpenCV's ``VideoWriter`` through the
FFmpeg its wheel bundles. ``opencv-contrib-python-headless`` writes
``.mp4`` with the ``mp4v`` codec (MPEG-4 Part 2, which every common player
plays) and ``.avi`` with ``MJPG``; its FFmpeg has no H.264 encoder that works
without a hardware device (``avc1`` fails to open), so H.264 is not offered.
Any other extension is refused before anything runs (``codec_for``).

**Frame rate.** The recording's: the median step between the stamps of the
first frames written (up to ``RATE_SAMPLE``, held back until then), so
``--every 3`` of a 30 fps recording plays at 10 fps, in real time. A video of
one frame is written at 1 fps. A rate its container cannot hold is brought
into ``FPS_RANGE`` (OpenCV's MJPG writer refuses under 1 fps, so ``--every 60``
of a 30 fps recording plays at 1 fps, not 0.5; its mp4v writer refuses 100 000
fps, which bogus stamps a microsecond apart would ask for); ``rate_fps`` keeps
the measured one, and the command says the video does not play in real time.

**Whole or not at all.** The frames go to a hidden partial file beside the
video (``files.partial_path``), renamed to the video's name at ``close`` once
it reads back with every frame written. OpenCV's writer does not report a
failed write (a full disk): it is caught by that check, whose file then holds
fewer frames or no index, and the partial file is removed. ``discard`` removes
it when the run fails.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..errors import ConfigError, RetrocamError
from ..result import PairResult
from .draw import Image, annotated, ir_shown, put_text, text_size
from .files import discard, partial_path, publish
from .overlay import pair_overlays
from .panel import BACKGROUND

#: The tallest frame written: 1280x720 colour + 848x480 IR become 1920x540 together.
VIDEO_HEIGHT = 540
#: Frames held back to measure the frame rate before the file is opened.
RATE_SAMPLE = 8
STRIP_FONT = 0.55
STRIP_PAD = 6

#: Container (file extension) -> the fourcc OpenCV writes into it.
CODECS = {".mp4": "mp4v", ".avi": "MJPG"}
#: Container -> the frame rates its writer opens with (measured with OpenCV 4 and 5's
#: FFmpeg: mp4v opens at 0.05 and 1000 fps, not at 0.001 or 100 000; MJPG asserts
#: fps >= 1).
FPS_RANGE = {".mp4": (0.05, 1000.0), ".avi": (1.0, 1000.0)}


def codec_for(path: Path) -> str:
    """The fourcc for ``path``'s extension.

    Raises:
        ConfigError: an extension with no codec here.
    """
    codec = CODECS.get(path.suffix.lower())
    if codec is None:
        known = ", ".join(CODECS)
        msg = f"--video {path}: unknown video type {path.suffix or '(no extension)'!r}; use {known}"
        raise ConfigError(msg)
    return codec


def _even(n: int) -> int:
    return n + (n % 2)


def strip_text(result: PairResult, index: int, t0_ns: int, width: int | None = None) -> str:
    """The line above a frame: ``pair 3 | +0.200 s | #7 0.80 m rgb+ir | #23 ...``.

    With ``width``, the markers that fit in a strip that many pixels wide, and the
    rest counted (``| +12 more``), so no marker runs off the frame unsaid."""
    head = [f"pair {index}", f"+{(result.pair.stamp_ns - t0_ns) / 1e9:.3f} s"]
    names = []
    for m in result.markers:
        src = "+".join("rgb" if s == "color" else s for s in m.sources)
        names.append(f"#{m.id} {m.distance_m:.2f} m {src}")
    if not names:
        return " | ".join([*head, "no markers"])
    text = " | ".join(head + names)
    if width is None:
        return text
    shown = len(names)
    while shown > 0 and text_size(text, STRIP_FONT)[0] > width - 2 * STRIP_PAD:
        shown -= 1
        text = " | ".join([*head, *names[:shown], f"+{len(names) - shown} more"])
    return text


def video_frame(result: PairResult, index: int, t0_ns: int, height: int) -> Image:
    """One frame: the text strip over the two annotated images (even width and height,
    as the codecs want)."""
    color_ov, ir_ov = pair_overlays(result)
    color = annotated(result.pair.color.image, color_ov, height)
    ir_image, state = ir_shown(result, ir_ov)
    ir = annotated(ir_image, ir_ov, height, state)
    _, h, depth = text_size("Ag", STRIP_FONT)
    strip_h = h + depth + 12
    width = _even(color.shape[1] + ir.shape[1])
    frame = np.empty((_even(strip_h + height), width, 3), np.uint8)
    frame[:] = BACKGROUND
    frame[strip_h : strip_h + height, : color.shape[1]] = color
    frame[strip_h : strip_h + height, color.shape[1] : color.shape[1] + ir.shape[1]] = ir
    text = strip_text(result, index, t0_ns, width)
    put_text(frame, text, (STRIP_PAD, STRIP_PAD + h), STRIP_FONT, shadow=False)
    return frame


class VideoOut:
    """Writes annotated frames to ``path``; see the module docstring.

    Args:
        path: ``.mp4`` or ``.avi``.
        every: write every ``every``-th pair given to ``add``.
    """

    def __init__(self, path: Path, every: int = 1) -> None:
        self.path = Path(path)
        self.codec = codec_for(self.path)
        self.partial = partial_path(self.path)
        #: The video is complete under its name (``close`` succeeded).
        self.written = False
        self.every = every
        self.frames = 0
        self.fps: float | None = None
        #: The recording's rate (``fps`` is this, within ``FPS_RANGE``).
        self.rate_fps: float | None = None
        self._pending: list[tuple[int, Image]] = []
        self._writer: cv2.VideoWriter | None = None
        self._size: tuple[int, int] | None = None
        self._t0_ns: int | None = None
        self._height: int | None = None

    def add(self, result: PairResult, index: int) -> None:
        """Take the ``index``-th pair of the recording; written when it falls on ``every``."""
        if index % self.every:
            return
        stamp = result.pair.stamp_ns
        if self._t0_ns is None:
            self._t0_ns = stamp
            self._height = min(VIDEO_HEIGHT, int(result.pair.color.image.shape[0]))
        assert self._height is not None
        frame = video_frame(result, index, self._t0_ns, self._height)
        if self._writer is None:
            self._pending.append((stamp, frame))
            if len(self._pending) >= RATE_SAMPLE:
                self._open()
        else:
            self._write(frame)

    def _open(self) -> None:
        stamps = [s for s, _ in self._pending]
        steps = np.diff(np.asarray(stamps, dtype=np.float64))
        steps = steps[steps > 0]
        self.rate_fps = float(1e9 / np.median(steps)) if steps.size else 1.0
        lo, hi = FPS_RANGE[self.path.suffix.lower()]
        self.fps = float(np.clip(self.rate_fps, lo, hi))
        h, w = self._pending[0][1].shape[:2]
        self._size = (w, h)
        writer = cv2.VideoWriter(
            str(self.partial), cv2.VideoWriter.fourcc(*self.codec), self.fps, self._size
        )
        if not writer.isOpened():
            discard(self.partial)
            msg = f"{self.path}: cannot write the video (OpenCV's {self.codec} writer did not open)"
            raise RetrocamError(msg)
        self._writer = writer
        pending, self._pending = self._pending, []
        for _, frame in pending:
            self._write(frame)

    def _write(self, frame: Image) -> None:
        assert self._writer is not None and self._size is not None
        if (frame.shape[1], frame.shape[0]) != self._size:
            # The recording's image size changed (it should not): fit the first frame's size.
            frame = np.asarray(
                cv2.resize(frame, self._size, interpolation=cv2.INTER_AREA), np.uint8
            )
        self._writer.write(frame)
        self.frames += 1

    def close(self) -> None:
        """Write what is held back, finish the file and give it its name (idempotent). A
        video of no frames is not created.

        Raises:
            RetrocamError: the video did not read back whole (the partial file is removed).
        """
        if self._writer is None and self._pending:
            self._open()
        if self._writer is None:
            return
        self._writer.release()
        self._writer = None
        readable = frames_in(self.partial)
        if readable != self.frames:
            discard(self.partial)
            got = "none" if readable is None else str(readable)
            msg = (
                f"{self.path}: the video was not written ({got} of its {self.frames} frames "
                "read back; is the disk full?)"
            )
            raise RetrocamError(msg)
        try:
            publish(self.partial, self.path)
            self.written = True
        except OSError as exc:
            discard(self.partial)
            raise RetrocamError(f"{self.path}: cannot write the video: {exc.strerror}") from None

    def discard(self) -> None:
        """Stop writing and remove the partial file: the video is not created."""
        if self._writer is not None:
            self._writer.release()
            self._writer = None
        self._pending = []
        discard(self.partial)


def _mp4_boxes(path: Path) -> set[bytes]:
    """The types of an MP4 file's top-level boxes, read from their 8-byte headers (a
    size of 1 means a 64-bit size follows; 0, the box runs to the end)."""
    types: set[bytes] = set()
    size = Path(path).stat().st_size
    with open(path, "rb") as f:
        at = 0
        while at + 8 <= size:
            f.seek(at)
            head = f.read(16)
            length, kind = int.from_bytes(head[:4], "big"), head[4:8]
            if length == 1 and len(head) == 16:
                length = int.from_bytes(head[8:16], "big")
            elif length == 0:
                length = size - at
            if length < 8:
                break  # not a box: a damaged file
            types.add(kind)
            at += length
    return types


def frames_in(path: Path) -> int | None:
    """The frame count a video file's index gives, None when it does not open.

    An MP4 cut short has no ``moov`` box (the index, written last); it is found so
    here rather than by FFmpeg, which would print ``moov atom not found`` beside the
    command's one line."""
    if Path(path).suffix.lower() == ".mp4" and b"moov" not in _mp4_boxes(path):
        return None
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            return None
        return int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        cap.release()
