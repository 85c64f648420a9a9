"""The configuration of the robot frame: a camera's ``mount``, the top-level ``robot:`` section.

A camera's ``mount`` is ``T_parent_<prefix>link``, in REP 103 terms: metres,
radians, the parent's body axes (x forward, y left, z up). The rotation is
either ``rpy`` (roll about x, then pitch about y, then yaw about z, all about
the parent's fixed axes: ``R = Rz(yaw) Ry(pitch) Rx(roll)``, as URDF and
``static_transform_publisher`` read it) or a unit quaternion ``q: [x, y, z, w]``.

``robot.transforms`` adds static edges between robot frames, for a camera that
sits on another part of the robot (``mast_link`` on ``base_link``): every
mounted camera's parent must then lead to the output frame through these edges.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ..frame_ids import frame_id_problem
from ..geometry import Transform
from ..schema import check, in_range
from ..small_arrays import norm

#: How far from 1 a configured quaternion's length may be (rounded decimals in a file).
UNIT_QUAT_TOLERANCE = 1e-3
#: The farthest a static edge may reach, metres. A camera or a robot part farther than
#: this from its parent is a unit mistake (millimetres for metres) or a typo; a robot
#: of a hundred metres is not a robot retrocam serves.
MAX_EDGE_M = 100.0
#: The largest roll, pitch or yaw, radians: one turn. Beyond it the angle is in degrees.
MAX_ANGLE_RAD = 2.0 * math.pi


def _finite(values: tuple[float, ...] | None, what: str) -> None:
    if values is not None and not all(math.isfinite(v) for v in values):
        msg = f"{what}: every value must be a finite number"
        raise ValueError(msg)


def _frame(name: str, what: str) -> None:
    if (problem := frame_id_problem(name)) is not None:
        msg = f"{what}: {problem}"
        raise ValueError(msg)


def _tolerance(value: float | None) -> str | None:
    """Check: 0 < value <= 1000.

    ``stamp_tolerance_ms`` of 0 would make no two free-running cameras' stamps one instant.
    """
    if value is None or 0.0 < value <= 1000.0:
        return None
    return "must be above 0 and at most 1000 (with 0 no two cameras' stamps are ever one instant)"


@dataclass(frozen=True)
class Pose:
    """A static transform ``T_parent_child``: translation and rotation (``rpy`` or ``q``)."""

    xyz: tuple[float, float, float] = field(
        default=(0.0, 0.0, 0.0), metadata={"doc": "translation in metres, in the parent's axes"}
    )
    rpy: tuple[float, float, float] | None = field(
        default=None,
        metadata={
            "doc": "roll, pitch, yaw in radians about the parent's fixed x, y, z axes "
            "(URDF's order); null with q, or for no rotation"
        },
    )
    q: tuple[float, float, float, float] | None = field(
        default=None,
        metadata={"doc": "the rotation as a unit quaternion [x, y, z, w], instead of rpy"},
    )

    def __post_init__(self) -> None:
        _finite(self.xyz, "xyz")
        _finite(self.rpy, "rpy")
        _finite(self.q, "q")
        if (far := max(abs(v) for v in self.xyz)) > MAX_EDGE_M:
            msg = (
                f"xyz: {far:g} m from the parent; a static edge is at most {MAX_EDGE_M:g} m "
                "(metres, not millimetres)"
            )
            raise ValueError(msg)
        if self.rpy is not None and (turn := max(abs(v) for v in self.rpy)) > MAX_ANGLE_RAD:
            msg = (
                f"rpy: {turn:g} rad is more than a turn; angles are radians, not degrees "
                f"(at most {MAX_ANGLE_RAD:.4g})"
            )
            raise ValueError(msg)
        if self.rpy is not None and self.q is not None:
            msg = "give the rotation as rpy or as q, not both"
            raise ValueError(msg)
        if self.q is not None and abs(norm(self.q) - 1.0) > UNIT_QUAT_TOLERANCE:
            length = norm(self.q)
            msg = (
                f"q: a rotation is a unit quaternion [x, y, z, w]; this one has length {length:.4g}"
            )
            raise ValueError(msg)

    @property
    def transform(self) -> Transform:
        """``T_parent_child``."""
        if self.q is not None:
            return Transform.from_quat(self.q, self.xyz)
        return Transform.from_euler_xyz(self.rpy or (0.0, 0.0, 0.0), self.xyz)


@dataclass(frozen=True)
class MountConfig(Pose):
    """Where a camera sits on the robot: ``T_parent_<prefix>link``."""

    parent: str = field(
        default="base_link", metadata={"doc": "the robot frame the camera is mounted on"}
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        _frame(self.parent, "parent")


@dataclass(frozen=True)
class StaticTransformConfig(Pose):
    """One more static edge of the robot's frame tree: ``T_parent_child``."""

    parent: str = field(default="base_link", metadata={"doc": "the parent frame"})
    child: str = field(default="", metadata={"doc": "the child frame (required)"})

    def __post_init__(self) -> None:
        super().__post_init__()
        _frame(self.parent, "parent")
        _frame(self.child, "child")
        if self.parent == self.child:
            msg = f"child: {self.child!r} cannot be its own parent"
            raise ValueError(msg)


@dataclass(frozen=True)
class RobotConfig:
    """Poses in the robot's frame, and one answer per marker across mounted cameras."""

    enabled: bool = field(
        default=True,
        metadata={
            "doc": "false: no robot-frame results, even with mounts (the frame tree is "
            "still published)"
        },
    )
    output_frame: str | None = field(
        default=None,
        metadata={
            "doc": "the frame robot-frame poses are given in; null: the root of the mounts' "
            "tree (base_link for the default parent)"
        },
    )
    stamp_tolerance_ms: float = field(
        default=16.0,
        metadata={
            **check(_tolerance),
            "doc": "pairs of different cameras whose host stamps lie within this are one "
            "instant (16 ms: half a 30 fps period, so free-running cameras always match)",
        },
    )
    wait_ms: float | None = field(
        default=None,
        metadata={
            **check(in_range(0.0, 1000.0)),
            "doc": "the longest an instant waits for another camera that saw one of its "
            "markers recently; null: one frame interval, as observed per camera",
        },
    )
    recent_frames: int = field(
        default=3,
        metadata={
            **check(in_range(1, 1000)),
            "doc": "a camera is waited for on a marker it saw within its last this many pairs",
        },
    )
    gate_probability: float = field(
        default=0.999,
        metadata={
            **check(in_range(0.5, 0.999999)),
            "doc": "cameras whose poses of a marker lie beyond this chi-square quantile "
            "(6 dof) are inconsistent: the most certain one is published, not an average",
        },
    )
    transforms: tuple[StaticTransformConfig, ...] = field(
        default=(),
        metadata={
            "doc": "more static edges, each {parent, child, xyz, rpy or q} read as a mount "
            "is, such as mast_link on base_link, for cameras mounted on frames other than "
            "the output frame"
        },
    )
    queue_size: int = field(
        default=64,
        metadata={
            **check(in_range(1, 100_000)),
            "doc": "camera results waiting for the robot-frame fuser",
        },
    )

    def __post_init__(self) -> None:
        if self.output_frame is not None:
            _frame(self.output_frame, "output_frame")
