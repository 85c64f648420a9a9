"""Marker poses as standard ROS 2 messages (rosbags' ROS 2 store), and their CDR bytes.

Two sources give markers to publish, and both become a ``MarkerSet`` first:

- a camera's ``PairResult``: poses in that camera's colour optical frame
  (``pair_markers``);
- a ``RobotResult``: one pose per marker fused across cameras, in the output
  frame (``robot_markers``).

Every message of a set carries the same header: the host stamp
(``FramePair.host_stamp_ns``, or the robot result's) and the set's frame. The
builders here make the poses, ids and per-marker covariance messages;
``markers.py`` the RViz/Foxglove drawing, ``tf.py`` the transforms and
``diagnostics.py`` the status. Which topic carries which is in
``docs/ros2.md`` and ``outputs/zenoh.py``.

**Ids beside a PoseArray.** ``geometry_msgs/PoseArray`` has no ids, and the
standard messages have no stamped integer array (vision_msgs is not in the
standard set). ``marker_points`` is therefore a ``sensor_msgs/PointCloud2``
with the PoseArray's exact header and one point per pose, in the same order:
fields ``x y z`` (float32, the marker's centre) and ``id`` (int32). A
subscriber pairs the two by header stamp with message_filters' exact-time
policy, and RViz and Foxglove draw the points. ``std_msgs/Int32MultiArray``
(``marker_ids``) stays for existing users; it has no header, so it pairs with
the PoseArray only by arrival order.

**Covariance.** ``geometry_msgs/PoseWithCovariance`` wants a row-major 6x6
over ``x y z`` and rotations about the fixed ``X Y Z`` axes of the header's
frame; tf2's covariance transform (``blockdiag(R, R)``) takes the position
error as additive in that frame and the rotation error as a left (fixed-axis)
perturbation. retrocam's convention (``fuse.POSE_COVARIANCE``) is that one:
``t = t_hat + dt`` and ``R = Exp(dtheta) @ R_hat`` with both in the frame the
pose is given in, in the same order. So the matrix is published as it is, and
``tests/ros2/test_messages.py`` checks it by sampling. robot_localization reads
the rotation block as roll/pitch/yaw variances, a linearisation it makes for
every source; it is exact for small rotations about the fixed axes.

**Non-finite values.** A pose or covariance holding NaN or infinity (a
degenerate PnP, a singular information matrix, arithmetic on either) would be
taken as a value by tf2 and robot_localization and poison their state. Such a
marker is left out of every message of its set (``MarkerSet.dropped`` lists
its id, and the zenoh output counts it in ``/diagnostics``); a non-finite or
non-positive marker size is taken as unknown.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from ..frame_ids import optical_frame
from ..geometry import FloatArray, Transform
from ..recording.messages import header, msg_class, typestore
from ..result import PairResult
from ..robot.result import RobotResult

POSE_ARRAY = "geometry_msgs/msg/PoseArray"
MARKER_IDS = "std_msgs/msg/Int32MultiArray"
MARKER_POINTS = "sensor_msgs/msg/PointCloud2"
POSE_WITH_COVARIANCE = "geometry_msgs/msg/PoseWithCovarianceStamped"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"

#: The earlier names of the two types the bridge keys carried (kept for their readers).
POSES_TYPE = POSE_ARRAY
IDS_TYPE = MARKER_IDS

#: ``marker_points``: one little-endian point of 16 bytes per marker.
POINT_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("id", "<i4")])
#: Its ``PointField`` rows: name, byte offset, datatype (7 FLOAT32, 5 INT32).
_POINT_FIELDS = (("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("id", 12, 5))


@dataclass(frozen=True, eq=False)
class MarkerView:
    """One marker as every message needs it.

    Attributes:
        id: marker id.
        T_frame_marker: its pose in the set's frame.
        cov: 6x6 covariance (``fuse.POSE_COVARIANCE``) in that frame, or None.
        size_m: the marker's side length, None when unknown.
        sources: which streams saw it (``color``, ``ir``); empty for a fused set.
    """

    id: int
    T_frame_marker: Transform
    cov: FloatArray | None
    size_m: float | None
    sources: tuple[str, ...] = ()

    @cached_property
    def quat(self) -> FloatArray:
        """The pose's rotation as (x, y, z, w), computed once for every message of the set."""
        return self.T_frame_marker.quat


@dataclass(frozen=True, eq=False)
class MarkerSet:
    """The markers of one pair or one robot result, in one frame at one stamp.

    Attributes:
        frame_id: ``header.frame_id`` of every message made from the set.
        stamp_ns: ``header.stamp`` (host clock, ns since the UNIX epoch).
        markers: in the order of the source (the output contract's, or by id).
    """

    frame_id: str
    stamp_ns: int
    markers: tuple[MarkerView, ...]
    dropped: tuple[int, ...] = ()


def _size(value: float | None) -> float | None:
    """A usable side length, or None (unknown) for a missing, non-finite or non-positive one."""
    if value is None:
        return None
    v = float(value)
    return v if math.isfinite(v) and v > 0 else None


def _size_of(m: Any) -> float | None:
    for stream in (m.color, m.ir):
        if stream is not None and (size := _size(stream.detection.size_m)) is not None:
            return size
    return None


def finite(view: MarkerView) -> bool:
    """True when the marker's pose, and its covariance if it has one, hold only finite numbers."""
    T = view.T_frame_marker
    if not (np.isfinite(T.R).all() and np.isfinite(T.t).all()):
        return False
    return view.cov is None or bool(np.isfinite(np.asarray(view.cov, dtype=np.float64)).all())


def _marker_set(frame_id: str, stamp_ns: int, views: Any) -> MarkerSet:
    """A set of the finite ``views``; the ids of the others in ``dropped`` (module docstring)."""
    kept: list[MarkerView] = []
    dropped: list[int] = []
    for v in views:
        if finite(v):
            kept.append(v)
        else:
            dropped.append(v.id)
    return MarkerSet(frame_id, stamp_ns, tuple(kept), tuple(dropped))


def pair_markers(result: PairResult, frame_id: str | None = None) -> MarkerSet:
    """One camera's markers, in its colour optical frame, at the pair's host stamp.

    ``frame_id`` names that frame; None takes the colour frame's own
    (``Frame.frame_id``, else the default name). A caller that publishes the
    frame tree passes the tree's name, so that messages and TF agree for a
    camera with its own ``frame_prefix``.
    """
    pair = result.pair
    frame_id = frame_id or pair.color.frame_id or optical_frame(pair.camera_name, "color")
    views = (
        MarkerView(m.id, m.T_color_marker, m.cov, _size_of(m), tuple(m.sources))
        for m in result.markers
    )
    return _marker_set(frame_id, pair.host_stamp_ns, views)


def robot_markers(result: RobotResult) -> MarkerSet:
    """The fused markers of one robot result, in the output frame."""
    views = (MarkerView(m.id, m.T_frame_marker, m.cov, _size(m.size_m)) for m in result.markers)
    return _marker_set(result.frame_id, result.stamp_ns, views)


def pose(T: Transform, quat: FloatArray | None = None) -> Any:
    """A ``geometry_msgs/msg/Pose`` of ``T`` (``quat``: its rotation, when known already)."""
    t, q = T.t, T.quat if quat is None else quat
    return msg_class("geometry_msgs/msg/Pose")(
        position=msg_class("geometry_msgs/msg/Point")(x=float(t[0]), y=float(t[1]), z=float(t[2])),
        orientation=msg_class("geometry_msgs/msg/Quaternion")(
            x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])
        ),
    )


def pose_array(markers: MarkerSet) -> Any:
    """The ``PoseArray`` of a set: one pose per marker, in set order."""
    return msg_class(POSE_ARRAY)(
        header=header(markers.stamp_ns, markers.frame_id),
        poses=[pose(m.T_frame_marker, m.quat) for m in markers.markers],
    )


def marker_ids(markers: MarkerSet) -> Any:
    """The ids in PoseArray order as ``std_msgs/Int32MultiArray`` (no header)."""
    layout = msg_class("std_msgs/msg/MultiArrayLayout")(dim=[], data_offset=0)
    data = np.array([m.id for m in markers.markers], dtype=np.int32)
    return msg_class(MARKER_IDS)(layout=layout, data=data)


def marker_points(markers: MarkerSet) -> Any:
    """The stamped ids: a ``PointCloud2`` with the PoseArray's header, one point per pose."""
    Field = msg_class("sensor_msgs/msg/PointField")
    pts = np.zeros(len(markers.markers), dtype=POINT_DTYPE)
    for i, m in enumerate(markers.markers):
        pts[i] = (*(float(v) for v in m.T_frame_marker.t), m.id)
    fields = [
        Field(name=name, offset=offset, datatype=kind, count=1)
        for name, offset, kind in _POINT_FIELDS
    ]
    return msg_class(MARKER_POINTS)(
        header=header(markers.stamp_ns, markers.frame_id),
        height=1,
        width=len(pts),
        fields=fields,
        is_bigendian=False,
        point_step=POINT_DTYPE.itemsize,
        row_step=POINT_DTYPE.itemsize * len(pts),
        data=np.frombuffer(pts.tobytes(), dtype=np.uint8).copy(),
        is_dense=True,
    )


def ros_covariance(cov: FloatArray) -> FloatArray:
    """``PoseWithCovariance.covariance`` (36 doubles, row-major) of a retrocam covariance.

    The two conventions agree (module docstring), so this flattens, after
    checking the shape and symmetrising the float noise of the producer away.
    """
    c = np.asarray(cov, dtype=np.float64)
    if c.shape != (6, 6):
        msg = f"a pose covariance is 6x6, got shape {c.shape}"
        raise ValueError(msg)
    return np.ascontiguousarray(0.5 * (c + c.T)).reshape(36)


def pose_with_covariance(markers: MarkerSet, marker: MarkerView) -> Any | None:
    """``PoseWithCovarianceStamped`` of one marker, None when it has no covariance.

    A pose without a covariance is not published this way: a zero matrix
    would tell robot_localization the pose is exact.
    """
    if marker.cov is None:
        return None
    body = msg_class("geometry_msgs/msg/PoseWithCovariance")(
        pose=pose(marker.T_frame_marker, marker.quat), covariance=ros_covariance(marker.cov)
    )
    return msg_class(POSE_WITH_COVARIANCE)(
        header=header(markers.stamp_ns, markers.frame_id), pose=body
    )


def encode(msg: Any, msgtype: str) -> bytes:
    """CDR bytes of ``msg`` with the encapsulation header (what a ROS 2 node puts on the wire)."""
    return bytes(typestore().serialize_cdr(msg, msgtype))


def decode(data: bytes, msgtype: str) -> Any:
    """The message in CDR ``data``."""
    return typestore().deserialize_cdr(data, msgtype)
