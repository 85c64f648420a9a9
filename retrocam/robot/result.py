"""What the robot-frame stage produces: one pose per marker in the output frame, across cameras."""

from __future__ import annotations

from dataclasses import dataclass

from ..geometry import FloatArray, Transform
from ..small_arrays import norm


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
        consistent: whether the cameras' poses agreed within their covariances (the
            chi-square gate of ``robot.gate_probability``); None unless two or more
            cameras saw it with covariances. When False the published pose is the most
            certain camera's own (weight 1), not an average.
        cameras_d2: the chi-square statistic of that test (``6 (n - 1)`` degrees of freedom
            for ``n`` cameras), None when not computed.
    """

    id: int
    T_frame_marker: Transform
    cov: FloatArray | None
    size_m: float
    contributions: tuple[Contribution, ...]
    consistent: bool | None = None
    cameras_d2: float | None = None

    @property
    def cameras(self) -> tuple[str, ...]:
        """The cameras that contributed, in camera-name order."""
        return tuple(c.camera for c in self.contributions)

    @property
    def distance_m(self) -> float:
        """Distance from the output frame's origin to the marker centre."""
        return norm(self.T_frame_marker.t)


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
