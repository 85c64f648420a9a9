"""Build bags the way other tools write them, from rendered pairs, with rosbags.

- realsense-ros (ROS 2 wrapper 4.x): ``/camera/camera/color/image_raw`` (rgb8),
  ``/camera/camera/infra1/image_rect_raw`` (mono8), their camera_info, and a
  ``/tf_static`` tree through ``camera_link``; ROS 1 wrapper: ``/camera/...``.
- kinect2_bridge (ROS 1): ``/kinect2/hd/image_color`` (bgr8), ``/kinect2/sd/image_ir``
  (16UC1), camera_info, and the calibration broadcast on ``/tf`` between the
  optical frames.

Colour and IR are published separately, as the drivers do: each message is
logged at its own receive time, a few milliseconds after its stamp.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from retrocam.camera_model import CameraModel
from retrocam.frames import FramePair
from retrocam.geometry import Transform

TS2 = get_typestore(Stores.ROS2_JAZZY)
TS1 = get_typestore(Stores.ROS1_NOETIC)
# rosbags' Noetic store lacks tf2_msgs; register it from its .msg definition.
TS1.register(
    get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage")
)

# realsense-ros frames: camera_link (x forward, z up) to each optical frame.
LINK_TO_OPTICAL = Transform.from_quat((-0.5, 0.5, -0.5, 0.5))


class BagBuilder:
    """Writes messages to a ROS 1 or ROS 2 bag with the matching typestore."""

    def __init__(self, path: Path, ros: int, storage: str = "mcap") -> None:
        self.ros = ros
        self.ts = TS1 if ros == 1 else TS2
        if ros == 1:
            self.writer: Any = Writer1(path)
        else:
            plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
            self.writer = Writer2(path, version=9, storage_plugin=plugin)
        self.writer.open()
        self.conns: dict[str, Any] = {}

    def msg(self, name: str, **fields: Any) -> Any:
        return self.ts.types[name](**fields)

    def time(self, ns: int) -> Any:
        sec, nsec = divmod(ns, 1_000_000_000)
        return self.msg("builtin_interfaces/msg/Time", sec=sec, nanosec=nsec)

    def header(self, ns: int, frame_id: str) -> Any:
        if self.ros == 1:
            return self.msg("std_msgs/msg/Header", seq=0, stamp=self.time(ns), frame_id=frame_id)
        return self.msg("std_msgs/msg/Header", stamp=self.time(ns), frame_id=frame_id)

    def write(self, topic: str, msgtype: str, log_ns: int, msg: Any) -> None:
        if topic not in self.conns:
            self.conns[topic] = self.writer.add_connection(topic, msgtype, typestore=self.ts)
        data = (
            self.ts.serialize_ros1(msg, msgtype)
            if self.ros == 1
            else self.ts.serialize_cdr(msg, msgtype)
        )
        self.writer.write(self.conns[topic], log_ns, data)

    def image(
        self, topic: str, log_ns: int, stamp: int, frame_id: str, img: np.ndarray, encoding: str
    ) -> None:
        pixels = cv2.cvtColor(img, cv2.COLOR_BGR2RGB) if encoding == "rgb8" else img
        pixels = np.ascontiguousarray(pixels)
        step = pixels.shape[1] * pixels.itemsize * (pixels.shape[2] if pixels.ndim == 3 else 1)
        msg = self.msg(
            "sensor_msgs/msg/Image",
            header=self.header(stamp, frame_id),
            height=pixels.shape[0],
            width=pixels.shape[1],
            encoding=encoding,
            is_bigendian=0,
            step=step,
            data=pixels.view(np.uint8).reshape(-1),
        )
        self.write(topic, "sensor_msgs/msg/Image", log_ns, msg)

    def compressed(
        self, topic: str, log_ns: int, stamp: int, frame_id: str, img: np.ndarray, fmt: str
    ) -> None:
        ext = ".jpg" if "jpeg" in fmt else ".png"
        ok, buf = cv2.imencode(ext, img)
        assert ok
        msg = self.msg(
            "sensor_msgs/msg/CompressedImage",
            header=self.header(stamp, frame_id),
            format=fmt,
            data=np.asarray(buf, np.uint8).reshape(-1),
        )
        self.write(topic, "sensor_msgs/msg/CompressedImage", log_ns, msg)

    def camera_info(
        self, topic: str, log_ns: int, stamp: int, frame_id: str, cam: CameraModel
    ) -> None:
        roi = self.msg(
            "sensor_msgs/msg/RegionOfInterest",
            x_offset=0,
            y_offset=0,
            height=0,
            width=0,
            do_rectify=False,
        )
        arrays = {
            "d": np.asarray(cam.D),
            "k": cam.K.reshape(9),
            "r": np.eye(3).reshape(9),
            "p": cam.projection_matrix().reshape(12),
        }
        if self.ros == 1:
            arrays = {k.upper(): v for k, v in arrays.items()}
        msg = self.msg(
            "sensor_msgs/msg/CameraInfo",
            header=self.header(stamp, frame_id),
            height=cam.height,
            width=cam.width,
            distortion_model=cam.distortion_model,
            binning_x=0,
            binning_y=0,
            roi=roi,
            **arrays,
        )
        self.write(topic, "sensor_msgs/msg/CameraInfo", log_ns, msg)

    def tf(self, topic: str, log_ns: int, edges: list[tuple[str, str, Transform]]) -> None:
        transforms = []
        for parent, child, T in edges:
            x, y, z, w = T.quat
            transforms.append(
                self.msg(
                    "geometry_msgs/msg/TransformStamped",
                    header=self.header(log_ns, parent),
                    child_frame_id=child,
                    transform=self.msg(
                        "geometry_msgs/msg/Transform",
                        translation=self.msg(
                            "geometry_msgs/msg/Vector3", x=T.t[0], y=T.t[1], z=T.t[2]
                        ),
                        rotation=self.msg("geometry_msgs/msg/Quaternion", x=x, y=y, z=z, w=w),
                    ),
                )
            )
        self.write(
            topic,
            "tf2_msgs/msg/TFMessage",
            log_ns,
            self.msg("tf2_msgs/msg/TFMessage", transforms=transforms),
        )

    def close(self) -> None:
        self.writer.close()


def realsense_bag(
    path: Path,
    pairs: list[FramePair],
    ros: int = 2,
    storage: str = "mcap",
    compressed: bool = False,
) -> Path:
    """A realsense-ros recording of ``pairs``; returns the path to replay."""
    ns = "/camera/camera" if ros == 2 else "/camera"
    bag = BagBuilder(path, ros, storage)
    T_link_color = Transform(t=np.array([0.0, 0.015, 0.0])) @ LINK_TO_OPTICAL
    # infra1 shares the depth origin; colour sits beside it. T_color_ir must equal the pair's.
    T_link_ir = T_link_color @ pairs[0].T_color_ir
    t0 = pairs[0].color.stamp_ns
    bag.tf(
        "/tf_static",
        t0,
        [
            ("camera_link", "camera_color_frame", Transform(t=T_link_color.t)),
            ("camera_color_frame", "camera_color_optical_frame", Transform(T_link_color.R)),
            ("camera_link", "camera_infra1_frame", Transform(t=T_link_ir.t)),
            ("camera_infra1_frame", "camera_infra1_optical_frame", Transform(T_link_ir.R)),
        ],
    )
    for p in pairs:
        c, i = p.color, p.ir
        if compressed:
            bag.compressed(
                f"{ns}/color/image_raw/compressed",
                c.stamp_ns + 4_000_000,
                c.stamp_ns,
                "camera_color_optical_frame",
                c.image,
                "rgb8; jpeg compressed bgr8",
            )
        else:
            bag.image(
                f"{ns}/color/image_raw",
                c.stamp_ns + 4_000_000,
                c.stamp_ns,
                "camera_color_optical_frame",
                c.image,
                "rgb8",
            )
        bag.camera_info(
            f"{ns}/color/camera_info",
            c.stamp_ns + 4_000_001,
            c.stamp_ns,
            "camera_color_optical_frame",
            c.model,
        )
        bag.image(
            f"{ns}/infra1/image_rect_raw",
            i.stamp_ns + 3_000_000,
            i.stamp_ns,
            "camera_infra1_optical_frame",
            i.image,
            "mono8",
        )
        bag.camera_info(
            f"{ns}/infra1/camera_info",
            i.stamp_ns + 3_000_001,
            i.stamp_ns,
            "camera_infra1_optical_frame",
            i.model,
        )
    bag.close()
    return path


def kinect2_bag(path: Path, pairs: list[FramePair], compressed: bool = False) -> Path:
    """A kinect2_bridge ROS 1 recording of ``pairs`` (16-bit IR, calibration on /tf)."""
    bag = BagBuilder(path, 1)
    for k, p in enumerate(pairs):
        c, i = p.color, p.ir
        if k % 3 == 0:  # kinect2_bridge re-broadcasts its calibration periodically
            bag.tf(
                "/tf",
                c.stamp_ns,
                [("kinect2_rgb_optical_frame", "kinect2_ir_optical_frame", p.T_color_ir)],
            )
        if compressed:
            bag.compressed(
                "/kinect2/hd/image_color/compressed",
                c.stamp_ns + 9_000_000,
                c.stamp_ns,
                "kinect2_rgb_optical_frame",
                c.image,
                "bgr8; jpeg compressed bgr8",
            )
            bag.compressed(
                "/kinect2/sd/image_ir/compressed",
                i.stamp_ns + 2_000_000,
                i.stamp_ns,
                "kinect2_ir_optical_frame",
                i.image,
                "16UC1; png compressed ",
            )
        else:
            bag.image(
                "/kinect2/hd/image_color",
                c.stamp_ns + 9_000_000,
                c.stamp_ns,
                "kinect2_rgb_optical_frame",
                c.image,
                "bgr8",
            )
            bag.image(
                "/kinect2/sd/image_ir",
                i.stamp_ns + 2_000_000,
                i.stamp_ns,
                "kinect2_ir_optical_frame",
                i.image,
                "16UC1",
            )
        bag.camera_info(
            "/kinect2/hd/camera_info",
            c.stamp_ns + 9_000_001,
            c.stamp_ns,
            "kinect2_rgb_optical_frame",
            c.model,
        )
        bag.camera_info(
            "/kinect2/sd/camera_info",
            i.stamp_ns + 2_000_001,
            i.stamp_ns,
            "kinect2_ir_optical_frame",
            i.model,
        )
    bag.close()
    return path
