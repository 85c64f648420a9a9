"""Write retrocam recordings: rosbag2 with MCAP storage, standard ROS 2 messages.

Layout for a camera called ``front``::

    /retrocam/recording            std_msgs/String   JSON: format, version, cameras, scene
    /tf_static                     tf2_msgs/TFMessage  front_color_optical_frame -> front_ir_optical_frame
    /front/color/image_raw         sensor_msgs/Image (or .../image_raw/compressed, CompressedImage)
    /front/color/camera_info       sensor_msgs/CameraInfo
    /front/color/metadata          std_msgs/String   JSON: stamp_ns (device), stamp_source, seq,
                                                     host_stamp_ns (arrival), metadata, truth sizes
    /front/ir/image_raw            sensor_msgs/Image mono8 / mono16 (or /compressed, png)
    /front/ir/camera_info, /front/ir/metadata
    /front/ground_truth            tf2_msgs/TFMessage  colour optical frame -> front/marker_<id>
    /front/markers                 std_msgs/String   the fused result (output contract JSON),
                                                     written by the daemon's record output

Header stamps are host-clock times (``FramePair.host_stamp_ns``, see
``host_time.py``): the colour frame's capture time on the host clock, the IR
frame's that less the pair's skew, so TF lookups and ``ros2 bag play --clock``
agree with the rest of the robot. The device stamps stay in the metadata JSON
(``stamp_ns``), with ``stamp_source`` saying how the header stamp was
obtained. Every message of one pair is logged at the same log time, the pair's
host stamp, which is how replay pairs them back exactly. (Recordings made
before this layout stamped headers with the device time and logged the colour
frame's arrival.) Foxglove opens the files; ``ros2 bag play`` plays them.

Output paths: ``NAME.mcap`` gives one MCAP file; any other path gives a
rosbag2 directory (``metadata.yaml`` + MCAP file), the layout ``ros2 bag``
writes itself.
"""

from __future__ import annotations

import json
import shutil
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.storage_mcap import McapWriter

from .. import __version__
from ..errors import RecordingError
from ..frame_ids import optical_frame
from ..frames import FramePair
from ..schema import check, in_range
from .images import compress_image, image_to_msg
from .messages import camera_info, string_message, tf_message, transform_stamped, typestore

FORMAT_NAME = "retrocam-recording"
FORMAT_VERSION = 1
DESCRIPTION_TOPIC = "/retrocam/recording"

ImageStorage = Literal["raw", "jpeg", "png"]


@dataclass(frozen=True)
class WriterOptions:
    """How the images of each stream are stored.

    ``raw`` is ``sensor_msgs/Image`` (lossless, large: a 1080p colour frame is
    6 MB); ``png`` is lossless ``CompressedImage``; ``jpeg`` is lossy and small.
    16-bit IR can only be ``raw`` or ``png`` (JPEG has 8 bits); 8-bit IR may be
    any of the three.
    """

    color: ImageStorage = "raw"
    ir: ImageStorage = "raw"
    jpeg_quality: int = field(default=90, metadata=check(in_range(1, 100)))

    @classmethod
    def preset(cls, name: str, jpeg_quality: int = 90) -> WriterOptions:
        """``none`` (raw), ``png`` (both lossless) or ``jpeg`` (colour JPEG, IR lossless PNG)."""
        table: dict[str, tuple[ImageStorage, ImageStorage]] = {
            "none": ("raw", "raw"),
            "png": ("png", "png"),
            "jpeg": ("jpeg", "png"),
        }
        if name not in table:
            msg = f"unknown compression {name!r}; choose none, png or jpeg"
            raise ValueError(msg)
        color, ir = table[name]
        return cls(color, ir, jpeg_quality)


def _latched_qos() -> Qos:
    # /tf_static is latched (transient local), as tf2's static broadcaster offers it.
    inf = QosTime(0, 0)
    return Qos(
        QosHistory.KEEP_LAST,
        1,
        QosReliability.RELIABLE,
        QosDurability.TRANSIENT_LOCAL,
        inf,
        inf,
        QosLiveliness.AUTOMATIC,
        inf,
        False,
    )


#: A pair's messages close their chunk once it holds this much (rosbags closes at 1 MiB), so
#: a damaged chunk takes few pairs with it.
CHUNK_BYTES = 1 << 19


class _CrcMcapWriter(McapWriter):
    """rosbags' MCAP writer, storing each chunk's CRC (rosbags writes 0: "not checked")."""

    #: Called once a chunk has been handed to the operating system.
    on_chunk: Any = None

    def close_chunk(self) -> None:
        data = self.chunk.bio.getbuffer()
        crc = zlib.crc32(data)  # (a CRC of 0 reads as "not checked": one chunk in 2**32)
        del data
        start = self.bio.tell()
        super().close_chunk()
        end = self.bio.tell()
        # The chunk record: opcode, length, start time, end time, uncompressed size, then CRC.
        self.bio.seek(start + 1 + 8 + 24)
        self.bio.write(crc.to_bytes(4, "little"))
        self.bio.seek(end)
        self.bio.flush()
        if self.on_chunk is not None:
            self.on_chunk()

    def close(self, version: int, metadata: str) -> None:
        super().close(version, metadata)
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


class _Writer(Writer):
    STORAGE_PLUGINS = {  # noqa: RUF012 (rosbags' own attribute)
        **Writer.STORAGE_PLUGINS,
        StoragePlugin.MCAP: _CrcMcapWriter,
    }


@dataclass
class _CameraTopics:
    color_image: Any
    color_info: Any
    color_meta: Any
    ir_image: Any
    ir_info: Any
    ir_meta: Any
    truth: Any = None


class RecordingWriter:
    """Writes frame pairs of one or more cameras to a recording.

    Use as a context manager; the file is complete only after ``close``.
    """

    def __init__(
        self,
        path: str | Path,
        options: WriterOptions | None = None,
        scene: dict[str, Any] | None = None,
        devices: dict[str, dict[str, str]] | None = None,
    ) -> None:
        """Prepare a recording at ``path``.

        Args:
            path: ``*.mcap`` for one file, else a rosbag2 directory; must not exist.
            options: image storage.
            scene: what the source knows about the markers (``dictionary``, ``sizes_m``).
            devices: per camera name, a description of the device (model, serial, ...).
        """
        self.path = Path(path)
        self.options = options or WriterOptions()
        self.scene = scene or {}
        self.devices = devices or {}
        self.single_file = self.path.suffix == ".mcap"
        self._bag_dir = (
            self.path.with_name(self.path.name + ".partial") if self.single_file else self.path
        )
        self._writer: _Writer | None = None
        self._cameras: dict[str, _CameraTopics] = {}
        self._conn_tf: Any = None
        self._conn_desc: Any = None
        self._markers: dict[str, Any] = {}
        #: Pairs handed to the writer.
        self.pairs_written = 0
        #: Pairs whose every message is in a chunk the operating system accepted: what a
        #: reader finds in the file, also after a write failed (a full disk).
        self.pairs_on_disk = 0
        self._pairs_pending = 0
        #: A write failed: the writer stopped, and the file stays unfinished.
        self.failed = False
        #: Message bytes handed to the storage so far (before MCAP's chunk compression).
        self.bytes_written = 0

    def open(self) -> RecordingWriter:
        """Create the bag; raises ``RecordingError`` when the path exists or is not writable."""
        if self.path.exists():
            msg = f"{self.path} exists already; retrocam does not overwrite recordings"
            raise RecordingError(msg)
        if self._bag_dir.exists():
            shutil.rmtree(self._bag_dir)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = _Writer(self._bag_dir, version=9, storage_plugin=StoragePlugin.MCAP)
            self._writer.open()
            storage = self._writer.storage
            if isinstance(storage, _CrcMcapWriter):
                storage.on_chunk = self._chunk_written
            ts = typestore()
            self._conn_desc = self._writer.add_connection(
                DESCRIPTION_TOPIC, "std_msgs/msg/String", typestore=ts
            )
            self._conn_tf = self._writer.add_connection(
                "/tf_static",
                "tf2_msgs/msg/TFMessage",
                typestore=ts,
                offered_qos_profiles=[_latched_qos()],
            )
        except OSError as exc:
            self._abort()
            msg = f"{self.path}: cannot create recording: {exc.strerror or exc}"
            raise RecordingError(msg) from None
        return self

    def __enter__(self) -> RecordingWriter:
        return self.open()

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        self.close()

    def _write(self, conn: Any, log_ns: int, msg: Any) -> None:
        assert self._writer is not None
        data = typestore().serialize_cdr(msg, conn.msgtype)
        self.bytes_written += len(data)
        try:
            self._writer.write(conn, log_ns, data)
        except OSError as exc:
            self._abort()
            msg_ = f"{self.path}: writing failed: {exc.strerror or exc}"
            raise RecordingError(msg_) from None

    def _frame_ids(self, name: str) -> tuple[str, str]:
        return optical_frame(name, "color"), optical_frame(name, "ir")

    def _add_camera(self, pair: FramePair, log_ns: int) -> _CameraTopics:
        assert self._writer is not None
        name = pair.camera_name
        ts = typestore()
        add = self._writer.add_connection
        if pair.ir.image.dtype != np.uint8 and self.options.ir == "jpeg":
            msg = f"{self.path}: 16-bit IR cannot be stored as JPEG; use png or raw"
            raise RecordingError(msg)

        def image_topic(stream: str, storage: str) -> Any:
            if storage == "raw":
                return add(f"/{name}/{stream}/image_raw", "sensor_msgs/msg/Image", typestore=ts)
            return add(
                f"/{name}/{stream}/image_raw/compressed",
                "sensor_msgs/msg/CompressedImage",
                typestore=ts,
            )

        topics = _CameraTopics(
            color_image=image_topic("color", self.options.color),
            color_info=add(
                f"/{name}/color/camera_info", "sensor_msgs/msg/CameraInfo", typestore=ts
            ),
            color_meta=add(f"/{name}/color/metadata", "std_msgs/msg/String", typestore=ts),
            ir_image=image_topic("ir", self.options.ir),
            ir_info=add(f"/{name}/ir/camera_info", "sensor_msgs/msg/CameraInfo", typestore=ts),
            ir_meta=add(f"/{name}/ir/metadata", "std_msgs/msg/String", typestore=ts),
        )
        self._cameras[name] = topics
        color_id, ir_id = self._frame_ids(name)
        description = {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "created_by": f"retrocam {__version__}",
            "camera": name,
            "color_frame_id": color_id,
            "ir_frame_id": ir_id,
            "device": self.devices.get(name, {}),
            "scene": self.scene,
        }
        self._write(
            self._conn_desc, log_ns, string_message(json.dumps(description, sort_keys=True))
        )
        self._write(
            self._conn_tf,
            log_ns,
            tf_message([transform_stamped(pair.T_color_ir, color_id, ir_id, pair.host_stamp_ns)]),
        )
        # The description and /tf_static get a chunk of their own: every pair needs them, and
        # a small chunk is less likely to be where a file is damaged.
        storage = self._writer.storage
        if isinstance(storage, _CrcMcapWriter):
            try:
                storage.close_chunk()
            except OSError as exc:
                self._abort()
                msg = f"{self.path}: writing failed: {exc.strerror or exc}"
                raise RecordingError(msg) from None
        return topics

    def _image(self, image: Any, stamp_ns: int, frame_id: str, stream: str) -> Any:
        storage = self.options.color if stream == "color" else self.options.ir
        if storage == "raw":
            return image_to_msg(image, stamp_ns, frame_id)
        return compress_image(image, stamp_ns, frame_id, storage, self.options.jpeg_quality)

    def write_pair(self, pair: FramePair) -> None:
        """Append one pair (and its ground truth, when it has some)."""
        if self._writer is None:
            msg = "recording is not open"
            raise RecordingError(msg)
        log_ns = pair.host_stamp_ns
        topics = self._cameras.get(pair.camera_name) or self._add_camera(pair, log_ns)
        color_id, ir_id = self._frame_ids(pair.camera_name)
        for frame, fid, stream, conn_img, conn_info, conn_meta in (
            (
                pair.color,
                color_id,
                "color",
                topics.color_image,
                topics.color_info,
                topics.color_meta,
            ),
            (pair.ir, ir_id, "ir", topics.ir_image, topics.ir_info, topics.ir_meta),
        ):
            # The IR frame's host stamp: the pair's, less the skew the device measured.
            header_ns = pair.host_stamp_ns + (frame.stamp_ns - pair.color.stamp_ns)
            self._write(conn_img, log_ns, self._image(frame.image, header_ns, fid, stream))
            self._write(conn_info, log_ns, camera_info(frame.model, header_ns, fid))
            meta: dict[str, Any] = {
                "stamp_ns": frame.stamp_ns,
                "stamp_source": pair.stamp_source or "arrival",
                "seq": frame.seq,
                "host_stamp_ns": frame.host_stamp_ns,
                "pair_seq": pair.seq,
                "metadata": dict(frame.metadata),
            }
            if stream == "color" and pair.truth:
                # /ground_truth carries poses (for tf viewers); the sizes travel here.
                meta["truth_sizes_m"] = {str(m.id): m.size_m for m in pair.truth}
            self._write(
                conn_meta, log_ns, string_message(json.dumps(meta, sort_keys=True, default=str))
            )
        if pair.truth:
            if topics.truth is None:
                assert self._writer is not None
                topics.truth = self._writer.add_connection(
                    f"/{pair.camera_name}/ground_truth",
                    "tf2_msgs/msg/TFMessage",
                    typestore=typestore(),
                )
            transforms = [
                transform_stamped(
                    m.T_color_marker,
                    color_id,
                    f"{pair.camera_name}/marker_{m.id}",
                    pair.host_stamp_ns,
                )
                for m in pair.truth
            ]
            self._write(topics.truth, log_ns, tf_message(transforms))
        self.pairs_written += 1
        self._pairs_pending += 1
        self._close_chunk_if_full()

    def _close_chunk_if_full(self) -> None:
        storage = self._writer.storage if self._writer is not None else None
        if isinstance(storage, _CrcMcapWriter) and storage.chunk.bio.tell() >= CHUNK_BYTES:
            try:
                storage.close_chunk()
            except OSError as exc:
                self._abort()
                msg = f"{self.path}: writing failed: {exc.strerror or exc}"
                raise RecordingError(msg) from None

    def write_markers(self, camera: str, log_ns: int, contract_json: str) -> None:
        """Append one pair's fused result (the output contract as JSON) on ``/<camera>/markers``."""
        if self._writer is None:
            msg = "recording is not open"
            raise RecordingError(msg)
        conn = self._markers.get(camera)
        if conn is None:
            conn = self._markers[camera] = self._writer.add_connection(
                f"/{camera}/markers", "std_msgs/msg/String", typestore=typestore()
            )
        self._write(conn, log_ns, string_message(contract_json))

    @property
    def _inner_file(self) -> Path:
        # rosbags names the storage file after its bag directory.
        return self._bag_dir / f"{self._bag_dir.name}.mcap"

    def _chunk_written(self) -> None:
        self.pairs_on_disk += self._pairs_pending
        self._pairs_pending = 0

    def _abort(self) -> None:
        self.failed = True
        if self._writer is not None:
            writer, self._writer = self._writer, None
            writer.abort()

    def close(self) -> None:
        """Finish the file (index and summary); idempotent."""
        if self._writer is None:
            return
        writer, self._writer = self._writer, None
        try:
            writer.close()
            self._chunk_written()
            if self.single_file:
                self._inner_file.replace(self.path)
                shutil.rmtree(self._bag_dir, ignore_errors=True)
        except OSError as exc:
            self.failed = True
            msg = f"{self.path}: finishing the recording failed: {exc.strerror or exc}"
            raise RecordingError(msg) from None
