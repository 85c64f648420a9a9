"""Poses and their covariances moved from a camera's colour optical frame into the output frame.

The pose: ``T_out_marker = T_out_coloropt @ T_coloropt_marker``.

The covariance. retrocam's tangent (``geometry.pose_difference``,
``fuse.POSE_COVARIANCE``) is ``d = (dt, dtheta)`` with

    T.t = T_ref.t + dt          T.R = Exp(dtheta) @ T_ref.R

so ``dt`` is the position error along the axes of the frame the pose is given
in, and ``dtheta`` a small rotation about that frame's *fixed* axes (a left
perturbation), translation first. Pushing a perturbed pose through a fixed
``A = T_out_src``:

    (A T).t = A.R T.t + A.t      ->  dt_out     = A.R dt
    (A T).R = A.R Exp(dtheta) T.R = Exp(A.R dtheta) A.R T.R  ->  dtheta_out = A.R dtheta

so the adjoint of this convention is ``J = blockdiag(A.R, A.R)`` and
``cov_out = J cov J^T``: no translation-rotation coupling appears, because
both parts are expressed about the frame's origin-free axes (the lever arm of
``A.t`` does not enter a world-axis perturbation). ``tests/test_robot_frame.py``
checks it against sampled poses.

The ROS convention. ``geometry_msgs/PoseWithCovariance`` is 6x6 row-major:
x, y, z, then rotation about the X, Y, Z axes, all in the message's
``header.frame_id``. retrocam's order and meaning are the same: position along
the frame's axes, then a small rotation about its fixed axes, so the matrix
goes into the message as it is (``cov.reshape(36)``), in that frame.
robot_localization reads the rotation block as roll, pitch, yaw variances.
For a small rotation about fixed axes that reading is exact for yaw (the
outermost factor of ``Rz Ry Rx``) but mixes roll and pitch unless the pose is
near level; a marker on a wall is not. A consumer that fuses a marker's
roll and pitch in robot_localization must convert the block with the
Jacobian of the roll-pitch-yaw map at the pose; retrocam publishes the
fixed-axis form the message's own definition states.
"""

from __future__ import annotations

import numpy as np

from ..geometry import FloatArray, Transform


def adjoint(T_out_src: Transform) -> FloatArray:
    """The 6x6 Jacobian that takes a tangent ``(dt, dtheta)`` in ``src`` into ``out``."""
    J = np.zeros((6, 6))
    J[:3, :3] = T_out_src.R
    J[3:, 3:] = T_out_src.R
    return J


def covariance_to_frame(T_out_src: Transform, cov: FloatArray | None) -> FloatArray | None:
    """``cov`` (``POSE_COVARIANCE`` in ``src``) expressed in ``out``; None stays None."""
    if cov is None:
        return None
    J = adjoint(T_out_src)
    out = J @ np.asarray(cov, dtype=np.float64) @ J.T
    return 0.5 * (out + out.T)


def pose_to_frame(
    T_out_src: Transform, T_src_marker: Transform, cov: FloatArray | None
) -> tuple[Transform, FloatArray | None]:
    """A pose and its covariance in ``src`` moved into ``out``."""
    return T_out_src @ T_src_marker, covariance_to_frame(T_out_src, cov)
