"""Turn raw IR images into the 8-bit images the ArUco detector works on.

Two problems are handled here:

- **16-bit amplitude** (Kinect V2 GRAY16). The useful range is a small part of
  0..65535 and moves with distance, so a fixed scale is wrong for most scenes.
  Saturated pixels (libfreenect2 writes 65535; retroreflective foil saturates at
  short range) always map to white, which is what they are: the marker's white
  bits. They are kept in the range estimate on purpose: leaving them out lets
  the marker's diffuse black bits (brighter than the background at 0.5 m)
  become the top percentile and turn white too, which halves the contrast the
  detector needs.
- **Projector dots** (D435 with its emitter on). A grey-scale morphological
  opening removes bright features smaller than its kernel and keeps the much
  larger marker modules.

Tone-map methods (``ToneMapConfig.method``):

- ``auto``: ``percentile`` for 16-bit images, ``none`` for 8-bit images.
- ``none``: 8-bit images pass through; 16-bit images are shifted right by 8 bits.
- ``percentile``: the ``low_percentile``..``high_percentile`` range of all
  pixels is stretched to 0..255, then ``gamma`` is applied. The high point
  defaults to the 99.99th percentile so that it lies on the marker's white
  bits even when the marker covers 0.2% of the image (15 cm at 2.5 m on a
  Kinect): a white point in the background would clip the white bits, and
  clipping a blurred edge moves it outwards, shrinking the black square and
  biasing distances. Measured on simulated Kinect IR (15 cm marker, 5 poses
  each): at 1.5 m the distance error fell from up to 3.5% to 1.7%, and at 2 m
  from 5 of 5 markers missed to none, moving from the 99.5th to the 99.99th.
- ``kinect_sdk``: the Kinect SDK's display mapping ``v / (65535 * 0.24)``,
  clamped to [0.01, 1], times 255.
- ``linear``: ``v / max_value``, clamped to [0, 1], times 255, then ``gamma``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from .schema import check, in_range, positive

ToneMapMethod = Literal["auto", "none", "percentile", "kinect_sdk", "linear"]

#: The Kinect SDK's IR display scale: values above 24% of full range show as white.
KINECT_SDK_SCALE = 0.24


@dataclass(frozen=True)
class ToneMapConfig:
    """How an IR image becomes 8-bit."""

    method: ToneMapMethod = field(
        default="auto",
        metadata={
            "doc": "auto (percentile for 16-bit, none for 8-bit), none, percentile, linear, "
            "kinect_sdk"
        },
    )
    low_percentile: float = field(
        default=1.0,
        metadata={**check(in_range(0, 100)), "doc": "percentile: this share of pixels turns black"},
    )
    high_percentile: float = field(
        default=99.99,
        metadata={**check(in_range(0, 100)), "doc": "percentile: the value here turns white"},
    )
    gamma: float = field(
        default=1.0,
        metadata={**check(positive), "doc": "percentile and linear: gamma after scaling"},
    )
    max_value: int = field(
        default=65535, metadata={**check(positive), "doc": "linear: the value that turns white"}
    )
    saturation_value: int = field(
        default=65535,
        metadata={**check(positive), "doc": "16-bit values at or above this are saturated (white)"},
    )

    def __post_init__(self) -> None:
        if self.low_percentile >= self.high_percentile:
            msg = "low_percentile must be below high_percentile"
            raise ValueError(msg)


def tone_map(image: NDArray[Any], cfg: ToneMapConfig | None = None) -> NDArray[np.uint8]:
    """An 8-bit version of a uint8 or uint16 IR image, following ``cfg``."""
    cfg = cfg or ToneMapConfig()
    method = cfg.method
    if method == "auto":
        method = "percentile" if image.dtype == np.uint16 else "none"
    if method == "none":
        if image.dtype == np.uint8:
            return image
        return (image >> 8).astype(np.uint8)
    if method == "percentile" and image.dtype == np.uint16 and image.ndim == 2 and cfg.gamma == 1.0:
        return _percentile_u16(image, cfg)
    data = image.astype(np.float32)
    if method == "kinect_sdk":
        full = 65535.0 if image.dtype == np.uint16 else 255.0
        out = np.clip(data / (full * KINECT_SDK_SCALE), 0.01, 1.0)
        return _to_u8(out, 1.0)
    if method == "linear":
        out = np.clip(data / float(cfg.max_value), 0.0, 1.0)
        return _to_u8(out, cfg.gamma)
    return _percentile(image, data, cfg)


def _percentile(
    image: NDArray[Any], data: NDArray[np.float32], cfg: ToneMapConfig
) -> NDArray[np.uint8]:
    """The ``percentile`` method in numpy (``data``: ``image`` as float32)."""
    saturated = image >= (cfg.saturation_value if image.dtype == np.uint16 else 255)
    lo, hi = histogram_percentiles(image, (cfg.low_percentile, cfg.high_percentile))
    hi = max(float(hi), float(lo) + 1.0)
    out = np.clip((data - float(lo)) / (hi - float(lo)), 0.0, 1.0)
    out[saturated] = 1.0
    return _to_u8(out, cfg.gamma)


def _percentile_u16(image: NDArray[np.uint16], cfg: ToneMapConfig) -> NDArray[np.uint8]:
    """The ``percentile`` method on a 16-bit image at gamma 1, by the compiled kernel
    (``corners/tone_kernels.py``): the numpy form's numbers in one pass to count and
    one to map (imported here: the kernels' package is not needed to import this one)."""
    from .corners.aot import read_only, tone_kernel

    src = read_only(image, np.uint16)
    out = np.empty(src.shape, np.uint8)
    # Any saturation value above 65535 saturates nothing (and fits the kernel's integer);
    # one given in code as a float saturates the whole values at or above it.
    saturation = min(math.ceil(cfg.saturation_value), 65536)
    tone_kernel()(src, float(cfg.low_percentile), float(cfg.high_percentile), saturation, out)
    return out


def describe_tone_map(cfg: ToneMapConfig, dtype: Any) -> str:
    """The tone map ``tone_map(image of dtype, cfg)`` applies, in words (``percentile
    1-99.99 %``, ``none``, ``16-bit >> 8``), for viewers that show the mapped image."""
    method = cfg.method
    if method == "auto":
        method = "percentile" if np.dtype(dtype) == np.uint16 else "none"
    gamma = f", gamma {cfg.gamma:g}" if cfg.gamma != 1.0 else ""
    if method == "none":
        return "none" if np.dtype(dtype) == np.uint8 else "16-bit >> 8"
    if method == "percentile":
        return f"percentile {cfg.low_percentile:g}-{cfg.high_percentile:g} %{gamma}"
    if method == "linear":
        return f"linear 0-{cfg.max_value}{gamma}"
    return "kinect_sdk"


def histogram_percentiles(image: NDArray[Any], percents: tuple[float, ...]) -> tuple[float, ...]:
    """Exact percentiles (lower value) of an integer image, from its histogram."""
    counts = np.bincount(image.reshape(-1), minlength=256)
    cumulative = np.cumsum(counts)
    total = int(cumulative[-1])
    return tuple(
        float(np.searchsorted(cumulative, max(1, int(np.ceil(p / 100.0 * total)))))
        for p in percents
    )


def _to_u8(unit: NDArray[np.float32], gamma: float) -> NDArray[np.uint8]:
    if gamma != 1.0:
        unit = np.power(unit, 1.0 / gamma, dtype=np.float32)
    return (unit * 255.0 + 0.5).astype(np.uint8)


@lru_cache(maxsize=8)
def _ellipse(kernel_px: int) -> NDArray[np.uint8]:
    """OpenCV's elliptic structuring element of ``kernel_px``, made once (every OpenCV
    call gives up the interpreter lock, which costs more the busier the other threads)."""
    shape = (kernel_px, kernel_px)
    kernel = np.asarray(cv2.getStructuringElement(cv2.MORPH_ELLIPSE, shape), dtype=np.uint8)
    kernel.setflags(write=False)
    return kernel


def suppress_dots(image: NDArray[np.uint8], kernel_px: int = 3) -> NDArray[np.uint8]:
    """Remove bright dots smaller than ``kernel_px`` (a projector pattern) by grey opening."""
    if kernel_px <= 1:
        return image
    return np.asarray(cv2.morphologyEx(image, cv2.MORPH_OPEN, _ellipse(kernel_px)), dtype=np.uint8)


def dot_fraction(image: NDArray[Any], kernel_px: int = 3, threshold: int = 16) -> float:
    """Fraction of pixels that stand out as small bright dots (a projector pattern), 0..1.

    A grey top-hat (the image minus its opening) keeps only bright features
    smaller than ``kernel_px``; a pixel counts when the top-hat lifts it more
    than ``threshold`` grey levels. Sensor noise of a few levels almost never
    does, so a clean IR frame scores near 0 and a frame lit by the D435's
    projector scores several percent. Backends use it to cross-check the
    per-frame emitter state that metadata reports.
    """
    img8 = tone_map(image) if image.dtype != np.uint8 else image
    # Into an array made here: one OpenCV allocates takes the interpreter lock back once
    # more (retrocam/small_arrays.py).
    tophat = np.empty(img8.shape, np.uint8)
    cv2.morphologyEx(img8, cv2.MORPH_TOPHAT, _ellipse(kernel_px), dst=tophat)
    return float(np.count_nonzero(tophat > threshold)) / tophat.size
