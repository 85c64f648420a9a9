"""Where ``retrocam view`` writes: checked before the recording is read.

``writable_file``: a file can be created or replaced there. ``outside_recording``:
it is not the recording, nor inside a rosbag2 directory being viewed.
``sheet_path``: ``-o``, or the default name (``REC-sheet.png``), in the current
directory or the directory ``-o`` names.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from ..errors import ConfigError


def writable_file(path: Path, what: str) -> Path:
    """``path`` if a file can be created or replaced there.

    Raises:
        ConfigError: a directory, a missing directory, or no permission.
    """
    if path.is_dir():
        raise ConfigError(f"{what} {path}: is a directory")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise ConfigError(f"{what} {path}: no such directory {str(parent)!r}")
    if not os.access(parent, os.W_OK | os.X_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise ConfigError(f"{what} {path}: permission denied")
    return path


def outside_recording(path: Path, recording: Path, what: str) -> Path:
    """``path`` unless it is the recording or lies inside a recording directory: a
    rosbag2 directory (it holds ``metadata.yaml``), given as the recording or as the
    directory of the storage file given. A sheet written there would become part of
    the bag.

    Raises:
        ConfigError: it is, or does.
    """
    target, source = path.resolve(), recording.resolve()
    if target == source:
        raise ConfigError(f"{what} {path}: is the recording; choose another name")
    for bag in (recording, recording.parent):
        if (bag / "metadata.yaml").is_file() and bag.resolve() in target.parents:
            msg = f"{what} {path}: is inside the recording {bag}; write elsewhere"
            raise ConfigError(msg)
    return path


def sheet_path(args: argparse.Namespace) -> Path:
    """``-o``; without it (or when it names a directory) ``REC-sheet.png`` (``d435.mcap``:
    ``d435-sheet.png``) in the current directory (or that one)."""
    out = args.output
    if out is None or out.is_dir():
        name = Path(args.path).name
        for suffix in (".mcap", ".db3", ".bag"):
            name = name.removesuffix(suffix)
        default = Path(f"{name or 'recording'}-sheet.png")
        return default if out is None else out / default
    if out.suffix.lower() != ".png":
        raise ConfigError(f"-o {out}: the sheet is a PNG; name it .png")
    return Path(out)
