"""Rigid transforms, quaternions and rotation averaging.

Conventions: quaternions are ``(x, y, z, w)`` as in ROS; ``T_a_b`` maps points
expressed in frame ``b`` into frame ``a`` (``p_a = T_a_b @ p_b``); metres.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, overload

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from .small_arrays import norm

FloatArray = NDArray[np.float64]


def _readonly(array: ArrayLike, shape: tuple[int, ...]) -> FloatArray:
    # C order: the compiled kernels read a transform's arrays so.
    out = np.array(array, dtype=np.float64, order="C")
    if out.shape != shape:
        msg = f"expected an array of shape {shape}, got {out.shape}"
        raise ValueError(msg)
    if not np.all(np.isfinite(out)):
        msg = "array holds NaN or infinite values"
        raise ValueError(msg)
    out.setflags(write=False)
    return out


def quat_from_matrix(R: ArrayLike) -> FloatArray:
    """Unit quaternion ``(x, y, z, w)`` of a rotation matrix, with ``w >= 0``.

    Uses the eigenvector of Bar-Itzhack's symmetric 4x4 matrix, which stays
    exact for every rotation, including half turns, and tolerates slightly
    non-orthogonal input.
    """
    m = np.asarray(R, dtype=np.float64)
    if m.shape == (3, 3):
        q = _quat_of_rotation(m)
        if q is not None:
            return q
    if not np.all(np.isfinite(m)):
        msg = "a rotation matrix holds NaN or infinite values"
        raise ValueError(msg)
    xx, xy, xz = m[0]
    yx, yy, yz = m[1]
    zx, zy, zz = m[2]
    k = (
        np.array(
            [
                [xx - yy - zz, yx + xy, zx + xz, zy - yz],
                [yx + xy, yy - xx - zz, zy + yz, xz - zx],
                [zx + xz, zy + yz, zz - xx - yy, yx - xy],
                [zy - yz, xz - zx, yx - xy, xx + yy + zz],
            ]
        )
        / 3.0
    )
    _, vectors = np.linalg.eigh(k)
    q = vectors[:, -1]
    return canonical_quat(q)


#: How far from orthonormal (max |R R^T - I|) a matrix may be for ``_quat_of_rotation``.
_ORTHONORMAL_TOL = 1e-12


def _quat_of_rotation(m: FloatArray) -> FloatArray | None:
    """Shepperd's quaternion of a rotation matrix (from the largest of ``w, x, y, z``, so
    no division by a small number), or None when ``m`` is not a rotation to 1e-12.

    For a rotation it is the eigenvector of ``quat_from_matrix`` to rounding (1e-16),
    at a tenth of its cost (5 against 50 us): every pose a pair publishes is
    converted, 8 per pair with two markers. A matrix that is not quite a rotation
    (a calibration typed by hand) gets the eigenvector, which finds the nearest.
    """
    (xx, xy, xz), (yx, yy, yz), (zx, zy, zz) = m.tolist()
    if not math.isfinite(xx + xy + xz + yx + yy + yz + zx + zy + zz):
        return None  # NaN or infinite: the eigenvector method refuses it
    rows = ((xx, xy, xz), (yx, yy, yz), (zx, zy, zz))
    for i in range(3):
        for j in range(i, 3):
            a, b = rows[i], rows[j]
            dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
            if abs(dot - (1.0 if i == j else 0.0)) > _ORTHONORMAL_TOL:
                return None
    det = xx * (yy * zz - yz * zy) - xy * (yx * zz - yz * zx) + xz * (yx * zy - yy * zx)
    if det <= 0.0:
        return None
    trace = xx + yy + zz
    if trace >= xx and trace >= yy and trace >= zz:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = (zy - yz) / s, (xz - zx) / s, (yx - xy) / s, 0.25 * s
    elif xx >= yy and xx >= zz:
        s = 2.0 * math.sqrt(1.0 + xx - yy - zz)
        q = 0.25 * s, (xy + yx) / s, (xz + zx) / s, (zy - yz) / s
    elif yy >= zz:
        s = 2.0 * math.sqrt(1.0 + yy - xx - zz)
        q = (xy + yx) / s, 0.25 * s, (yz + zy) / s, (xz - zx) / s
    else:
        s = 2.0 * math.sqrt(1.0 + zz - xx - yy)
        q = (xz + zx) / s, (yz + zy) / s, 0.25 * s, (yx - xy) / s
    # canonical_quat's normalisation and sign rule, on plain floats.
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    for component in (q[3], q[0], q[1], q[2]):
        if abs(component) > 1e-12 * n:
            if component < 0:
                n = -n
            break
    # + 0.0: no negative zeros (-0.0 + 0.0 is 0.0), which would print as -0.0.
    return np.array([q[0] / n + 0.0, q[1] / n + 0.0, q[2] / n + 0.0, q[3] / n + 0.0])


def matrix_from_quat(q: ArrayLike) -> FloatArray:
    """Rotation matrix of a quaternion ``(x, y, z, w)``; the quaternion is normalised first."""
    x, y, z, w = normalize_quat(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def normalize_quat(q: ArrayLike) -> FloatArray:
    """``q`` scaled to unit length; raises ``ValueError`` for a zero quaternion."""
    v = np.asarray(q, dtype=np.float64).reshape(4)
    n = norm(v)
    if not np.isfinite(n) or n < 1e-12:
        msg = f"not a rotation quaternion: {v.tolist()}"
        raise ValueError(msg)
    return v / n


def canonical_quat(q: ArrayLike) -> FloatArray:
    """The one of ``q`` and ``-q`` (the same rotation) with ``w > 0``.

    For half turns (``w == 0``) the first non-zero component is made positive,
    so equal rotations always give equal quaternions.
    """
    v = normalize_quat(q)
    for component in (v[3], v[0], v[1], v[2]):
        if abs(component) > 1e-12:
            # + 0.0: no negative zeros (-0.0 + 0.0 is 0.0).
            return (-v if component < 0 else v) + 0.0
    return v + 0.0


def quat_angle(q1: ArrayLike, q2: ArrayLike) -> float:
    """Angle in radians of the rotation between two quaternions, in ``[0, pi]``."""
    a, b = normalize_quat(q1), normalize_quat(q2)
    d = abs(float(a @ b))
    # |a - b| or |a + b| (whichever is shorter) is 2 sin(angle / 4): precise near zero.
    chord = min(norm(a - b), norm(a + b))
    return 4.0 * float(np.arcsin(min(1.0, chord / 2.0))) if d > 0.9 else 2.0 * float(np.arccos(d))


def rotation_angle(R1: ArrayLike, R2: ArrayLike) -> float:
    """Angle in radians of the rotation ``R1^T R2``, in ``[0, pi]``.

    ``atan2(sin, cos)`` of the relative rotation rather than ``arccos(cos)``:
    arccos cannot resolve angles below about 1e-8 rad, atan2 is exact near 0
    and near pi alike.
    """
    r = np.asarray(R1, dtype=np.float64).T @ np.asarray(R2, dtype=np.float64)
    cos = (float(np.trace(r)) - 1.0) / 2.0
    sin = norm([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / 2.0
    return float(np.arctan2(sin, cos))


def average_quaternions(quats: ArrayLike, weights: ArrayLike | None = None) -> FloatArray:
    """Weighted mean rotation by Markley et al., "Averaging Quaternions" (2007).

    The mean is the eigenvector of the largest eigenvalue of
    ``M = sum_i w_i q_i q_i^T``. It does not depend on the sign of any ``q_i``
    and, unlike an average of Euler angles, has no trouble at +-180 degrees.

    Args:
        quats: ``(N, 4)`` quaternions ``(x, y, z, w)``; need not be unit length.
        weights: ``N`` non-negative weights, not all zero; equal when omitted.

    Returns:
        The mean as a unit quaternion with ``w >= 0``.
    """
    q = np.asarray(quats, dtype=np.float64).reshape(-1, 4)
    if len(q) == 0:
        msg = "cannot average zero quaternions"
        raise ValueError(msg)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w = np.ones(len(q)) if weights is None else np.asarray(weights, dtype=np.float64).reshape(-1)
    if w.shape != (len(q),) or np.any(w < 0) or not np.any(w > 0):
        msg = f"weights must be {len(q)} non-negative numbers, not all zero"
        raise ValueError(msg)
    m = (q * w[:, None]).T @ q
    _, vectors = np.linalg.eigh(m)
    return canonical_quat(vectors[:, -1])


@dataclass(frozen=True, eq=False)
class Transform:
    """A rigid transform ``T_a_b``: ``p_a = R @ p_b + t``.

    Attributes:
        R: 3x3 rotation matrix (read-only).
        t: translation in metres, shape (3,) (read-only).
    """

    R: FloatArray = field(default_factory=lambda: np.eye(3))
    t: FloatArray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        R = _readonly(self.R, (3, 3))
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            msg = "R is not a rotation matrix"
            raise ValueError(msg)
        if np.abs(R @ R.T - np.eye(3)).max() > _ORTHONORMAL_TOL:
            # A rotation to 1e-6, not to rounding: one read in single precision (an SDK's
            # float32 extrinsics) or typed to a few digits. Taken as the nearest rotation,
            # so that what is composed with it stays rigid.
            u, _, vt = np.linalg.svd(R)
            R = u @ vt
            R.setflags(write=False)
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", _readonly(self.t, (3,)))

    @classmethod
    def _trusted(cls, R: FloatArray, t: FloatArray) -> Transform:
        """Build without validation, for results that are rigid by construction.

        Validation (orthogonality, determinant, finiteness) costs about 90 us and
        runs where values enter from outside; composing, inverting and converting
        valid transforms cannot leave the group, so those paths skip it.
        """
        out = object.__new__(cls)
        R = np.ascontiguousarray(R, dtype=np.float64)
        t = np.ascontiguousarray(t, dtype=np.float64).reshape(3)
        R.setflags(write=False)
        t.setflags(write=False)
        object.__setattr__(out, "R", R)
        object.__setattr__(out, "t", t)
        return out

    @classmethod
    def identity(cls) -> Transform:
        """The identity transform."""
        return cls._trusted(np.eye(3), np.zeros(3))

    @classmethod
    def from_quat(cls, q: ArrayLike, t: ArrayLike = (0.0, 0.0, 0.0)) -> Transform:
        """From a quaternion ``(x, y, z, w)`` and a translation."""
        return cls._trusted(matrix_from_quat(q), _readonly(t, (3,)))

    @classmethod
    def from_matrix(cls, matrix: ArrayLike) -> Transform:
        """From a 4x4 homogeneous matrix."""
        m = np.asarray(matrix, dtype=np.float64)
        if m.shape != (4, 4) or not np.allclose(m[3], [0, 0, 0, 1]):
            msg = f"expected a 4x4 homogeneous matrix, got shape {m.shape}"
            raise ValueError(msg)
        return cls(m[:3, :3], m[:3, 3])

    @classmethod
    def from_rvec(cls, rvec: ArrayLike, tvec: ArrayLike) -> Transform:
        """From an OpenCV Rodrigues vector and translation (as ``solvePnP`` returns them)."""
        R, _ = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))
        return cls._trusted(np.asarray(R, dtype=np.float64), _readonly(np.reshape(tvec, 3), (3,)))

    @classmethod
    def from_euler_xyz(
        cls, angles_rad: Sequence[float], t: ArrayLike = (0.0, 0.0, 0.0)
    ) -> Transform:
        """From rotations about fixed x, then y, then z axes (``R = Rz @ Ry @ Rx``)."""
        ax, ay, az = angles_rad
        cx, sx, cy, sy, cz, sz = (
            np.cos(ax),
            np.sin(ax),
            np.cos(ay),
            np.sin(ay),
            np.cos(az),
            np.sin(az),
        )
        rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
        ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
        rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
        return cls._trusted(rz @ ry @ rx, _readonly(t, (3,)))

    @property
    def quat(self) -> FloatArray:
        """Rotation as a unit quaternion ``(x, y, z, w)`` with ``w >= 0``."""
        return quat_from_matrix(self.R)

    @property
    def rvec(self) -> FloatArray:
        """Rotation as an OpenCV Rodrigues vector."""
        rvec, _ = cv2.Rodrigues(np.ascontiguousarray(self.R))
        return np.asarray(rvec, dtype=np.float64).reshape(3)

    @property
    def matrix(self) -> FloatArray:
        """4x4 homogeneous matrix."""
        m = np.eye(4)
        m[:3, :3] = self.R
        m[:3, 3] = self.t
        return m

    def inverse(self) -> Transform:
        """``T_b_a`` for ``T_a_b``."""
        return Transform._trusted(self.R.T, -self.R.T @ self.t)

    @overload
    def __matmul__(self, other: Transform) -> Transform: ...
    @overload
    def __matmul__(self, other: NDArray[Any]) -> FloatArray: ...

    def __matmul__(self, other: Transform | NDArray[Any]) -> Transform | FloatArray:
        """Compose (``T_a_c = T_a_b @ T_b_c``) or map points of shape (3,) or (N, 3)."""
        if isinstance(other, Transform):
            return Transform._trusted(self.R @ other.R, self.R @ other.t + self.t)
        pts = np.asarray(other, dtype=np.float64)
        return pts @ self.R.T + self.t

    def almost_equal(
        self, other: Transform, *, atol_m: float = 1e-9, atol_rad: float = 1e-9
    ) -> bool:
        """True when translations differ by at most ``atol_m`` and rotations by ``atol_rad``."""
        return bool(
            norm(self.t - other.t) <= atol_m and rotation_angle(self.R, other.R) <= atol_rad
        )

    def __repr__(self) -> str:
        t = ", ".join(f"{v:.4f}" for v in self.t)
        q = ", ".join(f"{v:.4f}" for v in self.quat)
        return f"Transform(t=[{t}], q=[{q}])"


def rotation_log(R: ArrayLike) -> FloatArray:
    """The rotation vector ``w`` (axis times angle, radians) with ``Exp(w) = R``."""
    w, _ = cv2.Rodrigues(np.ascontiguousarray(R, dtype=np.float64))
    return np.asarray(w, dtype=np.float64).reshape(3)


def rotation_exp(w: ArrayLike) -> FloatArray:
    """The rotation matrix ``Exp(w)`` of a rotation vector ``w`` (axis times angle)."""
    R, _ = cv2.Rodrigues(np.asarray(w, dtype=np.float64).reshape(3, 1))
    return np.asarray(R, dtype=np.float64)


def pose_difference(T_ref: Transform, T: Transform) -> FloatArray:
    """``(dt, dtheta)`` with ``T.t = T_ref.t + dt`` and ``T.R = Exp(dtheta) @ T_ref.R``.

    The error vector of the pose covariance convention (``fuse.POSE_COVARIANCE``):
    position and a small rotation, both about the axes of the frame the poses are in.
    """
    out = np.empty(6)
    out[:3] = T.t - T_ref.t
    w, _ = cv2.Rodrigues(T.R @ T_ref.R.T)
    out[3:] = w.reshape(3)
    return out


def pose_retract(T_ref: Transform, d: ArrayLike) -> Transform:
    """``T_ref`` moved by ``d = (dt, dtheta)``: the inverse of ``pose_difference``."""
    v = np.asarray(d, dtype=np.float64).reshape(6)
    exp, _ = cv2.Rodrigues(np.ascontiguousarray(v[3:]))
    out = object.__new__(Transform)
    # Built as _trusted builds it, without its conversions: both arrays are new float64.
    R: FloatArray = np.asarray(exp, dtype=np.float64) @ T_ref.R
    t: FloatArray = T_ref.t + v[:3]
    R.setflags(write=False)
    t.setflags(write=False)
    object.__setattr__(out, "R", R)
    object.__setattr__(out, "t", t)
    return out
