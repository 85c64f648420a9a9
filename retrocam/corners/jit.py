"""Compiling the corner refinement's loops with numba, and where their compiled code is kept.

The loops (imaging_kernels.py, edge_kernels.py, shift_kernels.py) run once per
pair and stream, on a few hundred sample points per marker, where numpy's
per-call overhead (a few microseconds per operation, a few hundred operations)
would cost a millisecond or more per marker; compiled, a lone marker takes
tens of microseconds. They release the GIL, so the colour and IR halves of a
pair refine in parallel.
"""

from __future__ import annotations

import logging
import os
import tempfile
import threading
import time
from pathlib import Path

import numba
import numpy as np

log = logging.getLogger(__name__)


def _cache_dir() -> str | None:
    """Where numba keeps the compiled kernels when it cannot keep them beside this module.

    numba caches in ``__pycache__`` next to the source, or under the user's cache
    directory; an installation that is read-only to a service user without a home
    (``systemd/retrocam.service``) has neither, and numba would refuse to import
    the module at all. Then: ``$CACHE_DIRECTORY`` (systemd's ``CacheDirectory=``),
    ``$XDG_CACHE_HOME`` or ``~/.cache``, else the temporary directory.
    """
    if getattr(numba.config, "CACHE_DIR", "") or os.access(Path(__file__).parent, os.W_OK):
        return None
    candidates = [os.environ.get("CACHE_DIRECTORY", "").split(":")[0]]
    candidates.append(os.environ.get("XDG_CACHE_HOME", ""))
    candidates.append(str(Path.home() / ".cache") if Path.home().is_dir() else "")
    for base in filter(None, candidates):
        if os.access(base, os.W_OK):
            return str(Path(base) / "retrocam-numba")
    return str(Path(tempfile.gettempdir()) / f"retrocam-numba-{os.getuid()}")


_CACHE = _cache_dir()
if _CACHE is not None:
    # Read by numba when a cached function is first compiled or loaded (its config
    # attributes are made at run time, hence setattr).
    setattr(numba.config, "CACHE_DIR", _CACHE)  # noqa: B010

#: Every kernel: compiled on first call, cached on disk, without the GIL.
jit = numba.njit(cache=True, nogil=True, fastmath=False)


def warm_up() -> None:
    """Compile (or load from the cache) every kernel for the image types detection reads.

    Once per process; ``MarkerDetector`` calls it when it is built for the ``edges``
    refinement, so that the daemon does it before it reports ready and the first
    pair does not wait for the compiler (seconds on first use; about half a second
    from the cache).

    Only the types frames hold are prepared: uint8 (colour's grey, D435 IR) and
    uint16 (Kinect IR). float32, which only a caller passing float images reaches,
    is compiled or loaded on its first call; preparing it here cost every start
    0.06 s of CPU. Of what start-up pays for the kernels, importing numba (0.2-0.45
    s) and its first load from the cache (0.35-0.43 s, numba setting up its
    compiler's registries, which happens once whatever is loaded) are numba's own;
    each further type costs 0.06 s.
    """
    global _warm  # noqa: PLW0603 - once per process
    with _WARM_LOCK:
        if _warm:
            return
        from .imaging_kernels import to_image_points
        from .lens import LENS_EQUIDISTANT
        from .refine import refine_edges

        started = time.monotonic()
        quad = np.array([[[8.0, 8.0], [24.0, 8.0], [24.0, 24.0], [8.0, 24.0]]])
        cells = np.zeros((1, 6, 6), dtype=np.bool_)
        cells[0, 2:4, 2:4] = True
        K = np.array([[100.0, 0.0, 16.0], [0.0, 100.0, 16.0], [0.0, 0.0, 1.0]])
        for dtype in (np.uint8, np.uint16):
            img = np.full((32, 32), 200, dtype=dtype)
            img[8:24, 8:24] = 20
            refine_edges(img, quad, 6, gamma=2.2, bits=cells)
        to_image_points(quad[0], K, np.zeros(8), LENS_EQUIDISTANT)
        _warm = True
        took = time.monotonic() - started
        if took > 2.0:
            log.info("corner refinement compiled in %.0f s (once; numba caches it)", took)


_warm = False
_WARM_LOCK = threading.Lock()
