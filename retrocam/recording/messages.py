"""Building and reading the ROS messages of a recording.

Messages are the dataclasses of a rosbags typestore. Readers get messages from
bags of any ROS version, so field access here accepts both ROS 2 spellings
(``k``, ``d``) and ROS 1 spellings (``K``, ``D``).
"""

from __future__ import annotations

from functools import cache
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_typestore

from ..camera_model import CameraModel
from ..geometry import Transform

#: The typestore recordings are written with (message layouts are the same in every ROS 2 LTS).
WRITE_STORE = Stores.ROS2_JAZZY


@cache
def typestore() -> Any:
    """The ROS 2 typestore used for writing."""
    return get_typestore(WRITE_STORE)


def msg_class(msgtype: str) -> Any:
    """The message class of ``msgtype`` (``sensor_msgs/msg/Image``)."""
    return typestore().types[msgtype]


def ns_to_time(ns: int) -> Any:
    """A ``builtin_interfaces/msg/Time`` for ``ns`` nanoseconds."""
    sec, nanosec = divmod(int(ns), 1_000_000_000)
    return msg_class("builtin_interfaces/msg/Time")(sec=sec, nanosec=nanosec)


def time_to_ns(stamp: Any) -> int:
    """Nanoseconds of a ROS 2 ``Time`` (sec, nanosec) or ROS 1 ``time`` (sec, nanosec)."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def header(stamp_ns: int, frame_id: str) -> Any:
    """A ``std_msgs/msg/Header``."""
    return msg_class("std_msgs/msg/Header")(stamp=ns_to_time(stamp_ns), frame_id=frame_id)


def camera_info(model: CameraModel, stamp_ns: int, frame_id: str) -> Any:
    """A ``sensor_msgs/msg/CameraInfo`` of a monocular, unrectified camera."""
    roi = msg_class("sensor_msgs/msg/RegionOfInterest")(
        x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
    )
    return msg_class("sensor_msgs/msg/CameraInfo")(
        header=header(stamp_ns, frame_id),
        height=model.height,
        width=model.width,
        distortion_model=model.distortion_model,
        d=np.asarray(model.D, dtype=np.float64).copy(),
        k=np.asarray(model.K, dtype=np.float64).reshape(9).copy(),
        r=np.eye(3).reshape(9),
        p=model.projection_matrix().reshape(12),
        binning_x=0,
        binning_y=0,
        roi=roi,
    )


def transform_stamped(T_parent_child: Transform, parent: str, child: str, stamp_ns: int) -> Any:
    """A ``geometry_msgs/msg/TransformStamped`` for ``T_parent_child``."""
    x, y, z, w = T_parent_child.quat
    tx, ty, tz = T_parent_child.t
    return msg_class("geometry_msgs/msg/TransformStamped")(
        header=header(stamp_ns, parent),
        child_frame_id=child,
        transform=msg_class("geometry_msgs/msg/Transform")(
            translation=msg_class("geometry_msgs/msg/Vector3")(
                x=float(tx), y=float(ty), z=float(tz)
            ),
            rotation=msg_class("geometry_msgs/msg/Quaternion")(
                x=float(x), y=float(y), z=float(z), w=float(w)
            ),
        ),
    )


def tf_message(transforms: list[Any]) -> Any:
    """A ``tf2_msgs/msg/TFMessage``."""
    return msg_class("tf2_msgs/msg/TFMessage")(transforms=transforms)


def string_message(text: str) -> Any:
    """A ``std_msgs/msg/String``."""
    return msg_class("std_msgs/msg/String")(data=text)


def transform_of(ts: Any) -> tuple[str, str, Transform]:
    """``(parent, child, T_parent_child)`` of a ``TransformStamped`` of any ROS version."""
    tr = ts.transform
    q = (tr.rotation.x, tr.rotation.y, tr.rotation.z, tr.rotation.w)
    t = (tr.translation.x, tr.translation.y, tr.translation.z)
    parent = str(ts.header.frame_id).lstrip("/")
    return parent, str(ts.child_frame_id).lstrip("/"), Transform.from_quat(q, t)
