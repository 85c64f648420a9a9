"""The image each stream shows in the live view, scaled and JPEG-encoded.

- **colour**: the colour image as captured (BGR).
- **IR**: the 8-bit image the IR detector searched (``PairResult.ir_seen``:
  16-bit Kinect IR tone-mapped, projector dots removed), so the view shows
  what detection saw and raw 16-bit IR does not look black. When IR detection
  was skipped for a pair there is no such image; the raw IR is then tone-mapped
  with the detector's default (``ir_preprocess.ToneMapConfig()``: percentile
  for 16-bit, as is for 8-bit) and the overlay's state line says it was skipped
  and which map was used (``shown_as``). A raw IR image of one value is named
  on the state line (``raw IR all 0``), as ``retrocam view`` does.

Scaling: ``image_scale`` first, then down to ``max_width`` if still wider, by
area averaging. Annotations are given in the sent image's pixels, so they are
scaled by the same per-axis ratios (``ShownImage.scale``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
from numpy.typing import NDArray

from ..ir_preprocess import ToneMapConfig, describe_tone_map, tone_map

if TYPE_CHECKING:
    from ..result import PairResult
    from ..view.overlay import Stream


@dataclass(frozen=True, eq=False)
class ShownImage:
    """One stream's image as it is sent.

    Attributes:
        image: the (scaled) 8-bit image, BGR or grey.
        scale: (sx, sy), sent pixels per original pixel along x and y.
        shown_as: for IR, how it was made when it is not the detector's image
            (``shown as percentile 1-99.99 %``) and ``raw IR all <value>`` for a raw
            image of one value, for the state line; else empty.
    """

    image: NDArray[np.uint8]
    scale: tuple[float, float]
    shown_as: str = ""


def output_size(width: int, height: int, image_scale: float, max_width: int) -> tuple[int, int]:
    """The sent size of a ``width`` x ``height`` image (at least 1 x 1)."""
    f = float(image_scale)
    if max_width and width * f > max_width:
        f = max_width / width
    return max(1, round(width * f)), max(1, round(height * f))


def source_image(result: PairResult, stream: Stream) -> tuple[NDArray[Any], str]:
    """The unscaled 8-bit image ``stream`` shows, and what the state line adds for IR.

    For IR that is how the image was made when it is not the detector's, and
    ``raw IR all 0`` (or ``all 65535``) when the raw image holds one value: after a
    tone map such an image is plain black or white, like a dark room or a blinding
    one, and only the raw values tell a sensor that sent zeros (or saturated
    through) apart from them; ``retrocam view`` says the same.
    """
    if stream == "color":
        return result.pair.color.image, ""
    raw = result.pair.ir.image
    lo, hi = int(raw.min()), int(raw.max())
    constant = f"raw IR all {lo}" if lo == hi else ""
    if result.ir_seen is not None:
        return result.ir_seen, constant
    cfg = ToneMapConfig()
    shown_as = f"shown as {describe_tone_map(cfg, raw.dtype)}"
    return tone_map(raw, cfg), " · ".join(s for s in (shown_as, constant) if s)


def shown_image(
    result: PairResult, stream: Stream, image_scale: float = 1.0, max_width: int = 0
) -> ShownImage:
    """``stream``'s image of ``result``, scaled (see the module docstring)."""
    image, shown_as = source_image(result, stream)
    h, w = image.shape[:2]
    ow, oh = output_size(w, h, image_scale, max_width)
    if (ow, oh) != (w, h):
        image = cv2.resize(image, (ow, oh), interpolation=cv2.INTER_AREA)
    return ShownImage(np.ascontiguousarray(image), (ow / w, oh / h), shown_as)


def encode_jpeg(image: NDArray[np.uint8], quality: int) -> bytes:
    """``image`` (BGR or grey, 8-bit) as JPEG bytes."""
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:  # pragma: no cover - OpenCV encodes every 8-bit image
        msg = f"JPEG encoding failed for an image of shape {image.shape}"
        raise ValueError(msg)
    return buf.tobytes()
