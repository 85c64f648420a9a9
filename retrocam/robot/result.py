"""What the robot-frame stage produces: one pose per marker in the output frame, across cameras."""

from __future__ import annotations

from dataclasses import dataclass

from ..geometry import FloatArray, Transform


@dataclass(frozen=True, eq=False)
class Contribution:
    """One camera's view of a marker, moved into the output frame.

    Attributes:
        camera: the camera's configured name.
        seq: the pair's sequence number in that camera.
        stamp_ns: the pair's host stamp (``FramePair.host_stamp_ns``).
        T_frame_marker: that camera's pose of the marker in the output frame.
        cov: its 6x6 covariance in the output frame (``fuse.POSE_COVARIANCE`` order), or None.
        weight: its share of the published pose, 0..1.
    """

    camera: str
    seq: int
    stamp_ns: int
    T_frame_marker: Transform
    cov: FloatArray | None
    weight: float


@dataclass(frozen=True, eq=False)
class RobotMarker:
    """One marker's pose in the output frame, fused over the cameras that saw it.

    Attributes:
        id: marker id.
        T_frame_marker: the published pose in the output frame.
        cov: its 6x6 covariance (``fuse.POSE_COVARIANCE`` order), or None.
        size_m: the marker's side length.
        contributions: each camera's pose, in camera-name order.
    """

    id: int
    T_frame_marker: Transform
    cov: FloatArray | None
    size_m: float
    contributions: tuple[Contribution, ...]


@dataclass(frozen=True, eq=False)
class RobotResult:
    """The markers of one instant in the output frame.

    Attributes:
        frame_id: the output frame (``base_link``, or a camera's colour optical
            frame for a camera without a mount).
        stamp_ns: host time of the instant (the latest contributing pair's host stamp).
        markers: sorted by id.
    """

    frame_id: str
    stamp_ns: int
    markers: tuple[RobotMarker, ...]
