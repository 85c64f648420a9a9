"""The 16-bit IR tone map, compiled: ``ir_preprocess.tone_map``'s ``percentile`` method.

A Kinect V2 IR frame (512x424 GRAY16) becomes 8-bit on every pair. In numpy
that is a histogram (``np.bincount``, which first widens every pixel to a
64-bit integer), its cumulative sum, and six passes over the image with a
temporary array each (to float32, shift, scale, clip, the saturated pixels,
back to 8 bits): 0.6-0.9 ms a frame, half of it the histogram. Here it is
one pass to count and one to map.

The arithmetic is numpy's, in its order and precision (``tests/test_ir_preprocess.py``
holds the two equal to the bit): the percentiles are the lower values at the
same ranks, the mapping is in float32 as numpy computes a float32 array with
Python floats (the scalars rounded to float32 first), and the 8-bit value is
the truncation of ``unit * 255 + 0.5``, each step rounded to float32 on its own.
Only ``gamma`` 1 is here; another gamma keeps the numpy form (its float32 power
is numpy's own).

``studio_luma`` is the D435's colour taken as grey (``backends/realsense``): the
luma bytes of a YUYV image through a 256-entry table, in one pass. OpenCV took
three (the luma out of YUYV, a saturating subtract, a scale): 0.69 against 0.38
ms for 1280x720 on the 2-core VM.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import jit


@jit
def _rank_value(counts, total, percent):  # type: ignore[no-untyped-def]
    """The lower value at ``percent`` of ``total`` counted pixels: the first value whose
    cumulative count reaches ``max(1, ceil(percent / 100 * total))``."""
    k = max(1, math.ceil(percent / 100.0 * total))
    acc = 0
    for v in range(counts.shape[0]):
        acc += counts[v]
        if acc >= k:
            return v
    return counts.shape[0]


@jit
def percentile_u16(img, low_percent, high_percent, saturation, out):  # type: ignore[no-untyped-def]
    """``out`` (uint8, ``img``'s shape): ``img`` (uint16) with its ``low_percent`` ..
    ``high_percent`` range stretched to 0..255 and the pixels at or above
    ``saturation`` white."""
    h, w = img.shape
    counts = np.zeros(65536, np.int64)
    for i in range(h):
        for j in range(w):
            counts[img[i, j]] += 1
    total = h * w
    lo = float(_rank_value(counts, total, low_percent))
    hi = max(float(_rank_value(counts, total, high_percent)), lo + 1.0)
    lo32 = np.float32(lo)
    span32 = np.float32(hi - lo)
    zero = np.float32(0.0)
    one = np.float32(1.0)
    scale = np.float32(255.0)
    half = np.float32(0.5)
    for i in range(h):
        for j in range(w):
            v = img[i, j]
            if v >= saturation:
                unit = one
            else:
                unit = (np.float32(v) - lo32) / span32
                if unit < zero:
                    unit = zero
                elif unit > one:
                    unit = one
            out[i, j] = np.uint8(unit * scale + half)


@jit
def studio_luma(yuyv, table, out):  # type: ignore[no-untyped-def]
    """``out`` (uint8, H x W): ``table`` (256 uint8) of each pixel's luma byte, the
    first of its two in ``yuyv`` (uint8, H x W x 2: Y0 U Y1 V)."""
    h, w = out.shape
    for i in range(h):
        for j in range(w):
            out[i, j] = table[yuyv[i, j, 0]]
