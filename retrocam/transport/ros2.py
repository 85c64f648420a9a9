"""Fused marker poses as standard ROS 2 messages, CDR-encoded with rosbags.

Per frame pair a ``geometry_msgs/msg/PoseArray`` (header: the pair's stamp and
the camera's colour optical frame; one pose per marker, in the order of the
output contract) and a ``std_msgs/msg/Int32MultiArray`` with the marker ids in
the same order. Published under ``<prefix>/<camera>/marker_poses`` and
``.../marker_ids``, which zenoh-bridge-ros2dds maps to the ROS 2 topics
``/<prefix>/<camera>/marker_poses`` and ``/<prefix>/<camera>/marker_ids``.
"""

from __future__ import annotations

from typing import Any

from ..frame_ids import optical_frame
from ..recording.messages import header, msg_class, typestore
from ..result import PairResult

POSES_TYPE = "geometry_msgs/msg/PoseArray"
IDS_TYPE = "std_msgs/msg/Int32MultiArray"


def pose_array(result: PairResult) -> Any:
    """The PoseArray of one result."""
    Pose = msg_class("geometry_msgs/msg/Pose")
    Point = msg_class("geometry_msgs/msg/Point")
    Quaternion = msg_class("geometry_msgs/msg/Quaternion")
    poses = []
    for m in result.markers:
        t, q = m.T_color_marker.t, m.T_color_marker.quat
        poses.append(
            Pose(
                position=Point(x=float(t[0]), y=float(t[1]), z=float(t[2])),
                orientation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
            )
        )
    frame_id = result.pair.color.frame_id or optical_frame(result.pair.camera_name, "color")
    return msg_class(POSES_TYPE)(header=header(result.pair.stamp_ns, frame_id), poses=poses)


def marker_ids(result: PairResult) -> Any:
    """The ids of one result's markers, in PoseArray order."""
    import numpy as np

    layout = msg_class("std_msgs/msg/MultiArrayLayout")(dim=[], data_offset=0)
    data = np.array([m.id for m in result.markers], dtype=np.int32)
    return msg_class(IDS_TYPE)(layout=layout, data=data)


def encode(msg: Any, msgtype: str) -> bytes:
    """CDR bytes of ``msg`` (what a ROS 2 node puts on the wire)."""
    return bytes(typestore().serialize_cdr(msg, msgtype))


def decode(data: bytes, msgtype: str) -> Any:
    """The message in CDR ``data``."""
    return typestore().deserialize_cdr(data, msgtype)
