"""Files ``retrocam view`` writes appear whole under their name, or not at all.

A sheet or a video is first written to a hidden file beside it
(``.NAME.partial.EXT``, the extension kept because OpenCV picks the container
by it), and renamed over the final name only when it is complete. A full
disk, a signal while writing or a crash therefore never leaves a half-written
PNG or a video without its index under the name the user asked for; an
existing file of that name is replaced only by a complete one.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path


def partial_path(path: Path) -> Path:
    """Where ``path`` is written before it is complete: ``dir/.NAME.partial.EXT``."""
    path = Path(path)
    return path.with_name(f".{path.stem}.partial{path.suffix}")


def discard(path: Path) -> None:
    """Remove a partial file, if there is one."""
    with contextlib.suppress(FileNotFoundError):
        Path(path).unlink()


def publish(partial: Path, path: Path) -> None:
    """Rename the complete ``partial`` over ``path`` (atomic on one filesystem)."""
    os.replace(partial, path)


def write_whole(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a partial file; on any failure (or interrupt)
    the partial file is removed and ``path`` is left as it was.

    Raises:
        OSError: the data could not be written (the disk is full, no permission).
    """
    partial = partial_path(path)
    try:
        with open(partial, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        publish(partial, path)
    except BaseException:
        discard(partial)
        raise
