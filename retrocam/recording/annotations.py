"""A pair's overlays as ``foxglove_msgs/ImageAnnotations``, which Foxglove draws on the image.

One message per image (``/<camera>/color/annotations``,
``/<camera>/ir/annotations``), made from ``view.overlay.image_overlay``, so it
shows what every other viewer shows:

- the corners a stream's detector found: a ``LINE_LOOP`` through the four
  corners (green, orange for a marker that was detected but not published);
- the published pose's axes projected into that image: one ``LINE_LIST`` of
  three segments from the origin, red x, green y, blue z (per-segment colours);
- the id and distance (``7 · 1.23 m``) as a ``TextAnnotation`` above the
  detected top-left corner (or the projected origin);
- the IR image's state line (emitter, skipped detection, tone map) in the
  image's top-left corner.

Points are in Foxglove's pixel convention (``overlay.foxglove_pixels``: the
top-left corner of the top-left pixel is the origin). Every annotation is
stamped with the image's header stamp (``ImageOverlay.stamp_ns``), which is
how Foxglove's image panel matches annotations to the image it shows.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..view.overlay import (
    AXIS_RGB,
    OUTLINE_RGB,
    UNPUBLISHED_RGB,
    ImageOverlay,
    MarkerOverlay,
    foxglove_pixels,
)
from .foxglove_msgs import (
    COLOR,
    IMAGE_ANNOTATIONS,
    LINE_LIST,
    LINE_LOOP,
    POINT2,
    POINTS_ANNOTATION,
    TEXT_ANNOTATION,
    writing_store,
)
from .messages import ns_to_time

#: Line thickness (pixels) of outlines and axes.
LINE_PX = 2.0
#: The smallest label height (pixels); larger images get labels of 1/40 of their height.
MIN_FONT_PX = 12.0
_TEXT_RGB = (1.0, 1.0, 1.0)
_TEXT_BACKGROUND = (0.0, 0.0, 0.0, 0.6)
_NONE = (0.0, 0.0, 0.0, 0.0)


def _cls(name: str) -> Any:
    return writing_store().types[name]


def _color(rgb: tuple[float, ...], a: float = 1.0) -> Any:
    rgba = (*rgb, a) if len(rgb) == 3 else rgb
    return _cls(COLOR)(r=float(rgba[0]), g=float(rgba[1]), b=float(rgba[2]), a=float(rgba[3]))


def _points(px: Any) -> list[Any]:
    Point2 = _cls(POINT2)
    return [Point2(x=float(x), y=float(y)) for x, y in foxglove_pixels(px)]


def _lines(stamp: Any, kind: int, px: Any, rgb: tuple[float, ...], colors: list[Any]) -> Any:
    return _cls(POINTS_ANNOTATION)(
        timestamp=stamp,
        type=kind,
        points=_points(px),
        outline_color=_color(rgb),
        outline_colors=colors,
        fill_color=_color(_NONE),
        thickness=LINE_PX,
    )


def _text(stamp: Any, x: float, y: float, text: str, size: float) -> Any:
    return _cls(TEXT_ANNOTATION)(
        timestamp=stamp,
        position=_cls(POINT2)(x=float(x), y=float(y)),
        text=text,
        font_size=float(size),
        text_color=_color(_TEXT_RGB),
        background_color=_color(_TEXT_BACKGROUND),
    )


def font_px(overlay: ImageOverlay) -> float:
    """The label height for an image of this size."""
    return max(MIN_FONT_PX, round(overlay.height / 40.0))


def _marker(stamp: Any, m: MarkerOverlay, font: float) -> tuple[list[Any], Any]:
    shapes = []
    if m.corners_px is not None:
        rgb = OUTLINE_RGB if m.published else UNPUBLISHED_RGB
        shapes.append(_lines(stamp, LINE_LOOP, m.corners_px, rgb, []))
    if m.axes_px is not None:
        o, x, y, z = np.asarray(m.axes_px, dtype=np.float64)
        segments = np.array([o, x, o, y, o, z])
        shapes.append(
            _lines(stamp, LINE_LIST, segments, AXIS_RGB[0], [_color(c) for c in AXIS_RGB])
        )
    # The label's position is its bottom-left corner: just above the anchor.
    ax, ay = foxglove_pixels(m.anchor_px)
    label = _text(stamp, ax, ay - 0.5 * font, m.label, font)
    return shapes, label


def image_annotations(overlay: ImageOverlay) -> Any:
    """The ``ImageAnnotations`` of one image (see the module docstring)."""
    stamp = ns_to_time(overlay.stamp_ns)
    font = font_px(overlay)
    shapes: list[Any] = []
    texts: list[Any] = []
    for m in overlay.markers:
        drawn, label = _marker(stamp, m, font)
        shapes.extend(drawn)
        texts.append(label)
    if overlay.state:
        texts.append(_text(stamp, 0.5 * font, 1.5 * font, overlay.state, font))
    return _cls(IMAGE_ANNOTATIONS)(circles=[], points=shapes, texts=texts)
