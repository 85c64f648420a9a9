"""The ``replay`` backend: a fake camera that replays a recording.

It reads retrocam's own recordings and bags other tools made (realsense-ros,
kinect2_bridge; rosbag2 .mcap/.db3/directories and ROS 1 .bag), raw or
compressed, and delivers pairs through the same interface as a live camera:
paced by the recorded timestamps (``speed: 1``), faster, or as fast as
possible (``speed: 0``), optionally looping.

Pairs of a retrocam recording come back exactly as they were recorded (they
share a log time). Streams of foreign bags are paired by header timestamp
within ``pair_tolerance_ms`` (default half the median frame period).

Stamps: a bag's header stamps are host (ROS) time, so every pair's
``host_stamp`` is its colour image's header stamp, ``stamp_source``
``"recorded"``. Its device stamp (``stamp_ns``) is the one retrocam's own
recordings keep in their metadata JSON, else the header stamp too. A loop
shifts both by the same whole clip length, so they keep rising.

Intrinsics come from the camera_info topics, or from calibration files
(``color_calibration`` / ``ir_calibration``) for bags without them. The
IR->colour transform is chained from ``/tf_static`` and ``/tf`` between the two
streams' frame ids, or given as ``T_color_ir``.

A damaged recording replays every pair that can still be read; the pairs lost
(chunks that fail their checks, images that do not decode, ground truth that
is not a pose) are counted, and at the end of the recording the replay fails
with one line saying how many, unless ``accept_damage: true``, which logs the
same line as a warning and ends normally.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ..camera_model import CameraModel
from ..errors import ConfigError, EndOfStreamError, RecordingError
from ..frames import Frame, FramePair, MarkerTruth, Stream
from ..geometry import Transform
from ..recording.images import ImageDecodeError, as_color, as_ir, decode_image
from ..recording.messages import time_to_ns, transform_of
from ..recording.reader import RecordingReader
from ..recording.topics import TopicSet, resolve_topics
from ..schema import check, non_negative, positive
from .base import Camera, ColorChoice, DeviceInfo
from .options import TransformOptions
from .pacing import Pacer
from .pairing import FramePairer

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ReplayOptions:
    """Options of the ``replay`` backend."""

    source: Path = field(metadata={"doc": "the recording"})
    speed: float = field(
        default=1.0, metadata={**check(non_negative), "doc": "1 real time, 0 fastest"}
    )
    loop: bool = field(default=False, metadata={"doc": "start again at the end"})
    topics: Literal["auto", "retrocam", "realsense", "kinect2"] = field(
        default="auto",
        metadata={"doc": "topic preset: realsense is realsense-ros, kinect2 is kinect2_bridge"},
    )
    camera: str | None = field(default=None, metadata={"doc": "camera of a multi-camera recording"})
    color_topic: str | None = field(default=None, metadata={"doc": "colour image topic"})
    ir_topic: str | None = field(default=None, metadata={"doc": "IR image topic"})
    color_info_topic: str | None = field(default=None, metadata={"doc": "colour camera_info topic"})
    ir_info_topic: str | None = field(default=None, metadata={"doc": "IR camera_info topic"})
    color_calibration: Path | None = field(default=None, metadata={"doc": "camera YAML for colour"})
    ir_calibration: Path | None = field(default=None, metadata={"doc": "camera YAML for IR"})
    T_color_ir: TransformOptions | None = field(
        default=None, metadata={"doc": "IR->colour override"}
    )
    accept_damage: bool = field(
        default=False,
        metadata={
            "doc": "a damaged recording ends normally (pairs lost are logged) instead of failing"
        },
    )
    pair_tolerance_ms: float | None = field(
        default=None,
        metadata={
            **check(positive),
            "doc": "how far apart a colour and an IR stamp may be; null: half the frame period",
        },
    )
    color_decode: ColorChoice = field(
        default="auto",
        metadata={
            "doc": "grey: colour images decoded straight to 8-bit grey, all detection needs "
            "(a 1280x720 JPEG: 2.9 ms of CPU instead of 7.4); outputs then get no colours, "
            "so a record output would record grey; bgr: in colour; auto: grey unless an "
            "output takes colour images (record, foxglove, a plug-in's). Detection then "
            "reads the JPEG's luma, which differs from BGR's grey by a level or a few on "
            "some pixels"
        },
    )


class ReplayCamera(Camera):
    """Replays a recording; see the module docstring."""

    Options = ReplayOptions
    url_target = "source"
    options: ReplayOptions

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._reader: RecordingReader | None = None
        self._topics: TopicSet | None = None
        self._models: dict[Stream, CameraModel] = {}
        self._T_color_ir = Transform()
        self._description: dict[str, Any] | None = None
        self._messages: Iterator[tuple[str, int, Any]] | None = None
        self._pacer = Pacer(self.options.speed)
        self._pairer: FramePairer | None = None
        self._ready: FramePair | None = None
        self._loop_offset_ns = 0
        self._period_ns = 33_333_333
        self._exact = False
        self._group: dict[str, Any] = {}
        self._group_log_ns: int | None = None
        self._delivered = 0
        self._frame_ids = ("", "")
        self._frame_counts: dict[Stream, int] = {"color": 0, "ir": 0}
        self._reset_damage()

    def _reset_damage(self) -> None:
        #: Pairs read intact on the first pass, and pairs lost to decoding (or bad truth).
        self.pairs_read = 0
        self.pairs_undecodable = 0
        self._first_loss: str | None = None
        self._pairs_before_loss: int | None = None
        self._damage_checked = False
        self._pairs_before_damage_count = 0
        self._pair_log_ns = -1

    @property
    def can_wait(self) -> bool:
        """A recording can wait for the pipeline, so nothing needs to be dropped."""
        return True

    @property
    def info(self) -> DeviceInfo:
        """The recorded device, as the recording describes it."""
        device = (self._description or {}).get("device", {})
        model = device.get("model") or (
            f"{self._topics.preset} recording" if self._topics else "recording"
        )
        return DeviceInfo(
            "replay",
            f"{model} (replay)",
            device.get("serial", ""),
            device.get("firmware", ""),
            f"file {self.options.source}",
        )

    def scene_description(self) -> dict[str, Any] | None:
        """The recorded scene (dictionary and marker sizes) of a retrocam recording."""
        return (self._description or {}).get("scene") or None

    @property
    def topics(self) -> TopicSet | None:
        """The topics being replayed (after ``open``)."""
        return self._topics

    # -- opening ------------------------------------------------------------------------------

    def _open(self) -> None:
        self._reader = RecordingReader(self.options.source).open()
        try:
            self._setup(self._reader)
        except BaseException:
            self._close()
            raise

    def _setup(self, reader: RecordingReader) -> None:
        opts = self.options
        # A reopened camera starts from the beginning of the recording.
        self._ready = None
        self._loop_offset_ns = 0
        self._delivered = 0
        self._frame_counts = {"color": 0, "ir": 0}
        self._reset_damage()
        self._stamp_sample: list[int] = []
        #: The header stamp of the last image decoded of each stream (loop offset included).
        self._header_ns: dict[str, int] = {"color": 0, "ir": 0}
        self._stamp_last = 0
        self._pacer.reset()
        available = reader.topics
        self._topics = topics = resolve_topics(
            available,
            opts.topics,
            opts.camera,
            opts.color_topic,
            opts.ir_topic,
            opts.color_info_topic,
            opts.ir_info_topic,
        )
        self._exact = topics.preset == "retrocam"
        if self._exact:
            self._description = reader.description(topics.color.image.strip("/").split("/")[0])
        color_first = reader.first(topics.color.image)
        ir_first = reader.first(topics.ir.image)
        if color_first is None or ir_first is None:
            msg = f"{opts.source}: {topics.color.image} or {topics.ir.image} holds no messages"
            raise RecordingError(msg)
        self._models["color"] = self._model(
            "color", topics.color.info, opts.color_calibration, color_first
        )
        self._models["ir"] = self._model("ir", topics.ir.info, opts.ir_calibration, ir_first)
        self._frame_ids = (
            str(color_first.header.frame_id).lstrip("/"),
            str(ir_first.header.frame_id).lstrip("/"),
        )
        self._T_color_ir = self._extrinsics(reader)
        times = reader.log_times(topics.color.image, 64)
        if len(times) >= 2:
            # Log times are receive times: close to the frame period for drivers that log
            # live, which is all the pairing tolerance of a foreign bag needs.
            self._period_ns = int(np.median(np.diff(times))) or self._period_ns
        tolerance = (
            int(opts.pair_tolerance_ms * 1e6)
            if opts.pair_tolerance_ms
            else max(1, self._period_ns // 2)
        )
        self._pairer = FramePairer(0 if self._exact else tolerance)
        self._restart()

    def _model(
        self, stream: str, info_topic: str | None, calibration: Path | None, first_image: Any
    ) -> CameraModel:
        size = None
        if hasattr(first_image, "width") and int(first_image.width) > 0:
            size = (int(first_image.width), int(first_image.height))
        if calibration is not None:
            return CameraModel.load(calibration, size)
        if info_topic is not None:
            assert self._reader is not None
            info = self._reader.first(info_topic)
            if info is not None and int(info.width) > 0:
                try:
                    return CameraModel.from_camera_info(info)
                except ValueError as exc:
                    msg = f"{self.options.source}: {info_topic} is not a usable camera_info ({exc})"
                    raise RecordingError(msg) from None
        msg = (
            f"{self.options.source}: no camera_info for the {stream} stream; "
            f"give {stream}_calibration: FILE (OpenCV or ROS camera YAML)"
        )
        raise ConfigError(msg)

    def _extrinsics(self, reader: RecordingReader) -> Transform:
        if self.options.T_color_ir is not None:
            return self.options.T_color_ir.transform()
        color_id, ir_id = self._frame_ids
        if color_id == ir_id:
            return Transform()
        T = reader.tf_graph((color_id, ir_id)).lookup(color_id, ir_id)
        if T is None:
            msg = (
                f"{self.options.source}: no transform between {ir_id!r} and {color_id!r} on "
                "/tf_static or /tf; give T_color_ir: {translation: [x, y, z], rotation: [x, y, z, w]}"
            )
            raise ConfigError(msg)
        return T

    def _restart(self) -> None:
        assert self._topics is not None and self._reader is not None
        t = self._topics
        wanted = [t.color.image, t.ir.image]
        if self._exact:
            cam = t.color.image.strip("/").split("/")[0]
            wanted += [f"/{cam}/color/metadata", f"/{cam}/ir/metadata", f"/{cam}/ground_truth"]
        self._messages = self._reader.messages(wanted)
        self._group = {}
        self._group_log_ns = None
        if self._pairer is not None:
            self._pairer.reset()

    def _close(self) -> None:
        self._messages = None
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    # -- reading ------------------------------------------------------------------------------

    def _read_pair(self, timeout: float | None) -> FramePair | None:
        pair = self._ready or self._next_pair()
        self._ready = None
        stamp = pair.color.stamp_ns
        if not self._pacer.wait(stamp, timeout):
            self._ready = pair
            return None
        self._delivered += 1
        return pair

    def _next_pair(self) -> FramePair:
        while True:
            assert self._messages is not None
            item = next(self._messages, None)
            if item is None:
                pair = self._flush_group() if self._exact else None
                if pair is not None:
                    return self._counted(pair)
                if not self._loop_offset_ns:
                    self._check_damage()
                if self.options.loop and self._delivered:
                    # Continue one frame period after the last recorded stamp.
                    sample = self._stamp_sample
                    period = (
                        int(np.median(np.diff(sample))) if len(sample) >= 2 else self._period_ns
                    )
                    self._loop_offset_ns += self._stamp_last - sample[0] + period
                    self._restart()
                    continue
                msg = f"{self.options.source}: end of recording"
                raise EndOfStreamError(msg)
            pair = self._take(*item)
            if pair is not None:
                return self._counted(pair)

    def _counted(self, pair: FramePair) -> FramePair:
        """``pair``, counted as read intact (on the first pass)."""
        if not self._loop_offset_ns:
            self.pairs_read += 1
            scan = self._reader.scan if self._reader else None
            if scan is not None and scan.damage and self._pair_log_ns <= scan.damage[0].after_ns:
                self._pairs_before_damage_count += 1
        return pair

    # -- damage -------------------------------------------------------------------------------

    def _lost(self, reason: str) -> None:
        """One pair that cannot be replayed."""
        if self._loop_offset_ns:
            return
        self.pairs_undecodable += 1
        if self._first_loss is None:
            self._first_loss = reason
            self._pairs_before_loss = self.pairs_read
        log.debug("%s: pair lost: %s", self.options.source, reason)

    def damage_report(self) -> str | None:
        """One line on the pairs lost in the first pass, None when nothing was lost."""
        reader, topics = self._reader, self._topics
        if reader is None or topics is None:
            return None
        scan = reader.scan
        damaged = reader.damaged
        if not damaged and not self.pairs_undecodable:
            return None
        recorded = reader.recorded_messages(topics.color.image)
        read = self.pairs_read
        if recorded is not None:
            total = max(recorded, read + self.pairs_undecodable)
        else:
            total = read + self.pairs_undecodable + reader.lost_messages(topics.color.image)
        lost = total - read
        where = self._pairs_before_loss
        if damaged and scan is not None:
            reason = scan.summary()
            before = self._pairs_before_damage(scan)
            where = before if where is None else min(where, before)
        else:
            reason = self._first_loss or "unreadable pairs"
        if lost <= 0:
            if not damaged or recorded is not None:
                return None  # the damage took none of the pairs the summary counts
            what = "an unknown number of pairs lost"
        else:
            what = f"{lost} of {total} pairs lost"
        after = f" after pair {where}" if where is not None else ""
        return f"{self.options.source}: recording damaged{after}: {what} ({reason})"

    def _pairs_before_damage(self, scan: Any) -> int:
        return self._pairs_before_damage_count

    def _check_damage(self) -> None:
        if self._damage_checked:
            return
        self._damage_checked = True
        report = self.damage_report()
        if report is None:
            return
        scan = self._reader.scan if self._reader is not None else None
        if scan is not None and scan.only_cut_off and _is_partial(self.options.source):
            # A segment whose writer was killed: its last chunk never reached the disk whole.
            log.warning("%s (the writer of this .partial segment stopped abruptly)", report)
            return
        if self.options.accept_damage:
            log.warning("%s (accepted: accept_damage is set)", report)
            return
        msg = f"{report}; replay with accept_damage: true (retrocam replay --accept-damage) to accept the loss"
        raise RecordingError(msg)

    def _take(self, topic: str, log_ns: int, msg: Any) -> FramePair | None:
        if self._exact:
            pair = None
            if self._group_log_ns is not None and log_ns != self._group_log_ns:
                pair = self._flush_group()
            self._group_log_ns = log_ns
            self._group[topic] = msg
            return pair
        assert self._topics is not None and self._pairer is not None
        stream: Stream = "color" if topic == self._topics.color.image else "ir"
        self._pair_log_ns = log_ns
        try:
            frame = self._frame(stream, msg, {})
        except _UndecodableError as exc:
            self._lost(str(exc))
            return None
        got = self._pairer.push(stream, frame)
        self.stats.unpaired_color = self._pairer.stats.unpaired_color
        self.stats.unpaired_ir = self._pairer.stats.unpaired_ir
        if got is None:
            return None
        # A foreign bag's frames carry their header stamps as device stamps too.
        return FramePair(
            got[0], got[1], self._T_color_ir, host_stamp=got[0].stamp_ns, stamp_source="recorded"
        )

    def _flush_group(self) -> FramePair | None:
        assert self._topics is not None
        group, self._group = self._group, {}
        color_msg = group.get(self._topics.color.image)
        ir_msg = group.get(self._topics.ir.image)
        if color_msg is None or ir_msg is None:
            if color_msg is not None:
                self.stats.unpaired_color += 1
            if ir_msg is not None:
                self.stats.unpaired_ir += 1
            return None
        self._pair_log_ns = self._group_log_ns if self._group_log_ns is not None else -1
        cam = self._topics.color.image.strip("/").split("/")[0]
        color_meta = _json_of(group.get(f"/{cam}/color/metadata"))
        try:
            color = self._frame("color", color_msg, color_meta)
            ir = self._frame("ir", ir_msg, _json_of(group.get(f"/{cam}/ir/metadata")))
            truth = self._truth(group.get(f"/{cam}/ground_truth"), color_meta.get("truth_sizes_m"))
        except _UndecodableError as exc:
            self._lost(str(exc))
            return None
        return FramePair(
            color,
            ir,
            self._T_color_ir,
            truth=truth,
            host_stamp=self._header_ns["color"],
            stamp_source="recorded",
        )

    def _color_as_grey(self) -> bool:
        """Whether colour images are decoded to grey (``color_decode``; for ``auto``,
        when no output takes colour images: ``color_wanted``, set by the daemon)."""
        return self.grey_color(self.options.color_decode)

    def _frame(self, stream: Stream, msg: Any, recorded: dict[str, Any]) -> Frame:
        """A frame from an image message and its recorded metadata (empty for foreign bags)."""
        started = time.perf_counter()
        try:
            # IR straight to grey, and colour too when asked: a JPEG is then decoded
            # from its luma plane alone (images.py).
            grey = stream == "ir" or self._color_as_grey()
            pixels = decode_image(msg, grey=grey)
        except ImageDecodeError as exc:
            msg_ = (
                f"{self.options.source}: {stream} image at {time_to_ns(msg.header.stamp)} ns: {exc}"
            )
            raise _UndecodableError(msg_) from None
        if stream == "ir":
            image = as_ir(pixels)
        elif grey:
            image = pixels if pixels.dtype == np.uint8 else (pixels >> 8).astype(np.uint8)
        else:
            image = as_color(pixels)
        decode_ms = (time.perf_counter() - started) * 1000.0
        model = self._models[stream]
        if (image.shape[1], image.shape[0]) != model.size:
            msg_ = (
                f"{self.options.source}: {stream} image is {image.shape[1]}x{image.shape[0]} "
                f"but its camera_info says {model.width}x{model.height}"
            )
            raise RecordingError(msg_)
        count = self._frame_counts[stream]
        self._frame_counts[stream] = count + 1
        recorded_meta = recorded.get("metadata")
        recorded_seq = recorded.get("seq")
        meta = dict(recorded_meta) if isinstance(recorded_meta, dict) else {}
        if stream == "color" and grey:
            meta["decoded_grey"] = True
        seq = recorded_seq if isinstance(recorded_seq, int) else count
        raw_stamp = time_to_ns(msg.header.stamp)
        if stream == "color" and not self._loop_offset_ns:
            # The first pass: what a loop continues from (its first stamps and its last).
            if len(self._stamp_sample) < 64:
                self._stamp_sample.append(raw_stamp)
            self._stamp_last = raw_stamp
        self._header_ns[stream] = raw_stamp + self._loop_offset_ns
        device = recorded.get("stamp_ns")
        stamp = (device if isinstance(device, int) else raw_stamp) + self._loop_offset_ns
        fid = self._frame_ids[0 if stream == "color" else 1]
        return Frame(image, stamp, self.now_ns(), seq, model, fid, meta, decode_ms)

    def _truth(self, msg: Any, recorded_sizes: Any) -> tuple[MarkerTruth, ...]:
        if msg is None:
            return ()
        scene_sizes = (self.scene_description() or {}).get("sizes_m") or {}
        sizes = {str(k): float(v) for k, v in scene_sizes.items()}
        if isinstance(recorded_sizes, dict):
            sizes.update({str(k): float(v) for k, v in recorded_sizes.items()})
        out = []
        for ts in msg.transforms:
            try:
                _, child, T = transform_of(ts)
                name = child.rsplit("/", 1)[-1]
                if not name.startswith("marker_"):
                    continue
                marker_id = int(name.removeprefix("marker_"))
            except ValueError as exc:
                raise _UndecodableError(f"{self.options.source}: ground truth: {exc}") from None
            out.append(MarkerTruth(marker_id, T, sizes.get(str(marker_id), math.nan)))
        return tuple(out)


def _is_partial(path: Path) -> bool:
    """A segment the record output was still writing (``NAME.mcap.partial`` or a file in one)."""
    return any(part.endswith(".partial") for part in Path(path).parts[-2:])


class _UndecodableError(RecordingError):
    """One pair's image or ground truth that cannot be read: the pair is lost, and counted."""


def _json_of(msg: Any) -> dict[str, Any]:
    """The JSON object in a ``std_msgs/String``; empty when absent or not an object."""
    if msg is None:
        return {}
    try:
        data = json.loads(msg.data)
    except (ValueError, AttributeError, TypeError):
        return {}
    return data if isinstance(data, dict) else {}
