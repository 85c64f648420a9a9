"""numpy on a few numbers without giving up the interpreter lock.

Some numpy calls give up the interpreter lock (the GIL) however small their
arrays are: ``ndarray.dot`` (and so ``np.linalg.norm`` of a vector, which is
``sqrt(x.dot(x))``), indexing of a 2-D or larger array with an index array or
a mask (``quads[keep]``, and assigning to it), ``take``, ``compress`` and
``argsort``. Alone that costs nothing. Beside other busy Python threads (the
daemon's detection workers, camera readers and outputs) each such call lets
another thread in, waits for the lock back, and then costs 5-10x its CPU and
hundreds of microseconds of wall time on the 2-core VM of
docs/performance-and-accuracy.md ("The interpreter lock given up by small
numpy calls"). The per-pair code uses these instead. Calls on whole images,
which do real work while the lock is given up, are left as they are.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray


def norm(v: ArrayLike) -> float:
    """The Euclidean length of real ``v`` (a matrix's Frobenius norm), in float64: the
    same bits as ``np.linalg.norm`` of float64 input. ``a @ a`` is numpy's matmul, which
    keeps the lock. (Not for complex numbers; float32 input is measured in float64.)"""
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    return math.sqrt(float(a @ a))


def rows(a: NDArray[Any], index: Sequence[int]) -> NDArray[Any]:
    """``a[index]`` for row numbers (a list, or a 1-D array of them), as a new array: the
    rows stacked. A mask is refused: ``rows(a, np.flatnonzero(mask).tolist())``."""
    picked = list(index)
    if any(isinstance(k, bool | np.bool_) for k in picked):
        msg = "rows takes row numbers, not a mask"
        raise TypeError(msg)
    if not picked:
        return np.empty((0, *a.shape[1:]), dtype=a.dtype)
    return np.stack([a[k] for k in picked])
