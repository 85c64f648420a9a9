"""Recordings: rosbag2/MCAP files of frame pairs in standard ROS 2 messages, via rosbags.

retrocam writes its own recordings (``RecordingWriter``) and reads its own and
other tools' bags (``RecordingReader``): rosbag2 (.mcap, .db3, directories) and
ROS 1 .bag, with raw or compressed images.
"""

from .reader import RecordingReader
from .writer import RecordingWriter, WriterOptions

__all__ = ["RecordingReader", "RecordingWriter", "WriterOptions"]
