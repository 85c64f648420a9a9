"""Compiling the corner refinement's loops with numba, and where their compiled code is kept.

The loops (imaging_kernels.py, edge_kernels.py, shift_kernels.py) run once per
pair and stream, on a few hundred sample points per marker, where numpy's
per-call overhead (a few microseconds per operation, a few hundred operations)
would cost a millisecond or more per marker; compiled, a lone marker takes
tens of microseconds. They release the GIL, so the colour and IR halves of a
pair refine in parallel.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numba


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
