"""The MCAP file under a recording: rosbags' writer with chunk CRCs, chunk compression,
the summary's CRC, and the embedded rosbag2 metadata written right.

``writer.py`` (``RecordingWriter``) decides what goes into a recording; this
module is how its bytes land in the file. rosbags writes 0 for every CRC
("not checked") and compresses no chunk; readers that check (the ``mcap`` CLI,
Foxglove) and ``salvage.py`` can then trust nothing. The metadata rosbags
embeds names the file it wrote (``NAME.mcap.partial.mcap`` while recording)
and ``rosbags`` as the distribution; the finished file's name and
``$ROS_DISTRO`` go in instead.
"""

from __future__ import annotations

import os
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

from rosbags.rosbag2.storage_mcap import McapWriter

ChunkCompression = Literal["zstd", "lz4", "none"]
CHUNK_COMPRESSIONS: tuple[ChunkCompression, ...] = ("zstd", "lz4", "none")

#: zstd's level for chunks. On 20 raw D435 pairs (bench/recording_size.py, docs/recordings.md)
#: level 1 made 17.8 MB of 63.5 MB for 7 ms of CPU per pair, level 3 16.9 MB for 21 ms.
ZSTD_LEVEL = 1


def _compressor(kind: ChunkCompression) -> tuple[str, Callable[[bytes], bytes]]:
    """MCAP's name of the chunk compression and the function that compresses a chunk."""
    if kind == "zstd":
        import zstandard

        return "zstd", zstandard.ZstdCompressor(level=ZSTD_LEVEL).compress
    if kind == "lz4":
        import lz4.frame  # type: ignore[import-untyped]

        return "lz4", lz4.frame.compress
    return "", bytes


def rosbag2_metadata(text: str, file_name: str | None, ros_distro: str) -> str:
    """rosbag2 metadata YAML (``metadata.yaml`` or the MCAP record's) naming ``file_name``
    (None: as it is) with ``ros_distro``."""
    import yaml  # here: only a recording written imports PyYAML

    data = yaml.safe_load(text)
    info = data.get("rosbag2_bagfile_information", data)
    if file_name is not None:
        info["relative_file_paths"] = [file_name]
        for entry in info.get("files") or []:
            entry["path"] = file_name
    info["ros_distro"] = ros_distro
    return str(yaml.safe_dump(data, default_flow_style=False, sort_keys=False))


def ros_distro() -> str:
    """The ``ros_distro`` recordings store: ``$ROS_DISTRO``, or empty when it is unset.

    Stored as it is, however odd (YAML quotes it), except that bytes that are not
    UTF-8 become U+FFFD: Python hands them over as lone surrogates, which YAML
    would write as escapes that decode to no valid text in other readers.
    """
    raw = os.environ.get("ROS_DISTRO", "")
    text = raw.encode("utf-8", "surrogateescape").decode("utf-8", "replace")
    return text.strip()


class _CrcMcapWriter(McapWriter):
    """rosbags' MCAP writer, storing each chunk's CRC (rosbags writes 0: "not checked"),
    compressing chunks as ``use_compression`` says and writing the metadata right."""

    #: Called once a chunk has been handed to the operating system.
    on_chunk: Any = None
    #: The name of the finished file, for the embedded rosbag2 metadata (None: as rosbags has it).
    final_name: str | None = None
    #: The file's length after the last chunk written (compressed, as on disk).
    file_bytes = 0

    def use_compression(self, kind: ChunkCompression) -> None:
        """Compress every chunk from now on with ``kind``."""
        self.compression, self.compressor = _compressor(kind)

    #: A pair is being written: rosbags' own close at 1 MiB waits for its end (``finish_pair``).
    hold = False

    def close_chunk(self) -> None:
        if self.hold:
            return
        data = self.chunk.bio.getbuffer()
        crc = zlib.crc32(data)  # (a CRC of 0 reads as "not checked": one chunk in 2**32)
        del data
        start = self.bio.tell()
        super().close_chunk()
        end = self.bio.tell()
        self.file_bytes = end
        # The chunk record: opcode, length, start time, end time, uncompressed size, then CRC.
        self.bio.seek(start + 1 + 8 + 24)
        self.bio.write(crc.to_bytes(4, "little"))
        self.bio.seek(end)
        self.bio.flush()
        if self.on_chunk is not None:
            self.on_chunk()

    def close(self, version: int, metadata: str) -> None:
        super().close(version, rosbag2_metadata(metadata, self.final_name, ros_distro()).strip())
        _store_summary_crc(self.path)


def _store_summary_crc(path: Path) -> None:
    """Fill in the footer's summary CRC (rosbags writes 0), so a reader can trust the summary."""
    with path.open("r+b") as fh:
        fh.seek(-8 - 29, 2)
        footer = fh.tell()
        record = fh.read(29)
        summary_start = int.from_bytes(record[9:17], "little")
        if record[0] != 0x02 or not 0 < summary_start < footer:
            return
        fh.seek(summary_start)
        # The summary through the footer's fields before the CRC (opcode and length included).
        crc = zlib.crc32(fh.read(footer - summary_start) + record[:25])
        fh.seek(footer + 25)
        fh.write(crc.to_bytes(4, "little"))
