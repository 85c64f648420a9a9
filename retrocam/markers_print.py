"""Print-ready ArUco markers at exact physical size, with a cut mask for retroreflective foil.

The paper's marker is an ArUco marker whose black bits are diffuse black and
whose white bits are retroreflective foil. ``write_sheets`` lays out markers
on A4 or letter pages (or one marker on a page of its own size) and writes:

- ``NAME.svg`` / ``NAME.pdf``: the markers to print, black modules on white,
  each with its quiet zone and a caption (dictionary, id, size);
- ``NAME-cut.svg`` / ``NAME-cut.pdf``: the cut mask, the same layout holding
  only the white bits (quiet zone included), filled, to cut the foil or to
  place it on the print.

``size_m`` is the side of the black square including its black border, which
is what OpenCV (and retrocam's ``markers.size_m``) calls the marker length.
The quiet zone is white space around it, ``quiet_modules`` modules wide.
Coordinates are millimetres: SVG files declare ``width="...mm"`` with a
viewBox in millimetres, and PDF pages are sized in millimetres (1 mm = 72/25.4 pt).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from .errors import ConfigError

PAGES_MM = {"a4": (210.0, 297.0), "letter": (215.9, 279.4)}
Page = Literal["a4", "letter", "fit"]
MARGIN_MM = 5.0  # what most printers can reach; a 15 cm 4x4 marker with its quiet zone is 200 mm
GAP_MM = 8.0
CAPTION_MM = 4.0


@dataclass(frozen=True)
class Placed:
    """One marker on a page."""

    id: int
    x_mm: float  # top-left corner of the black square
    y_mm: float
    bits: NDArray[np.uint8]  # (n+2, n+2): 1 for white modules, 0 for black


@dataclass(frozen=True)
class Sheet:
    """One page: its size and its markers."""

    width_mm: float
    height_mm: float
    markers: tuple[Placed, ...]


def marker_bits(dictionary: cv2.aruco.Dictionary, marker_id: int) -> NDArray[np.uint8]:
    """Modules of marker ``marker_id`` including its black border: 1 white, 0 black."""
    n = int(dictionary.markerSize) + 2
    if not 0 <= marker_id < len(dictionary.bytesList):
        msg = f"marker id {marker_id} is not in the dictionary (ids 0..{len(dictionary.bytesList) - 1})"
        raise ConfigError(msg)
    img = cv2.aruco.generateImageMarker(dictionary, marker_id, n)
    return (img > 127).astype(np.uint8)


def layout(
    ids: Sequence[int],
    dictionary: cv2.aruco.Dictionary,
    size_mm: float,
    page: Page = "a4",
    quiet_modules: float = 1.0,
) -> list[Sheet]:
    """Pages with ``ids`` placed in a grid, in order."""
    if size_mm <= 0:
        raise ConfigError("--size: must be greater than 0")
    n = int(dictionary.markerSize) + 2
    quiet = quiet_modules * size_mm / n
    cell_w = size_mm + 2 * quiet
    cell_h = cell_w + CAPTION_MM + 2.0
    if page == "fit":
        w, h = cell_w + 2 * MARGIN_MM, cell_h + 2 * MARGIN_MM
        return [
            Sheet(
                w, h, (Placed(i, MARGIN_MM + quiet, MARGIN_MM + quiet, marker_bits(dictionary, i)),)
            )
            for i in ids
        ]
    w, h = PAGES_MM[page]
    cols = int((w - 2 * MARGIN_MM + GAP_MM) // (cell_w + GAP_MM))
    rows = int((h - 2 * MARGIN_MM + GAP_MM) // (cell_h + GAP_MM))
    if cols < 1 or rows < 1:
        msg = f"a {size_mm:g} mm marker with its quiet zone does not fit on {page}; use --page fit"
        raise ConfigError(msg)
    per_page = cols * rows
    sheets = []
    for start in range(0, len(ids), per_page):
        placed = []
        for k, marker_id in enumerate(ids[start : start + per_page]):
            r, c = divmod(k, cols)
            x = MARGIN_MM + c * (cell_w + GAP_MM) + quiet
            y = MARGIN_MM + r * (cell_h + GAP_MM) + quiet
            placed.append(Placed(marker_id, x, y, marker_bits(dictionary, marker_id)))
        sheets.append(Sheet(w, h, tuple(placed)))
    return sheets


def _runs(row: NDArray[np.uint8], value: int) -> Iterator[tuple[int, int]]:
    """(start, length) of consecutive modules equal to ``value``."""
    start = None
    for i, v in enumerate([*row.tolist(), -1]):
        if v == value and start is None:
            start = i
        elif v != value and start is not None:
            yield start, i - start
            start = None


def _rects(
    p: Placed, module: float, white: bool, quiet: float
) -> list[tuple[float, float, float, float]]:
    """Rectangles (x, y, w, h in mm) of the black modules, or of the white ones and the quiet zone."""
    out: list[tuple[float, float, float, float]] = []
    n = p.bits.shape[0]
    if white and quiet > 0:
        side = n * module
        x0, y0 = p.x_mm - quiet, p.y_mm - quiet
        full = side + 2 * quiet
        out += [(x0, y0, full, quiet), (x0, p.y_mm + side, full, quiet)]
        out += [(x0, p.y_mm, quiet, side), (p.x_mm + side, p.y_mm, quiet, side)]
    for r in range(n):
        for c0, length in _runs(p.bits[r], 1 if white else 0):
            out.append((p.x_mm + c0 * module, p.y_mm + r * module, length * module, module))
    return out


def _caption(p: Placed, dictionary_name: str, size_mm: float) -> str:
    return f"{dictionary_name} id {p.id}, {size_mm:g} mm"


def svg(sheet: Sheet, dictionary_name: str, size_mm: float, quiet_modules: float, cut: bool) -> str:
    """One page as SVG in millimetres."""
    w, h = sheet.width_mm, sheet.height_mm
    parts = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{w:g}mm" height="{h:g}mm" viewBox="0 0 {w:g} {h:g}">',
        f'<rect x="0" y="0" width="{w:g}" height="{h:g}" fill="#ffffff"/>',
        f'<g id="{"cut-mask" if cut else "markers"}" fill="#000000" shape-rendering="crispEdges">',
    ]
    for p in sheet.markers:
        n = p.bits.shape[0]
        module = size_mm / n
        quiet = quiet_modules * module
        for x, y, rw, rh in _rects(p, module, cut, quiet):
            parts.append(f'<rect x="{x:.4f}" y="{y:.4f}" width="{rw:.4f}" height="{rh:.4f}"/>')
        if not cut:
            ty = p.y_mm + size_mm + quiet + CAPTION_MM
            parts.append(
                f'<text x="{p.x_mm - quiet:.3f}" y="{ty:.3f}" font-family="sans-serif" font-size="3">'
                f"{_caption(p, dictionary_name, size_mm)}</text>"
            )
    parts += ["</g>", "</svg>", ""]
    return "\n".join(parts)


def _pdf(
    sheets: list[Sheet],
    path: Path,
    dictionary_name: str,
    size_mm: float,
    quiet_modules: float,
    cut: bool,
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt
    from matplotlib.backends.backend_pdf import PdfPages
    from matplotlib.patches import Rectangle

    with PdfPages(path, metadata={"Title": f"retrocam markers {dictionary_name}"}) as pdf:
        for sheet in sheets:
            fig = plt.figure(figsize=(sheet.width_mm / 25.4, sheet.height_mm / 25.4))
            ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
            ax.set_xlim(0, sheet.width_mm)
            ax.set_ylim(sheet.height_mm, 0)
            ax.set_axis_off()
            for p in sheet.markers:
                module = size_mm / p.bits.shape[0]
                quiet = quiet_modules * module
                for x, y, rw, rh in _rects(p, module, cut, quiet):
                    ax.add_patch(
                        Rectangle(
                            (x, y),
                            rw,
                            rh,
                            facecolor="black",
                            edgecolor="none",
                            linewidth=0,
                            antialiased=False,
                        )
                    )
                if not cut:
                    ax.text(
                        p.x_mm - quiet,
                        p.y_mm + size_mm + quiet + CAPTION_MM,
                        _caption(p, dictionary_name, size_mm),
                        fontsize=8.5,
                        family="sans-serif",
                    )
            pdf.savefig(fig)
            plt.close(fig)


def write_sheets(
    ids: Sequence[int],
    dictionary: cv2.aruco.Dictionary,
    dictionary_name: str,
    size_m: float,
    output: Path,
    page: Page = "a4",
    quiet_modules: float = 1.0,
) -> list[Path]:
    """Write the markers and their cut mask; returns the files written."""
    size_mm = size_m * 1000.0
    sheets = layout(ids, dictionary, size_mm, page, quiet_modules)
    suffix = output.suffix.lower()
    if suffix not in (".svg", ".pdf"):
        msg = f"-o {output}: the file must end in .svg or .pdf"
        raise ConfigError(msg)
    written: list[Path] = []
    for cut in (False, True):
        stem = output.stem + ("-cut" if cut else "")
        if suffix == ".pdf":
            target = output.with_name(stem + ".pdf")
            _pdf(sheets, target, dictionary_name, size_mm, quiet_modules, cut)
            written.append(target)
            continue
        for k, sheet in enumerate(sheets, start=1):
            page_stem = stem if len(sheets) == 1 else f"{stem}-p{k}"
            target = output.with_name(page_stem + ".svg")
            target.write_text(svg(sheet, dictionary_name, size_mm, quiet_modules, cut))
            written.append(target)
    return written
