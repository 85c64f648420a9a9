"""Recognising recordings written by the RealSense SDK (realsense-viewer, ``rs.recorder``).

The SDK writes its own topic layout (``/device_0/sensor_1/Color_0/image/data``,
``/file_version``), as ROS 1 ``.bag`` files (SDK before 2.58) or ROS 2
``.db3`` SQLite bags (2.58 and later). Such files are played back through the
SDK, which knows that layout, rather than by retrocam's own reader, which
reads realsense-ros and retrocam recordings. The check reads only topic names.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path

_SDK_PREFIX = "/device_0/"


def _db3_topics(path: Path) -> list[str]:
    uri = f"{path.resolve().as_uri()}?mode=ro"
    try:
        with sqlite3.connect(uri, uri=True) as db:
            return [row[0] for row in db.execute("SELECT name FROM topics")]
    except sqlite3.Error:
        return []


def _bag_topics(path: Path) -> list[str]:
    from rosbags.rosbag1 import Reader, ReaderError

    try:
        with Reader(path) as reader:
            return [c.topic for c in reader.connections]
    except (ReaderError, OSError):
        return []


def is_realsense_sdk_recording(path: str | Path) -> bool:
    """True when ``path`` is a ``.bag`` or ``.db3`` file in the RealSense SDK's own layout."""
    p = Path(path)
    if not p.is_file():
        return False
    with p.open("rb") as f:
        head = f.read(16)
    if head.startswith(b"SQLite format 3"):
        topics = _db3_topics(p)
    elif head.startswith(b"#ROSBAG V2.0"):
        topics = _bag_topics(p)
    else:
        return False
    return any(t.startswith(_SDK_PREFIX) for t in topics)
