"""The contact sheet: one PNG that shows a whole recording at a glance.

A header (the recording, how many pairs over how long, which markers were
seen in how many pairs, which pairs the rows show), then one row per pair
shown: the colour image and the IR image the detector searched, side by side
at the same height, each with its overlay drawn (``draw.annotated``), and a
text panel with every marker's distance, sources, position, roll-pitch-yaw
and whether the two streams agree (``panel.pair_lines``).

**How many rows.** A sheet has at most ``max_rows`` rows (16 by default), so
a long recording never makes an image tens of thousands of pixels tall. The
rows start as every ``every``-th pair. Whenever one more would not fit, every
other row is dropped and the stride doubles, so whatever the length, the sheet
spans the whole recording evenly (every ``every * 2**k``-th pair, between
``max_rows / 2`` and ``max_rows`` rows) and says in its header how many pairs
were left out. This works as the pairs stream by, without knowing their
number in advance, and keeps at most ``max_rows`` rendered rows in memory.

The rows also fit in ``MAX_SHEET_HEIGHT`` pixels: with large tiles
(``--tile-width 1920`` makes 1086-pixel D435 rows) the cap is lowered to what
fits (15 rows), once the first row's height is known, so a sheet never
becomes an image that viewers refuse to open, nor holds gigabytes of rows.
Every pair is in the video (``--video``), which is the way to see them all.

A recording in which nothing was detected gets a sheet whose header says so in
large letters (``no markers detected in 20 pairs``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..errors import RetrocamError
from ..result import PairResult
from .draw import TEXT, Image, annotated, ir_shown, put_text, text_size
from .files import write_whole
from .overlay import pair_overlays
from .panel import BACKGROUND, DETAIL, WARN, Line, pair_lines, text_panel

GAP = 6
#: The tallest the rows of a sheet may be together, in pixels: 16384 is the side that
#: image viewers and browsers open without complaint.
MAX_SHEET_HEIGHT = 16384
PANEL_WIDTH = 420
HEADER_FONT = 0.6
SHEET_BACKGROUND = (24, 24, 24)
#: The banner of a sheet without detections: OpenCV's simplex font at this scale and stroke.
BANNER_SCALE = 1.4
BANNER_THICKNESS = 2


def row_height(color_size: tuple[int, int], tile_width: int) -> int:
    """The row height that gives the colour image ``tile_width`` columns (``color_size``
    is width, height)."""
    w, h = color_size
    return max(16, round(tile_width * h / w))


def pair_row(result: PairResult, index: int, t0_ns: int, height: int) -> Image:
    """One row of the sheet: colour tile, IR tile, text panel, ``height`` pixels tall."""
    color_ov, ir_ov = pair_overlays(result)
    color = annotated(result.pair.color.image, color_ov, height)
    ir_image, state = ir_shown(result, ir_ov)
    ir = annotated(ir_image, ir_ov, height, state)
    panel = text_panel(pair_lines(result, index, t0_ns), PANEL_WIDTH, height)
    gap = np.empty((height, GAP, 3), np.uint8)
    gap[:] = SHEET_BACKGROUND
    return np.hstack([color, gap, ir, gap, panel])


def counted(n: int, noun: str) -> str:
    """``1 row``, ``2 rows``."""
    return f"{n} {noun}{'' if n == 1 else 's'}"


def _ordinal(n: int) -> str:
    if n == 1:
        return "pair"
    suffix = "th" if 10 <= n % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(n % 10, "th")
    return f"{n}{suffix} pair"


@dataclass
class ContactSheet:
    """Collects a recording's results one by one, then renders the sheet.

    Args:
        title: the first header line (the recording and camera).
        every: the first stride of the rows (``--every``).
        max_rows: the most rows the sheet holds (see the module docstring).
        tile_width: the colour image's width in a row, in pixels.
    """

    title: str
    every: int = 1
    max_rows: int = 16
    tile_width: int = 480
    pairs: int = 0
    with_markers: int = 0
    ids: dict[int, int] = field(default_factory=dict)
    first_stamp_ns: int | None = None
    last_stamp_ns: int | None = None
    first_host_ns: int | None = None
    rows: list[tuple[int, Image]] = field(default_factory=list)
    #: Warnings for the header, under the title: the recording was damaged, the run was
    #: stopped early. ``retrocam view`` adds them when the run ends.
    notes: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.every < 1 or self.max_rows < 2:
            msg = "every must be at least 1 and max_rows at least 2"
            raise ValueError(msg)
        self.stride = self.every
        #: ``max_rows``, lowered when the rows would not fit ``MAX_SHEET_HEIGHT``.
        self.row_cap = self.max_rows

    def add(self, result: PairResult) -> None:
        """Count ``result`` and, when it falls on the stride, render its row."""
        index = self.pairs
        self.pairs += 1
        stamp = result.pair.stamp_ns
        if self.first_stamp_ns is None:
            self.first_stamp_ns = stamp
            self.first_host_ns = result.pair.host_stamp_ns
        self.last_stamp_ns = stamp
        if result.markers or result.color or result.ir:
            self.with_markers += 1
        for mid in {m.id for m in result.markers} | {d.id for d in (*result.color, *result.ir)}:
            self.ids[mid] = self.ids.get(mid, 0) + 1
        if index % self.stride:
            return
        height = row_height(result.pair.color.image.shape[1::-1], self.tile_width)
        if not self.rows:
            self.row_cap = max(2, min(self.max_rows, MAX_SHEET_HEIGHT // (height + GAP)))
        if len(self.rows) >= self.row_cap:
            self.stride *= 2
            self.rows = [(i, row) for i, row in self.rows if i % self.stride == 0]
            if index % self.stride:
                return
        self.rows.append((index, pair_row(result, index, self.first_stamp_ns, height)))

    def summary(self) -> str:
        """One line on what the sheet shows: ``4 rows of 10 pairs, every 3rd pair``, and
        ``no markers detected in 10 pairs`` when nothing was."""
        rows, pairs = counted(len(self.rows), "row"), counted(self.pairs, "pair")
        text = f"{rows} of {pairs}, every {_ordinal(self.stride)}"
        if self.pairs and not self.ids:
            text += f"; {no_markers_text(self.pairs)}"
        return text

    def header_lines(self) -> list[Line]:
        """What the header says (``render`` draws it)."""
        lines = [Line(self.title), *(Line(note, WARN) for note in self.notes)]
        if self.pairs == 0:
            return [*lines, Line("no pairs were read", WARN)]
        assert self.first_stamp_ns is not None and self.last_stamp_ns is not None
        span = (self.last_stamp_ns - self.first_stamp_ns) / 1e9
        rate = f" ({(self.pairs - 1) / span:.1f} pairs/s)" if span > 0 else ""
        start = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime((self.first_host_ns or 0) / 1e9))
        pairs = counted(self.pairs, "pair")
        lines.append(Line(f"{pairs} over {span:.3f} s{rate}, from {start}", DETAIL))
        if self.ids:
            seen = ", ".join(f"#{i} in {n}" for i, n in sorted(self.ids.items()))
            lines.append(
                Line(f"markers detected in {self.with_markers} of {self.pairs} pairs: {seen}")
            )
        shown = len(self.rows)
        left = self.pairs - shown
        rows = f"rows: every {_ordinal(self.stride)}, {shown} of {self.pairs} shown"
        if left:
            rows += f", {left} left out (at most {self.row_cap} rows; --video shows every pair)"
        lines.append(Line(rows, DETAIL))
        return lines

    def render(self) -> Image:
        """The sheet as one BGR image."""
        width = max([PANEL_WIDTH * 2] + [row.shape[1] for _, row in self.rows])
        head = wrapped(self.header_lines(), width - 2 * (GAP + 4), HEADER_FONT)
        _, h, depth = text_size("Ag", HEADER_FONT)
        step = h + depth + 8
        banner = self.pairs > 0 and not self.ids
        _, bh, bdepth = text_size("Ag", BANNER_SCALE, BANNER_THICKNESS)
        header_h = GAP + step * len(head) + (bh + bdepth + 24 if banner else 0) + GAP
        header = np.empty((header_h, width, 3), np.uint8)
        header[:] = BACKGROUND
        y = GAP + h + 4
        for line in head:
            put_text(header, line.text, (GAP + 4, y), HEADER_FONT, line.colour, shadow=False)
            y += step
        if banner:
            y += bh + 8
            cv2.putText(
                header,
                no_markers_text(self.pairs),
                (GAP + 4, y),
                cv2.FONT_HERSHEY_SIMPLEX,
                BANNER_SCALE,
                TEXT,
                BANNER_THICKNESS,
                cv2.LINE_AA,
            )
        parts = [header]
        for _, row in self.rows:
            gap = np.empty((GAP, width, 3), np.uint8)
            gap[:] = SHEET_BACKGROUND
            padded = np.empty((row.shape[0], width, 3), np.uint8)
            padded[:] = SHEET_BACKGROUND
            padded[:, : row.shape[1]] = row
            parts += [gap, padded]
        return np.vstack(parts)

    def write(self, path: Path) -> Image:
        """Render and write the sheet as PNG; returns the image. The file appears whole or
        not at all (``files.write_whole``); an existing file is replaced.

        Raises:
            RetrocamError: the file could not be written.
        """
        image = self.render()
        try:
            ok, data = cv2.imencode(".png", image)
            if not ok:
                raise OSError("PNG encoding failed")
            write_whole(Path(path), data.tobytes())
        except OSError as exc:
            msg = f"{path}: cannot write the sheet: {getattr(exc, 'strerror', None) or exc}"
            raise RetrocamError(msg) from None
        return image


def wrapped(lines: list[Line], width: int, font_scale: float) -> list[Line]:
    """``lines`` broken after their commas where they are wider than ``width`` pixels, the
    continuations indented; so a header naming 30 marker ids shows them all rather than
    running off the sheet. A line without a comma to break at is left as it is."""
    out: list[Line] = []
    for line in lines:
        words = line.text.split(", ")
        current = words[0]
        for word in words[1:]:
            joined = f"{current}, {word}"
            if text_size(joined, font_scale)[0] <= width:
                current = joined
            else:
                out.append(Line(current + ",", line.colour))
                current = f"    {word}"
        out.append(Line(current, line.colour))
    return out


def no_markers_text(pairs: int) -> str:
    """The banner of a sheet without detections."""
    return f"no markers detected in {pairs} pair{'s' if pairs != 1 else ''}"
