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
    /tf, /front/marker_poses, /front/marker_visuals, /front/{color,ir}/annotations
                                   the same result as typed messages (``detections.py``)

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

**Chunk compression.** Chunks are zstd-compressed by default
(``WriterOptions.chunk_compression``: ``zstd``, ``lz4`` or ``none``), as the
MCAP specification has it: the chunk record names its compression, its
``uncompressed_crc`` is the CRC-32 of the uncompressed records (retrocam fills
it in; rosbags writes 0) and its records field holds the compressed bytes.
rosbags' own MCAP writer compresses only with zstd at its default level and
never with lz4, so ``_CrcMcapWriter`` (mcap_file.py) sets the compressor itself.

**rosbag2 metadata.** A single-file recording is written as
``NAME.mcap.partial/NAME.mcap.partial.mcap`` and renamed when finished;
rosbags' metadata would name the temporary file and say
``ros_distro: rosbags``. The metadata embedded in the MCAP file (and
``metadata.yaml`` of a directory recording) names the finished file instead,
and ``ros_distro`` is the environment's ``ROS_DISTRO``, or an empty string
when it is unset: what rosbag2's own writer stores then, and what every
rosbag2 reader accepts (it reads the field as a string).
"""

from __future__ import annotations

import contextlib
import json
import shutil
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

from .. import __version__
from ..errors import RecordingError
from ..frame_ids import optical_frame
from ..frames import FramePair
from ..schema import check, in_range
from .foxglove_msgs import writing_store
from .images import compress_image, image_to_msg
from .mcap_file import (
    CHUNK_COMPRESSIONS,
    ChunkCompression,
    _CrcMcapWriter,
    ros_distro,
    rosbag2_metadata,
)
from .messages import camera_info, string_message, tf_message, transform_stamped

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
    #: How chunks are compressed (``zstd``, ``lz4``, ``none``); see the module docstring.
    chunk_compression: ChunkCompression = "zstd"

    @classmethod
    def preset(
        cls, name: str, jpeg_quality: int = 90, chunk_compression: ChunkCompression = "zstd"
    ) -> WriterOptions:
        """``none`` (raw), ``png`` (both lossless) or ``jpeg`` (colour JPEG, IR lossless PNG)."""
        table: dict[str, tuple[ImageStorage, ImageStorage]] = {
            "none": ("raw", "raw"),
            "png": ("png", "png"),
            "jpeg": ("jpeg", "png"),
        }
        if name not in table:
            msg = f"unknown compression {name!r}; choose none, png or jpeg"
            raise ValueError(msg)
        if chunk_compression not in CHUNK_COMPRESSIONS:
            msg = f"unknown chunk compression {chunk_compression!r}; choose zstd, lz4 or none"
            raise ValueError(msg)
        color, ir = table[name]
        return cls(color, ir, jpeg_quality, chunk_compression)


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


#: A pair's messages close their chunk once it holds this much, so a damaged chunk takes few
#: pairs with it. rosbags closes a chunk by itself past 1 MiB, also inside a pair (between a
#: raw colour image and its IR); ``_CrcMcapWriter.hold`` defers that to the pair's end, so a
#: chunk always holds whole pairs (a raw 1080p pair makes one chunk of about 7 MB).
CHUNK_BYTES = 1 << 19


def _check_camera_name(path: Path, name: str) -> None:
    """Refuse a camera name that is not one ROS name token (the configuration's rule).

    The name is the first level of every topic (``/<camera>/color/image_raw``):
    ``front cam`` or ``1front`` make topics ROS 2 refuses, and ``a/b`` or ``front/``
    topics that no reader (retrocam's replay included) takes back apart.
    """
    from ..config import CAMERA_NAME  # (imported here: the configuration imports the outputs)

    if not CAMERA_NAME.fullmatch(name):
        msg = (
            f"{path}: camera name {name!r} cannot name ROS topics; a camera name has "
            "letters, digits and underscores and starts with a letter"
        )
        raise RecordingError(msg)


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
        self._typed: dict[str, Any] = {}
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

    @property
    def size_bytes(self) -> int:
        """The file's size so far: the chunks written (compressed) and the open chunk's records.

        Counted without a file-system call, for segment rotation.
        """
        storage = self._writer.storage if self._writer is not None else None
        if isinstance(storage, _CrcMcapWriter):
            return int(storage.file_bytes + storage.chunk.bio.tell())
        return self.bytes_written

    def open(self) -> RecordingWriter:
        """Create the bag; raises ``RecordingError`` when the path exists or is not writable."""
        if self.path.exists():
            msg = f"{self.path} exists already; retrocam does not overwrite recordings"
            raise RecordingError(msg)
        for name in self.devices:  # known before any pair: refused before a file exists
            _check_camera_name(self.path, name)
        if self._bag_dir != self.path and self._bag_dir.exists():
            # A writer that never finished left it: its pairs are still readable there.
            msg = (
                f"{self._bag_dir} exists: an unfinished recording of {self.path.name} "
                "(retrocam replay reads it as it is); move it away to record again"
            )
            raise RecordingError(msg)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = _Writer(self._bag_dir, version=9, storage_plugin=StoragePlugin.MCAP)
            self._writer.open()
            storage = self._writer.storage
            if isinstance(storage, _CrcMcapWriter):
                storage.on_chunk = self._chunk_written
                storage.use_compression(self.options.chunk_compression)
                if self.single_file:
                    storage.final_name = self.path.name
            ts = writing_store()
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
            self.discard()  # (no pair in it: a full disk must not leave empty leftovers)
            msg = f"{self.path}: cannot create recording: {exc.strerror or exc}"
            raise RecordingError(msg) from None
        return self

    def __enter__(self) -> RecordingWriter:
        return self.open()

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if exc_type is not None and self.pairs_written == 0:
            # Refused before its first pair (16-bit IR as JPEG, a bad camera name): no
            # recording, rather than an empty one that a second try may not overwrite.
            self.discard()
            return
        self.close()

    def discard(self) -> None:
        """Stop without finishing and remove what was written (``open`` made all of it)."""
        self._abort()
        self.failed = True
        shutil.rmtree(self._bag_dir, ignore_errors=True)

    def _write(self, conn: Any, log_ns: int, msg: Any) -> None:
        assert self._writer is not None
        data = writing_store().serialize_cdr(msg, conn.msgtype)
        self.bytes_written += len(data)
        try:
            self._writer.write(conn, log_ns, data)
        except OSError as exc:
            self._abort()
            msg_ = f"{self.path}: writing failed: {exc.strerror or exc}"
            raise RecordingError(msg_) from None

    def frame_ids(self, name: str) -> tuple[str, str]:
        """The colour and IR optical frame ids camera ``name``'s images are stamped with here."""
        return optical_frame(name, "color"), optical_frame(name, "ir")

    def _add_camera(self, pair: FramePair, log_ns: int) -> _CameraTopics:
        assert self._writer is not None
        name = pair.camera_name
        _check_camera_name(self.path, name)
        ts = writing_store()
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
        color_id, ir_id = self.frame_ids(name)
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

    def write_pair(self, pair: FramePair, finish: bool = True) -> None:
        """Append one pair (and its ground truth, when it has some).

        With ``finish=False`` the caller appends more of the pair's messages (its
        detections) and then calls ``finish_pair``, so that they share its chunk.
        """
        if self._writer is None:
            msg = "recording is not open"
            raise RecordingError(msg)
        log_ns = pair.host_stamp_ns
        topics = self._cameras.get(pair.camera_name) or self._add_camera(pair, log_ns)
        self._hold(True)  # the pair's messages in one chunk, however large (finish_pair)
        color_id, ir_id = self.frame_ids(pair.camera_name)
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
                    typestore=writing_store(),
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
        if finish:
            self.finish_pair()

    def finish_pair(self) -> None:
        """The pair's messages are all written: close the chunk if it is full."""
        self._close_chunk_if_full()

    def _hold(self, on: bool) -> None:
        storage = self._writer.storage if self._writer is not None else None
        if isinstance(storage, _CrcMcapWriter):
            storage.hold = on

    def _close_chunk_if_full(self) -> None:
        self._hold(False)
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
                f"/{camera}/markers", "std_msgs/msg/String", typestore=writing_store()
            )
        self._write(conn, log_ns, string_message(contract_json))

    def write_message(self, topic: str, msgtype: str, log_ns: int, msg: Any) -> None:
        """Append ``msg`` (a message of ``writing_store()``'s types) on ``topic``.

        The topic is added at its first message. Log a pair's messages at its host
        stamp, as every other message of the pair, so replay groups them.
        """
        if self._writer is None:
            msg_ = "recording is not open"
            raise RecordingError(msg_)
        conn = self._typed.get(topic)
        if conn is None:
            conn = self._typed[topic] = self._writer.add_connection(
                topic, msgtype, typestore=writing_store()
            )
        elif conn.msgtype != msgtype:
            msg_ = f"{self.path}: topic {topic} holds {conn.msgtype}, not {msgtype}"
            raise RecordingError(msg_)
        self._write(conn, log_ns, msg)

    def _fix_metadata_yaml(self) -> None:
        """``metadata.yaml`` with the real ``ros_distro`` (rosbags writes ``rosbags``)."""
        meta = self._bag_dir / "metadata.yaml"
        text = rosbag2_metadata(meta.read_text("utf-8"), None, ros_distro())
        temp = meta.with_name("metadata.yaml.tmp")
        temp.write_text(text, "utf-8")
        temp.replace(meta)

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
            # Closing flushes what a full disk refused once already: the same error again.
            with contextlib.suppress(OSError):
                writer.abort()

    def close(self) -> None:
        """Finish the file (index and summary); idempotent."""
        if self._writer is None:
            return
        self._hold(False)  # (a pair never finished: its messages are written all the same)
        writer, self._writer = self._writer, None
        try:
            writer.close()
            self._chunk_written()
            if self.single_file:
                self._inner_file.replace(self.path)
                shutil.rmtree(self._bag_dir, ignore_errors=True)
            else:
                self._fix_metadata_yaml()
        except OSError as exc:
            self.failed = True
            msg = f"{self.path}: finishing the recording failed: {exc.strerror or exc}"
            raise RecordingError(msg) from None
