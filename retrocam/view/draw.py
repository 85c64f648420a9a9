"""Overlays drawn with OpenCV: a pair's images as ``retrocam view`` shows them.

Everything drawn comes from ``overlay.pair_overlays``; this module adds no
geometry of its own, only pixels: the detected corners as a closed outline
(sharp, one colour, so a test can find it), the projected pose axes (x red, y
green, z blue), the marker's label and the image's state line.

Scaling: an image shrunk by ``s`` with ``cv2.resize`` puts the centre of its
pixel ``x'`` over the source position ``(x' + 0.5) / s - 0.5``, so a source
pixel coordinate ``x`` (OpenCV's convention: the top-left pixel's centre is 0)
lands at ``(x + 0.5) * s - 0.5`` (``scaled_px``). Lines are drawn with four
bits of sub-pixel precision, so a corner lands on the pixel that holds it.

Far ends: an axis may end far outside the image (a marker near its edge, close
to the camera). Its segment is clipped to the image, with a margin, in floating
point before it is turned into cv2's fixed-point pixels (``clip_segment``): a
coordinate beyond 2**27 pixels would overflow them and draw the line the other
way. A point that is not finite is not drawn.

Text: OpenCV's Hershey fonts have ASCII only, so the overlay's ``·``
separators are drawn as ``|`` (``ascii_text``).
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from ..geometry import FloatArray
from ..ir_preprocess import ToneMapConfig, describe_tone_map, tone_map
from ..result import PairResult
from .overlay import AXIS_RGB, OUTLINE_RGB, UNPUBLISHED_RGB, ImageOverlay

Image = NDArray[np.uint8]
BGR = tuple[int, int, int]


def bgr(rgb: tuple[float, float, float]) -> BGR:
    """An overlay colour (RGB, 0..1) as an OpenCV BGR triple."""
    r, g, b = (round(255 * c) for c in rgb)
    return (b, g, r)


OUTLINE: BGR = bgr(OUTLINE_RGB)
UNPUBLISHED: BGR = bgr(UNPUBLISHED_RGB)
AXES: tuple[BGR, BGR, BGR] = (bgr(AXIS_RGB[0]), bgr(AXIS_RGB[1]), bgr(AXIS_RGB[2]))
TEXT: BGR = (255, 255, 255)
FONT = cv2.FONT_HERSHEY_SIMPLEX
_SHIFT = 4  # sub-pixel bits of cv2's line drawing
_ONE = 1 << _SHIFT


def ascii_text(text: str) -> str:
    """``text`` as the Hershey fonts can draw it: ``·`` as ``|``, ``°`` as ``deg``, other
    non-ASCII characters as ``?``."""
    text = text.replace("·", "|").replace("°", " deg")
    return text.encode("ascii", "replace").decode("ascii")


Scale = float | tuple[float, float]


def scaled_px(px: FloatArray, scale: Scale) -> FloatArray:
    """Source pixel coordinates in an image resized by ``scale`` (one factor, or x and y
    factors; see the module docstring)."""
    return (np.asarray(px, dtype=np.float64) + 0.5) * np.asarray(scale, dtype=np.float64) - 0.5


def as_bgr(image: NDArray[Any]) -> Image:
    """A BGR uint8 copy of a colour or grey image (16-bit shifted to 8 bits)."""
    img = np.asarray(image)
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    if img.ndim == 2:
        return np.asarray(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR), dtype=np.uint8)
    return np.ascontiguousarray(img, dtype=np.uint8).copy()


def ir_shown(result: PairResult, overlay: ImageOverlay) -> tuple[Image, str]:
    """The IR image to show, and the state line to draw on it.

    The image the detector searched (``PairResult.ir_seen``), its tone map named
    in the state line (``emitter off · tone map: percentile 1-99.99 %``). When IR
    detection was skipped for the pair, the raw image through the default tone
    map (percentile for 16-bit, none for 8-bit), and the state line says both
    (``emitter on · IR detection skipped · shown with tone map: none``).

    A raw image of one value (a sensor that sent zeros, or saturated through) looks
    like any black or white picture after a tone map: the state line then ends with
    ``raw IR all 0`` (or ``all 65535``), so the picture is not taken for a dark room.
    """
    state = overlay.state
    raw = result.pair.ir.image
    lo, hi = int(raw.min()), int(raw.max())
    constant = f"raw IR all {lo}" if lo == hi else ""
    if result.ir_seen is not None:
        seen_as = result.ir_seen_as
        if seen_as and state.endswith(seen_as):
            state = state[: len(state) - len(seen_as)] + f"tone map: {seen_as}"
        return result.ir_seen, " · ".join(s for s in (state, constant) if s)
    cfg = ToneMapConfig()
    shown = f"shown with tone map: {describe_tone_map(cfg, raw.dtype)}"
    return tone_map(raw, cfg), " · ".join(s for s in (state, shown, constant) if s)


def _pts(px: FloatArray, scale: Scale) -> NDArray[np.int32]:
    fixed = np.round(scaled_px(px, scale) * _ONE)
    return fixed.astype(np.int32).reshape(-1, 1, 2)


def clip_segment(
    p0: FloatArray, p1: FloatArray, width: int, height: int, margin: float = 8.0
) -> tuple[FloatArray, FloatArray] | None:
    """The part of the segment ``p0``-``p1`` inside the image grown by ``margin`` pixels on
    every side (Liang-Barsky), or None when none of it is, or an end is not finite."""
    a, b = np.asarray(p0, dtype=np.float64), np.asarray(p1, dtype=np.float64)
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        return None
    d = b - a
    t0, t1 = 0.0, 1.0
    lo, hi = -margin, np.array([width - 1 + margin, height - 1 + margin])
    for k in (0, 1):
        for p, q in ((-d[k], a[k] - lo), (d[k], hi[k] - a[k])):
            if p == 0.0:
                if q < 0.0:
                    return None  # parallel to this edge and outside it
                continue
            t = q / p
            if p < 0.0:
                t0 = max(t0, t)
            else:
                t1 = min(t1, t)
    if t0 > t1:
        return None
    return a + t0 * d, a + t1 * d


def text_size(text: str, font_scale: float, thickness: int = 1) -> tuple[int, int, int]:
    """Width, height above the baseline, and depth below it, of ``text`` in pixels."""
    (w, h), base = cv2.getTextSize(ascii_text(text), FONT, font_scale, thickness)
    return int(w), int(h), int(base)


def font_for(height: int) -> float:
    """The font scale for text in a tile or panel ``height`` pixels tall: 0.5 at 270 px
    (a 480-wide 16:9 tile), between 0.35 and 0.6."""
    return float(np.clip(height / 540.0, 0.35, 0.6))


def put_text(
    image: Image,
    text: str,
    org: tuple[int, int],
    font_scale: float = 0.5,
    color: BGR = TEXT,
    shadow: bool = True,
) -> None:
    """``text`` with its baseline's left end at ``org``; with ``shadow``, on a darkened box
    (the image under it at 40 %) so it reads on any background."""
    t = ascii_text(text)
    if shadow:
        w, h, depth = text_size(t, font_scale)
        x0, y0 = max(0, org[0] - 2), max(0, org[1] - h - 2)
        x1, y1 = min(image.shape[1], org[0] + w + 2), min(image.shape[0], org[1] + depth)
        if x1 > x0 and y1 > y0:
            box = image[y0:y1, x0:x1]
            box[:] = (box.astype(np.uint16) * 2 // 5).astype(np.uint8)
    cv2.putText(image, t, org, FONT, font_scale, color, 1, cv2.LINE_AA)


def draw_overlay(
    image: Image,
    overlay: ImageOverlay,
    scale: Scale = 1.0,
    state: str | None = None,
    thickness: int = 2,
) -> Image:
    """Draw ``overlay`` on ``image`` (in place; also returned).

    ``image`` is the overlay's image resized by ``scale``. Drawn in this order,
    each over the ones before: the state line at the top-left of the image
    (``state``, else the overlay's own), each marker's label just above its
    top-left corner (or its projected origin), the pose axes (z, y, x), and
    last each marker's outline (green when published, orange when detected but
    not published): the geometry goes over the words, and nothing covers the
    pixels of a detected corner.
    """
    font = font_for(image.shape[0])
    state = overlay.state if state is None else state
    if state:
        _, h, _ = text_size(state, font)
        put_text(image, state, (6, 6 + h), font)
    height, width = image.shape[:2]
    for m in overlay.markers:
        x, y = scaled_px(m.anchor_px, scale)
        if not (-width <= x <= 2 * width and -height <= y <= 2 * height):
            continue  # not finite, or far off the image: nothing of the label would show
        w, h, depth = text_size(m.label, font)
        # Above the anchor; below it when that would be off the top (a marker at the top
        # edge), and moved in from the right edge, so a label is never drawn off the image.
        left = max(2, min(round(x), width - w - 2))
        base = round(y) - thickness - depth - 4
        if base - h < 0:
            base = round(y) + thickness + h + 4
        put_text(image, m.label, (left, base), font)
    for m in overlay.markers:
        if m.axes_px is None:
            continue
        axes = scaled_px(m.axes_px, scale)
        for axis in (3, 2, 1):
            seg = clip_segment(axes[0], axes[axis], width, height)
            if seg is None:
                continue
            a, b = _pts(np.asarray(seg), 1.0)
            cv2.line(image, a[0], b[0], AXES[axis - 1], thickness, cv2.LINE_8, _SHIFT)
    for m in overlay.markers:
        if m.corners_px is not None and np.all(np.isfinite(m.corners_px)):
            colour = OUTLINE if m.published else UNPUBLISHED
            cv2.polylines(
                image, [_pts(m.corners_px, scale)], True, colour, thickness, cv2.LINE_8, _SHIFT
            )
    return image


def annotated(
    image: NDArray[Any], overlay: ImageOverlay, height: int, state: str | None = None
) -> Image:
    """``image`` resized to ``height`` rows (aspect kept), as BGR, with ``overlay`` drawn
    (and ``state`` as its state line, when given)."""
    src = as_bgr(image)
    scale = height / src.shape[0]
    width = max(1, round(src.shape[1] * scale))
    interp = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
    tile = np.asarray(cv2.resize(src, (width, height), interpolation=interp), dtype=np.uint8)
    # The width was rounded: x and y scale by slightly different factors.
    return draw_overlay(tile, overlay, (width / src.shape[1], scale), state)
