"""`retrocam marker`: rasterise what it writes at a known DPI and detect the markers back.

SVG is rasterised by cairosvg and PDF by pdfium (pypdfium2): two independent
renderers, so the files are checked as a printer driver would read them.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cairosvg
import cv2
import numpy as np
import pypdfium2 as pdfium
import pytest

from retrocam.errors import ConfigError
from retrocam.markers_print import layout, marker_bits

DPI = 200
DICT = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)


def raster_svg(path: Path) -> np.ndarray:
    png = cairosvg.svg2png(url=str(path), dpi=DPI)
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_GRAYSCALE)


def raster_pdf(path: Path, page: int = 0) -> np.ndarray:
    doc = pdfium.PdfDocument(str(path))
    try:
        rgb = doc[page].render(scale=DPI / 72.0).to_numpy()
    finally:
        doc.close()
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)


def detect(gray: np.ndarray) -> dict[int, np.ndarray]:
    corners, ids, _ = cv2.aruco.ArucoDetector(DICT).detectMarkers(gray)
    return (
        {}
        if ids is None
        else {int(i): c.reshape(4, 2) for i, c in zip(ids.ravel(), corners, strict=True)}
    )


def side_mm(corners: np.ndarray) -> float:
    sides = [np.linalg.norm(corners[i] - corners[(i + 1) % 4]) for i in range(4)]
    return float(np.mean(sides)) * 25.4 / DPI


def marker(tmp_path: Path, *args: str) -> list[Path]:
    out = subprocess.run(
        [sys.executable, "-m", "retrocam", "marker", *args],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert out.returncode == 0, out.stderr
    return [Path(p) for p in out.stdout.split()]


# One pixel at 200 DPI is 0.127 mm; detected corners lie on module edges to about a pixel.
TOL_MM = 0.3


def test_svg_markers_have_their_physical_size_and_decode(tmp_path: Path) -> None:
    files = marker(tmp_path, "7", "23", "--size", "0.08", "-o", str(tmp_path / "m.svg"))
    assert [f.name for f in files] == ["m.svg", "m-cut.svg"]
    text = files[0].read_text()
    assert 'width="210mm" height="297mm"' in text and "DICT_4X4_50 id 7, 80 mm" in text
    gray = raster_svg(files[0])
    assert gray.shape == (round(297 / 25.4 * DPI), round(210 / 25.4 * DPI))
    found = detect(gray)
    assert set(found) == {7, 23}
    for c in found.values():
        assert side_mm(c) == pytest.approx(80.0, abs=TOL_MM)


def test_pdf_pages_hold_several_markers_at_size(tmp_path: Path) -> None:
    ids = ["0", "1", "2", "3", "4", "5", "6"]
    files = marker(
        tmp_path, *ids, "--size", "0.05", "--page", "letter", "-o", str(tmp_path / "sheet.pdf")
    )
    assert [f.name for f in files] == ["sheet.pdf", "sheet-cut.pdf"]
    doc = pdfium.PdfDocument(str(files[0]))
    w_pt, h_pt = doc[0].get_size()
    pages = len(doc)
    doc.close()
    assert (w_pt, h_pt) == pytest.approx((215.9 / 25.4 * 72, 279.4 / 25.4 * 72), abs=0.01)
    found: dict[int, np.ndarray] = {}
    for page in range(pages):
        found.update(detect(raster_pdf(files[0], page)))
    assert sorted(found) == list(range(7))
    for c in found.values():
        assert side_mm(c) == pytest.approx(50.0, abs=TOL_MM)


def test_the_cut_mask_holds_exactly_the_white_bits(tmp_path: Path) -> None:
    files = marker(
        tmp_path, "7", "--size", "0.06", "--page", "fit", "-o", str(tmp_path / "one.svg")
    )
    cut = raster_svg(files[1])
    (sheet,) = layout([7], DICT, 60.0, "fit")
    (p,) = sheet.markers
    module_px = 60.0 / p.bits.shape[0] / 25.4 * DPI
    bits = marker_bits(DICT, 7)
    n = bits.shape[0]
    # Sample the middle of every module, and of the quiet zone around the black square.
    for r in range(-1, n + 1):
        for c in range(-1, n + 1):
            y = int((p.y_mm / 25.4 * DPI) + (r + 0.5) * module_px)
            x = int((p.x_mm / 25.4 * DPI) + (c + 0.5) * module_px)
            white_bit = r in (-1, n) or c in (-1, n) or bits[r, c] == 1
            # The mask is filled (black) where the foil goes: the white bits and the quiet zone.
            assert (cut[y, x] < 128) == white_bit, (r, c)
    # The print itself decodes.
    assert set(detect(raster_svg(files[0]))) == {7}


def test_bad_requests_are_one_clear_line(tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "retrocam", "marker", "99", "-o", str(tmp_path / "x.svg")],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert out.returncode == 2 and "marker id 99 is not in the dictionary" in out.stderr
    with pytest.raises(ConfigError, match="does not fit on a4"):
        layout([1], DICT, 250.0, "a4")
    out = subprocess.run(
        [sys.executable, "-m", "retrocam", "marker", "1", "-o", str(tmp_path / "x.png")],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert out.returncode == 2 and ".svg or .pdf" in out.stderr and "Traceback" not in out.stderr
