"""The ``foxglove`` output: a live view in Foxglove over its WebSocket protocol.

It runs the official Foxglove SDK's WebSocket server (``foxglove-sdk``, the
``retrocam[foxglove]`` extra) on ``host:port`` (``ws://127.0.0.1:8765`` by
default, loopback only) and sends the topics of ``foxglove/topics.py``: per
camera the colour and the tone-mapped IR image as JPEG with their
annotations, the markers in 3D, the frame tree and the markers on
``/tf_static`` and ``/tf``, and the daemon's status. What a user does with it
is in ``docs/live-view.md``.

**Cost only for what is watched.** Before building a message the output asks
its channel whether a client subscribes to it (``has_sinks``: the SDK counts
subscriptions, not connections), so with nobody connected a pair costs a few
such questions and no image is scaled or encoded (``bench/foxglove_cost.py``).
Images and their annotations are limited to ``image_rate_hz`` per camera and
stream; markers and transforms go with every result, as they are small.

**A slow viewer slows nothing.** The output runs on its own thread behind a
``drop_oldest`` queue (``outputs/worker.py``), and ``log`` never waits for a
client: the SDK queues at most ``client_backlog`` messages per client and drops
the oldest of them when a client reads slower (a stalled one, a slow link). A
client whose control messages pile up (one that floods the server with
requests and reads no answers) is disconnected by the SDK. Malformed
requests, unknown channel ids and the like get an error status from the SDK
and change nothing; what the SDK logs about them is bounded
(``foxglove/logs.py``).

**/tf_static** has no latching in this protocol, so the tree is sent again
whenever a client subscribes to it (the SDK's listener tells), and whenever a
camera's extrinsics first become known or change.

The SDK is imported with this module; its options live in
``foxglove/options.py`` so a configuration naming ``foxglove`` is checked
without it, and building the output without it is one line naming the extra.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

import foxglove
import numpy as np
from foxglove.channels import (
    CameraCalibrationChannel,
    CompressedImageChannel,
    FrameTransformsChannel,
    ImageAnnotationsChannel,
    SceneUpdateChannel,
)
from foxglove.websocket import ServerListener

from ..errors import RetrocamError
from ..foxglove import messages, topics
from ..foxglove.images import encode_jpeg, shown_image
from ..foxglove.logs import limit_client_logs
from ..foxglove.options import FoxgloveOptions, is_loopback
from ..ros2.markers import LIFETIME_S
from ..ros2.messages import pair_markers, robot_markers
from ..ros2.tf import StaticTf, fused_marker_frame
from ..view.overlay import image_overlay
from .base import Output

if TYPE_CHECKING:
    from foxglove.websocket import ChannelView, Client, WebSocketServer

    from ..geometry import Transform
    from ..result import PairResult
    from ..robot.frames import FrameTree
    from ..robot.result import RobotResult

__all__ = ["FoxgloveOptions", "FoxgloveOutput"]

log = logging.getLogger(__name__)

#: The clock of the image rate limit (a module attribute, so tests can move it).
_clock = time.monotonic

#: How long a port in use is tried again at start (see ``FoxgloveOutput._start_server``).
BIND_RETRY_S = 0.5


class _Listener(ServerListener):
    """The SDK's ``ServerListener``: which topics gained a subscriber.

    Called on the SDK's own threads; it only records, so it never waits for the output.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._new: set[str] = set()
        self.subscribes = 0

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        with self._lock:
            self._new.add(channel.topic)
            self.subscribes += 1

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
        pass

    def take(self, topic: str) -> bool:
        """True once after ``topic`` gained a subscriber."""
        with self._lock:
            if topic in self._new:
                self._new.discard(topic)
                return True
            return False


@dataclass
class _StreamChannels:
    image: CompressedImageChannel
    annotations: ImageAnnotationsChannel
    info: CameraCalibrationChannel
    rate: topics.Rate


@dataclass
class _CameraChannels:
    streams: dict[str, _StreamChannels]
    markers: SceneUpdateChannel
    #: The 3D markers' lifetime, from the interval between this camera's results.
    lifetime: topics.Lifetime = field(default_factory=lambda: topics.Lifetime(LIFETIME_S))
    #: The last ``T_color_ir`` seen (by identity: a camera hands the same object on).
    extrinsics: Transform | None = None
    frames: dict[str, str] = field(default_factory=dict)


class FoxgloveOutput(Output):
    """A Foxglove WebSocket server fed with results; see the module docstring."""

    takes_status: ClassVar[bool] = True
    takes_robot: ClassVar[bool] = True

    def __init__(self, options: FoxgloveOptions | None = None) -> None:
        cfg = options or FoxgloveOptions()
        self.cfg = cfg
        # A context of its own: channels are this output's alone (two servers, or a
        # test's, never see each other's topics).
        self.context = foxglove.Context()
        self.listener = _Listener()
        limit_client_logs()
        self.server = self._start_server()
        self.port = self.server.port
        host = f"[{cfg.host}]" if ":" in cfg.host else cfg.host
        self.url = f"ws://{host}:{self.port}"
        self.name = f"foxglove:{self.port}"
        if is_loopback(cfg.host):
            log.info("foxglove: listening on %s (this machine only)", self.url)
        else:
            log.warning(
                "foxglove: listening on %s: reachable from the network, without authentication",
                self.url,
            )
        self.static = StaticTf()
        self._frames_attached = False
        self._output_frame: str | None = None
        self._cameras: dict[str, _CameraChannels] = {}
        self._tf = FrameTransformsChannel(topics.TF, context=self.context)
        self._tf_static = FrameTransformsChannel(topics.TF_STATIC, context=self.context)
        self._markers: SceneUpdateChannel | None = None
        self._fused_lifetime = topics.Lifetime(LIFETIME_S)
        self._status = (
            foxglove.Channel(topics.STATUS, message_encoding="json", context=self.context)
            if cfg.status
            else None
        )
        self._static_changed = True
        self._closed = False
        #: Messages sent, by kind (for tests and the benchmark).
        self.sent: dict[str, int] = {}

    def _start_server(self) -> WebSocketServer:
        """The SDK's server on ``host:port``; a port in use is retried for ``BIND_RETRY_S``.

        The SDK's ``stop`` returns a moment before its sockets are closed, so binding
        the port of an output that has just closed (a reload with a viewer connected)
        failed with 'Address already in use' about one time in eight; 10 ms later it
        succeeds. A port that another process holds fails after the retries, as one line.
        """
        cfg = self.cfg
        deadline = time.monotonic() + BIND_RETRY_S
        while True:
            try:
                return foxglove.start_server(
                    name=cfg.name,
                    host=cfg.host,
                    port=cfg.port,
                    context=self.context,
                    server_listener=self.listener,
                    message_backlog_size=cfg.client_backlog,
                )
            except Exception as exc:  # the SDK raises for a port in use, an unknown host, ...
                in_use = "in use" in str(exc).lower()
                if in_use and cfg.port and time.monotonic() < deadline:
                    time.sleep(0.02)
                    continue
                msg = f"foxglove: cannot listen on {cfg.endpoint}: {exc}"
                raise RetrocamError(msg) from None

    # -- frames -------------------------------------------------------------------------------

    def attach_frames(self, frames: FrameTree) -> None:
        """Use this tree for frame names and ``/tf_static`` (mounts and camera frames)."""
        self.static.attach(frames)
        self._frames_attached = True
        self._output_frame = frames.output_frame
        self._static_changed = True

    def robot_wanted(self) -> bool:
        """Robot results are wanted when a camera is mounted (or before a tree is attached)."""
        return not self._frames_attached or self._output_frame is not None

    def _count(self, kind: str) -> None:
        self.sent[kind] = self.sent.get(kind, 0) + 1

    def _send_static(self) -> None:
        """``/tf_static`` again when the tree changed or a client subscribed, if anyone listens."""
        new_client = self.listener.take(topics.TF_STATIC)
        if not (new_client or self._static_changed) or not self._tf_static.has_sinks():
            return
        self._static_changed = False
        edges = [e for e in self.static.edges() if _finite(e.transform)]
        self._tf_static.log(messages.static_transforms(edges))
        self._count("tf_static")

    # -- per pair -----------------------------------------------------------------------------

    def _camera(self, camera: str) -> _CameraChannels:
        cam = self._cameras.get(camera)
        if cam is None:
            streams: dict[str, _StreamChannels] = {
                s: _StreamChannels(
                    CompressedImageChannel(topics.image_topic(camera, s), context=self.context),
                    ImageAnnotationsChannel(
                        topics.annotations_topic(camera, s), context=self.context
                    ),
                    CameraCalibrationChannel(
                        topics.camera_info_topic(camera, s), context=self.context
                    ),
                    topics.Rate(self.cfg.image_rate_hz),
                )
                for s in self.cfg.streams
            }
            markers = SceneUpdateChannel(topics.markers_topic(camera), context=self.context)
            f = self.static.frames(camera)
            cam = self._cameras[camera] = _CameraChannels(
                streams, markers, frames={"color": f.color_optical, "ir": f.ir_optical}
            )
        return cam

    def write(self, result: PairResult) -> None:
        """Send what clients subscribe to of one pair; see the module docstring."""
        pair = result.pair
        cam = self._camera(pair.camera_name)
        if pair.T_color_ir is not cam.extrinsics:
            cam.extrinsics = pair.T_color_ir
            if self.static.update(pair.camera_name, pair.T_color_ir):
                self._static_changed = True
        self._send_static()
        now = _clock()
        lifetime_s = cam.lifetime.update(now)
        for stream, ch in cam.streams.items():
            want_image = ch.image.has_sinks()
            want_notes = self.cfg.annotations and ch.annotations.has_sinks()
            want_info = ch.info.has_sinks()
            if (want_image or want_notes or want_info) and ch.rate.due(now):
                wants = (want_image, want_notes, want_info)
                self._send_stream(result, stream, ch, cam.frames[stream], wants)
        want_scene = self.cfg.scene and cam.markers.has_sinks()
        want_tf = self.cfg.publish_tf and self._tf.has_sinks()
        if want_scene or want_tf:
            markers = pair_markers(result, cam.frames["color"])
            if want_scene:
                update = messages.scene_update(markers, pair.camera_name, lifetime_s)
                cam.markers.log(update)
                self._count("scene")
            if want_tf and markers.markers and not self.static.collides(pair.camera_name):
                frames = self.static.frames(pair.camera_name)
                self._tf.log(messages.marker_transforms(markers, frames.marker))
                self._count("tf")

    def _send_stream(
        self,
        result: PairResult,
        stream: Any,
        ch: _StreamChannels,
        frame_id: str,
        wants: tuple[bool, bool, bool],
    ) -> None:
        """One stream's image, annotations and calibration, those that are wanted."""
        want_image, want_notes, want_info = wants
        shown = shown_image(result, stream, self.cfg.image_scale, self.cfg.max_width)
        overlay = image_overlay(result, stream)
        model = (result.pair.color if stream == "color" else result.pair.ir).model
        if want_info and model is not None:
            h, w = shown.image.shape[:2]
            info = messages.camera_calibration(
                model, overlay.stamp_ns, frame_id, (w, h), shown.scale
            )
            ch.info.log(info)
            self._count(f"{stream}_camera_info")
        if want_image:
            jpeg = encode_jpeg(shown.image, self.cfg.jpeg_quality)
            ch.image.log(messages.compressed_image(jpeg, overlay.stamp_ns, frame_id))
            self._count(f"{stream}_image")
        if want_notes:
            ch.annotations.log(messages.image_annotations(overlay, shown.scale, shown.shown_as))
            self._count(f"{stream}_annotations")

    # -- robot frame and status ---------------------------------------------------------------

    def write_robot(self, result: RobotResult) -> None:
        """Send one robot-frame result in the output frame: ``/markers`` and ``/tf``."""
        self._send_static()
        if self._frames_attached and result.frame_id != self._output_frame:
            return  # an unmounted camera's poses: already on its own topics
        if self._markers is None:
            self._markers = SceneUpdateChannel(topics.MARKERS, context=self.context)
        lifetime_s = self._fused_lifetime.update(_clock())
        want_scene = self.cfg.scene and self._markers.has_sinks()
        want_tf = self.cfg.publish_tf and self._tf.has_sinks()
        if not (want_scene or want_tf):
            return
        markers = robot_markers(result)
        if want_scene:
            self._markers.log(messages.scene_update(markers, "fused", lifetime_s))
            self._count("fused_scene")
        if want_tf and markers.markers:
            self._tf.log(messages.marker_transforms(markers, fused_marker_frame))
            self._count("fused_tf")

    def write_status(self, snapshot: dict[str, Any]) -> None:
        """Send the daemon's status as JSON (and ``/tf_static`` to a new subscriber)."""
        self._send_static()
        if self._status is not None and self._status.has_sinks():
            self._status.log(messages.status_json(snapshot))
            self._count("status")

    def close(self) -> None:
        """Stop the server: clients are disconnected, and the channels go with the context."""
        if self._closed:
            return
        self._closed = True
        try:
            self.server.stop()
        except Exception:
            log.debug("foxglove: stopping the server failed", exc_info=True)


def _finite(T: Transform) -> bool:
    return bool(np.isfinite(T.R).all() and np.isfinite(T.t).all())
