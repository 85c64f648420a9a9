"""Scenes for synthetic cameras: markers and how they move, in the colour optical frame."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..frames import MarkerTruth
from ..geometry import Transform, average_quaternions, matrix_from_quat

#: A marker facing the camera head-on: its z axis points back at the camera.
FACING_CAMERA = Transform(np.diag([1.0, -1.0, -1.0]))


def facing(
    position: tuple[float, float, float], yaw_deg: float = 0.0, pitch_deg: float = 0.0
) -> Transform:
    """A marker at ``position`` facing the camera, turned about its vertical axis by
    ``yaw_deg`` and tilted about its horizontal axis by ``pitch_deg``."""
    turn = Transform.from_euler_xyz((math.radians(pitch_deg), math.radians(yaw_deg), 0.0))
    return Transform((FACING_CAMERA @ turn).R, np.asarray(position, dtype=np.float64))


@dataclass(frozen=True, eq=False)
class MarkerPath:
    """A marker moving back and forth between two poses.

    The pose eases from ``start`` (t = 0) to ``end`` (t = period_s / 2) and back.
    With ``end`` None the marker stands still.
    """

    id: int
    size_m: float
    start: Transform
    end: Transform | None = None
    period_s: float = 2.0

    def pose_at(self, t_s: float) -> Transform:
        """``T_color_marker`` at time ``t_s`` seconds."""
        if self.end is None:
            return self.start
        s = (1.0 - math.cos(2.0 * math.pi * t_s / self.period_s)) / 2.0
        t = (1 - s) * self.start.t + s * self.end.t
        q0, q1 = self.start.quat, self.end.quat
        if float(np.dot(q0, q1)) < 0:
            q1 = -q1
        # Weighted Markley mean of two rotations: a smooth interpolation between them.
        q = average_quaternions(np.stack([q0, q1]), [1 - s + 1e-12, s + 1e-12])
        return Transform(matrix_from_quat(q), t)


@dataclass(frozen=True, eq=False)
class Scene:
    """Markers of one dictionary in front of a camera."""

    dictionary: str
    markers: tuple[MarkerPath, ...]

    def truth_at(self, t_s: float) -> tuple[MarkerTruth, ...]:
        """Where every marker is at ``t_s``."""
        return tuple(MarkerTruth(m.id, m.pose_at(t_s), m.size_m) for m in self.markers)


def default_scene(dictionary: str = "DICT_4X4_50") -> Scene:
    """The scene of ``fakes/``: marker 7 (15 cm) travelling 0.6 m to 1.8 m and back every
    two seconds, turned 25 degrees; marker 23 (10 cm) standing at 1.05 m, tilted 35 degrees."""
    moving = MarkerPath(
        7,
        0.15,
        facing((0.06, 0.03, 0.6), yaw_deg=25.0, pitch_deg=5.0),
        facing((0.12, 0.06, 1.8), yaw_deg=30.0, pitch_deg=-5.0),
        period_s=2.0,
    )
    standing = MarkerPath(23, 0.10, facing((-0.22, -0.07, 1.05), yaw_deg=-10.0, pitch_deg=35.0))
    return Scene(dictionary, (moving, standing))
