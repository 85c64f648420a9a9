"""The ROS 2 side of the zenoh output: which message goes on which topic, and when.

With ``ros2: rmw_zenoh`` (the default) or ``bridge``, one node
(``node_name`` in ``ros_namespace``) publishes the topics below. Relative names
are in the node's namespace; ``<camera>`` is the camera's configured name.
Frames are ``frame_ids.py``'s (``<prefix>`` is the camera's frame prefix,
``front_`` by default); every header stamp is the pair's host stamp.

===============================  ========================================  ==============================
topic                            type                                      frame
===============================  ========================================  ==============================
``<camera>/marker_poses``        geometry_msgs/PoseArray                   ``<prefix>color_optical_frame``
``<camera>/marker_points``       sensor_msgs/PointCloud2 (x y z id)        the same header
``<camera>/marker_ids``          std_msgs/Int32MultiArray                  (no header)
``<camera>/marker_<id>/pose``    geometry_msgs/PoseWithCovarianceStamped   ``<prefix>color_optical_frame``
``<camera>/marker_visuals``      visualization_msgs/MarkerArray            ``<prefix>color_optical_frame``
``marker_poses``                 geometry_msgs/PoseArray                   the output frame (base_link)
``marker_points``                sensor_msgs/PointCloud2 (x y z id)        the same header
``marker_ids``                   std_msgs/Int32MultiArray                  (no header)
``marker_<id>/pose``             geometry_msgs/PoseWithCovarianceStamped   the output frame
``marker_visuals``               visualization_msgs/MarkerArray            the output frame
``/tf``                          tf2_msgs/TFMessage                        optical / output frame
``/tf_static``                   tf2_msgs/TFMessage                        the frame tree
``/diagnostics``                 diagnostic_msgs/DiagnosticArray           (none)
===============================  ========================================  ==============================

The ``<camera>/`` topics come with every pair, the others with every
robot-frame result; ``marker_<id>/pose`` only when that marker was seen.
QoS: reliable, volatile, depth 10 (rclcpp's default, which every default
subscriber matches); ``/tf`` depth 100 and ``/tf_static`` transient local,
depth 1, as tf2's broadcasters. ``/diagnostics`` every ``diagnostics_period_s``.

Why each message, and what the tools that read them expect, is in
``docs/ros2.md``. Notes:

- A message is built and encoded only when its topic has a subscriber
  (``has_subscribers``): a robot's CPU is better spent detecting. ``/tf_static``
  is always published: it is transient local, and its cache must hold the
  tree for whoever subscribes later.
- ``/tf`` carries ``<prefix>marker_<id>`` per pair and ``marker_<id>`` per
  robot result in the output frame (``ros2/tf.py``), with ``publish_tf``.
- The robot-frame topics carry only results in the output frame; a camera
  without a mount has its poses on its own topics.
- A marker without a covariance gets no ``marker_<id>/pose``
  (``ros2/messages.py``).
- Colour-IR extrinsics holding NaN or infinity are left off ``/tf_static``
  (logged once); the camera's topics go on.
- A marker whose pose or covariance holds NaN or infinity is left out of
  every message of its set, counted (``markers_not_finite`` in the
  ``<node>: ros2`` status of ``/diagnostics``) and logged once per camera.
- ``marker_<id>/pose`` publishers are bounded: at most ``max_marker_topics``
  exist at once (each is a publisher and a token in the ROS 2 graph, and ids
  come from the scene, false detections included). When the bound is reached,
  the publisher of the id unseen for longest is undeclared for a new id if
  that id has been unseen for ``MARKER_TOPIC_IDLE_S``; otherwise the new id
  gets no topic for now (``marker_topics_refused``, logged once) and keeps
  its place in the arrays and on ``/tf``. An id that returns later is
  declared again as a new publisher (a new entity id, so a new GID, whose
  sequence numbers start at 1 without a subscriber counting a gap).
- ``/diagnostics`` comes from the status snapshots, so it is at most as
  frequent as ``daemon.status_period_s``.

In ``bridge`` mode the keys are zenoh-bridge-ros2dds's, ``<p>/<topic>``
with ``<p>`` the output's ``prefix`` (``ros2/bridge.py``):
``<p>/<camera>/marker_poses`` and ``.../marker_ids`` are the keys earlier
versions published with ``ros2: true``. Set the bridge's ``namespace`` to
``<p>`` to get the topic names above in ROS 2.
"""

from __future__ import annotations

import logging
import time
from collections import OrderedDict
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from ..errors import ConfigError
from ..recording.messages import typestore
from ..result import PairResult
from . import diagnostics, markers, messages, tf
from .qos import Qos

if TYPE_CHECKING:
    from ..robot.frames import FrameTree
    from ..robot.result import RobotResult
    from .node import Ros2Node, TopicPublisher

log = logging.getLogger(__name__)

#: QoS of the marker topics: rclcpp's default, which every subscriber's default matches.
DATA_QOS = Qos(reliable=True, transient_local=False, depth=10)
#: tf2's broadcasters: /tf keeps 100, /tf_static is latched with depth 1.
TF_QOS = Qos(reliable=True, transient_local=False, depth=100)
TF_STATIC_QOS = Qos(reliable=True, transient_local=True, depth=1)
DIAGNOSTICS_QOS = Qos(reliable=True, transient_local=False, depth=10)

#: The namespace of the fused drawings in ``marker_visuals``.
FUSED_NS = "fused"
#: A ``marker_<id>/pose`` publisher unused this long may make room for a new id (seconds).
MARKER_TOPIC_IDLE_S = 10.0

#: The clock of the idle times (a module attribute, so tests can move it).
_clock = time.monotonic


class TopicOptions(Protocol):
    """What the topics take from the output's options (the ``zenoh`` output's ``ZenohOptions``
    has these fields; the transport's options are not imported here, as the transport
    checks ROS names with this package)."""

    @property
    def node_name(self) -> str: ...
    @property
    def diagnostics_period_s(self) -> float: ...
    @property
    def max_marker_topics(self) -> int: ...
    @property
    def publish_tf(self) -> bool: ...


class Ros2Topics:
    """The ROS 2 side of the output: publishers made on first use, messages when subscribed."""

    def __init__(self, node: Ros2Node, cfg: TopicOptions) -> None:
        self.node = node
        self.cfg = cfg
        self.static = tf.StaticTf()
        self.diagnostics = diagnostics.Diagnostics(cfg.node_name, cfg.diagnostics_period_s)
        self._pubs: dict[str, TopicPublisher] = {}
        #: ``marker_<id>/pose`` publishers, least recently used first, with when each was used.
        self._id_pubs: OrderedDict[str, tuple[TopicPublisher, float]] = OrderedDict()
        self._warned: set[str] = set()
        self._unnamed: set[str] = set()
        #: Markers left out of the messages for a NaN or infinite pose or covariance.
        self.nonfinite_markers = 0
        #: Times a marker id found no ``marker_<id>/pose`` topic (``max_marker_topics`` reached).
        self.marker_topics_refused = 0
        # rosbags' type store (the message classes and type hashes every publisher needs)
        # is built here, at the output's start, not on the first result's way out: about
        # 90 ms that would otherwise delay the first pair's messages.
        typestore()

    def pub(self, topic: str, msgtype: str, qos: Qos = DATA_QOS) -> TopicPublisher:
        """The publisher of ``topic`` (declared the first time it is asked for)."""
        p = self._pubs.get(topic)
        if p is None:
            p = self._pubs[topic] = self.node.publisher(topic, msgtype, qos)
        return p

    def attach(self, frames: FrameTree) -> None:
        """Publish ``/tf_static`` and name the cameras' frames from ``frames`` from now on."""
        self.static.attach(frames)

    def _pub_or_none(self, topic: str, msgtype: str, qos: Qos) -> TopicPublisher | None:
        """``pub``, or None for a name ROS 2 refuses (logged once per topic)."""
        try:
            return self.pub(topic, msgtype, qos)
        except ConfigError as exc:
            # A valid namespace can still leave too little room for a long topic name.
            self._warn_once(f"name:{topic}", f"{exc}; the topic is left out")
            return None

    def _send(self, topic: str, msgtype: str, build: Any, qos: Qos = DATA_QOS) -> None:
        p = self._pub_or_none(topic, msgtype, qos)
        if p is not None and p.has_subscribers():
            msg = build()
            if msg is not None:
                p.publish(msg)

    def _markers(self, scope: str, ms: messages.MarkerSet, ns: str) -> None:
        """The per-set topics under ``scope`` ("" for the node's, ``<camera>/`` for a camera's)."""
        self._send(f"{scope}marker_poses", messages.POSE_ARRAY, lambda: messages.pose_array(ms))
        self._send(
            f"{scope}marker_points", messages.MARKER_POINTS, lambda: messages.marker_points(ms)
        )
        self._send(f"{scope}marker_ids", messages.MARKER_IDS, lambda: messages.marker_ids(ms))
        self._send(
            f"{scope}marker_visuals", messages.MARKER_ARRAY, lambda: markers.marker_array(ms, ns)
        )
        for m in ms.markers:
            if m.cov is not None:
                p = self._marker_pub(f"{scope}marker_{m.id}/pose")
                if p is not None and p.has_subscribers():
                    p.publish(messages.pose_with_covariance(ms, m))

    def _marker_pub(self, topic: str) -> TopicPublisher | None:
        """The ``marker_<id>/pose`` publisher of ``topic``, None when the bound refuses one."""
        if self.cfg.max_marker_topics == 0:
            return None  # none wanted: nothing refused, nothing to warn of
        now = _clock()
        entry = self._id_pubs.get(topic)
        if entry is not None:
            self._id_pubs[topic] = (entry[0], now)
            self._id_pubs.move_to_end(topic)
            return entry[0]
        if len(self._id_pubs) >= self.cfg.max_marker_topics:
            oldest = next(iter(self._id_pubs), None)
            if oldest is None or now - self._id_pubs[oldest][1] < MARKER_TOPIC_IDLE_S:
                self.marker_topics_refused += 1
                self._warn_once(
                    "max_marker_topics",
                    f"{self.cfg.max_marker_topics} marker_<id>/pose topics in use "
                    f"(max_marker_topics); {topic} and other new ids get none until some "
                    f"id is unseen for {MARKER_TOPIC_IDLE_S:g} s",
                )
                return None
            old, _ = self._id_pubs.pop(oldest)
            old.close()
        try:
            p = self.node.publisher(topic, messages.POSE_WITH_COVARIANCE, DATA_QOS)
        except ConfigError as exc:  # a long namespace leaves no room for this id's name
            self._warn_once(f"name:{topic}", f"{exc}; the topic is left out")
            return None
        self._id_pubs[topic] = (p, now)
        return p

    def _count_dropped(self, where: str, ms: messages.MarkerSet) -> None:
        if ms.dropped:
            self.nonfinite_markers += len(ms.dropped)
            self._warn_once(
                f"nonfinite:{where}",
                f"{where}: marker(s) {', '.join(map(str, ms.dropped))} with a NaN or infinite "
                "pose or covariance left out of the ROS 2 messages (counted in /diagnostics; "
                "logged once)",
            )

    def write(self, result: PairResult) -> None:
        """One camera's pair: ``/tf_static`` when its extrinsics are new, its topics, ``/tf``."""
        cam = result.pair.camera_name
        if cam in self._unnamed:
            return
        try:
            self.pub(f"{cam}/marker_poses", messages.POSE_ARRAY)
        except ConfigError as exc:
            # A camera name that is no ROS name token (``front-left``): its JSON still goes out.
            self._unnamed.add(cam)
            log.warning("ros2: camera %s gets no ROS 2 topics: %s", cam, exc)
            return
        T_color_ir = result.pair.T_color_ir
        if not (np.isfinite(T_color_ir.R).all() and np.isfinite(T_color_ir.t).all()):
            # A bad calibration read: its NaN on /tf_static would break every lookup
            # through this camera; the colour-frame topics need no IR edge and go on.
            self._warn_once(
                f"extrinsics:{cam}",
                f"camera {cam}: its colour-IR extrinsics hold NaN or infinity; "
                "they are left off /tf_static (logged once)",
            )
        elif self.static.update(cam, T_color_ir):
            p = self.pub("/tf_static", messages.TF_MESSAGE, TF_STATIC_QOS)
            p.publish(self.static.message(result.pair.host_stamp_ns))
        ms = messages.pair_markers(result, self.static.optical_frame(cam))
        self._count_dropped(f"camera {cam}", ms)
        self._markers(f"{cam}/", ms, cam)
        if self.cfg.publish_tf and ms.markers:
            if self.static.collides(cam):
                self._warn_once(
                    cam,
                    f"camera {cam}: its marker frames (empty frame_prefix) would be named like "
                    "the fused ones, so they are left off /tf",
                )
            else:
                child = self.static.frames(cam).marker
                self._send(
                    "/tf", messages.TF_MESSAGE, lambda: tf.marker_transforms(ms, child), TF_QOS
                )

    def write_robot(self, result: RobotResult) -> None:
        """One robot-frame result in the output frame: the fused topics and ``/tf``."""
        tree = self.static.tree
        if tree is not None and result.frame_id != tree.output_frame:
            return  # an unmounted camera's poses: already on its own topics
        ms = messages.robot_markers(result)
        self._count_dropped("robot frame", ms)
        self._markers("", ms, FUSED_NS)
        if self.cfg.publish_tf and ms.markers:
            self._send(
                "/tf",
                messages.TF_MESSAGE,
                lambda: tf.marker_transforms(ms, tf.fused_marker_frame),
                TF_QOS,
            )

    def write_status(self, snapshot: dict[str, Any]) -> None:
        """``/diagnostics`` from a status snapshot, when one is due (``diagnostics_period_s``)."""
        now = time.time_ns()
        if not self.diagnostics.due(now):
            return
        snapshot = {**snapshot, "ros2": self.counters()}
        p = self.pub("/diagnostics", messages.DIAGNOSTIC_ARRAY, DIAGNOSTICS_QOS)
        if p.has_subscribers():
            p.publish(self.diagnostics.message(snapshot, now))
        else:
            # Kept as the baseline, so a subscriber's first message compares with a recent report.
            self.diagnostics.remember(snapshot, now)

    def counters(self) -> dict[str, int]:
        """What ``/diagnostics`` reports of the ROS 2 side itself (``diagnostics.ros2_status``)."""
        return {
            "markers_not_finite": self.nonfinite_markers,
            "marker_topics": len(self._id_pubs),
            "marker_topics_refused": self.marker_topics_refused,
        }

    def _warn_once(self, key: str, text: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            log.warning("ros2: %s", text)

    def close(self) -> None:
        """Undeclare the node and its publishers; the session stays open."""
        self._pubs.clear()
        self._id_pubs.clear()
        self.node.close()
