"""Constant-velocity error-state Kalman filters on SE(3), for the ``tracker`` stage.

State of each filter (a *model*): a pose ``(R, t)`` of the marker in the colour optical frame, its linear
velocity ``v`` and its angular velocity ``w``, both in the axes of that frame.
The error state is 12-dimensional, ``d = (dt, dtheta, dv, dw)``; its pose part
follows ``POSE_COVARIANCE`` (``fuse.py``): ``t = t_hat + dt`` and
``R = Exp(dtheta) @ R_hat``, rotations about the fixed axes of the colour frame.

Motion model over ``dt`` seconds::

    t' = t + v dt        R' = Exp(w dt) @ R        v' = v        w' = w

driven by white linear and angular acceleration of spectral densities
``q_lin`` (m^2/s^3) and ``q_ang`` (rad^2/s^3), the usual discretisation of a
constant-velocity model (Bar-Shalom, "Estimation with Applications to Tracking
and Navigation", 6.2.2), applied per axis.

A measurement is a pose with a 6x6 covariance in the same convention; its
residual is ``(t_m - t_hat, Log(R_m @ R_hat^T))``, so the measurement Jacobian
is ``[I6 0]``. The update uses the Joseph form, so the covariance stays
symmetric and positive definite. ``ImmPoseFilter`` runs several such models
with different process noise as one interacting multiple model filter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..geometry import FloatArray

_I3 = np.eye(3)


def hat(v: FloatArray) -> FloatArray:
    """The skew-symmetric matrix of ``v`` (``hat(a) @ b == cross(a, b)``)."""
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def so3_exp(phi: FloatArray) -> FloatArray:
    """The rotation matrix of the rotation vector ``phi`` (Rodrigues), in scalar arithmetic."""
    x, y, z = (float(v) for v in phi)
    a2 = x * x + y * y + z * z
    if a2 < 1e-12:
        A, B = 1.0 - a2 / 6.0, 0.5 - a2 / 24.0
    else:
        angle = math.sqrt(a2)
        A, B = math.sin(angle) / angle, (1.0 - math.cos(angle)) / a2
    # R = I + A hat(phi) + B hat(phi)^2, with hat(phi)^2 = phi phi^T - |phi|^2 I.
    return np.array(
        [
            [1.0 + B * (x * x - a2), B * x * y - A * z, B * x * z + A * y],
            [B * x * y + A * z, 1.0 + B * (y * y - a2), B * y * z - A * x],
            [B * x * z - A * y, B * y * z + A * x, 1.0 + B * (z * z - a2)],
        ]
    )


def so3_log(R: FloatArray) -> FloatArray:
    """The rotation vector of ``R``, of length in ``[0, pi]``."""
    (xx, xy, xz), (yx, yy, yz), (zx, zy, zz) = np.asarray(R, dtype=np.float64).tolist()
    ax, ay, az = zy - yz, xz - zx, yx - xy
    sin2 = math.sqrt(ax * ax + ay * ay + az * az)  # 2 sin(angle)
    angle = math.atan2(sin2 / 2.0, (xx + yy + zz - 1.0) / 2.0)
    if angle < 1e-8:
        return np.array([ax, ay, az]) / 2.0
    if angle < math.pi - 1e-6:
        return np.array([ax, ay, az]) * (angle / sin2)
    # Near a half turn the antisymmetric part vanishes: take the axis from R + I.
    s = (np.asarray(R, dtype=np.float64) + _I3) / 2.0
    i = int(np.argmax(np.diag(s)))
    axis = s[:, i] / math.sqrt(max(float(s[i, i]), 1e-12))
    return axis * angle


def left_jacobian(phi: FloatArray) -> FloatArray:
    """SO(3)'s left Jacobian: ``Exp(phi + e) ~= Exp(J_l(phi) e) @ Exp(phi)``."""
    angle = float(np.linalg.norm(phi))
    k = hat(phi)
    if angle < 1e-6:
        return _I3 + 0.5 * k
    a = (1.0 - math.cos(angle)) / angle**2
    b = (angle - math.sin(angle)) / angle**3
    return _I3 + a * k + b * (k @ k)


def so3_log_many(R: FloatArray) -> FloatArray:
    """``so3_log`` of each rotation of ``R`` (N, 3, 3): rotation vectors (N, 3)."""
    flat = R.reshape(-1, 9)
    axis2 = flat[:, [7, 2, 3]] - flat[:, [5, 6, 1]]
    sin2 = np.sqrt(np.einsum("ni,ni->n", axis2, axis2))
    cos = (flat[:, 0] + flat[:, 4] + flat[:, 8] - 1.0) / 2.0
    angle = np.arctan2(sin2 / 2.0, cos)
    scale = np.where(angle < 1e-8, 0.5, angle / np.where(sin2 > 0, sin2, 1.0))
    out: FloatArray = axis2 * scale[:, None]
    if np.any(angle >= math.pi - 1e-6):  # half turns: see so3_log
        for i in np.flatnonzero(angle >= math.pi - 1e-6):
            out[i] = so3_log(R[i])
    return out


@dataclass
class Innovation:
    """A measurement compared with each model's prediction.

    Attributes:
        residual: ``(t_m - t_hat, Log(R_m R_hat^T))`` per model, shape (M, 6).
        S_inv: the inverse of each residual's covariance (prediction plus measurement).
        d2: each squared Mahalanobis distance ``r^T S^-1 r``, shape (M,).
        log_det_S: each ``log det S``, for the measurement's likelihood.
    """

    residual: FloatArray
    S_inv: FloatArray
    d2: FloatArray
    log_det_S: FloatArray


class ImmPoseFilter:
    """A *still* and a *moving* model of the marker, run as one IMM filter.

    One constant-velocity filter must choose between smoothing a marker that
    holds still (little process noise) and keeping up with one that
    accelerates (much process noise); and with little process noise, a
    velocity misjudged from the first noisy measurements makes a still
    marker drift. The interacting multiple model filter (Blom and
    Bar-Shalom, 1988) runs two models and weighs them by how well each
    predicts the measurements:

    - *moving*: the constant-velocity model of the module docstring;
    - *still*: the pose a random walk of spectral densities ``q_still``
      (m^2/s, rad^2/s), its velocity held at zero.

    They switch at ``switch_rate_hz`` (a Markov chain): before each step the
    filter mixes their states by how likely each model is, after each
    measurement it weighs them again by its likelihood under each. Mixing on
    SE(3) is done in the error state about the pose of the model being mixed
    into. The models are held as stacked arrays (still first), so a step costs
    a few vectorised numpy calls; ``R``, ``t`` and ``P`` are the combined
    estimate, the moment-matched mixture of the two.
    """

    def __init__(
        self,
        R: FloatArray,
        t: FloatArray,
        cov: FloatArray,
        stamp_ns: int,
        q_still: tuple[float, float],
        q_moving: tuple[float, float],
        switch_rate_hz: float,
        sigma_v0: float,
        sigma_w0: float,
    ) -> None:
        self.Rs = np.repeat(np.asarray(R, dtype=np.float64)[None], 2, axis=0)
        self.ts = np.repeat(np.asarray(t, dtype=np.float64)[None], 2, axis=0)
        self.vs = np.zeros((2, 3))
        self.ws = np.zeros((2, 3))
        P0 = np.zeros((12, 12))
        P0[:6, :6] = (cov + cov.T) / 2.0
        P0[6:9, 6:9] = _I3 * sigma_v0**2
        P0[9:, 9:] = _I3 * sigma_w0**2
        self.Ps = np.repeat(P0[None], 2, axis=0)
        self.q = np.array([[lin] * 3 + [ang] * 3 for lin, ang in (q_still, q_moving)])
        self.Ps[0, 6:, :] = 0.0  # the still model has no velocity
        self.Ps[0, :, 6:] = 0.0
        self.mu = np.array([0.5, 0.5])
        self.switch_rate_hz = switch_rate_hz
        self.stamp_ns = int(stamp_ns)
        self._q_cache: tuple[float, FloatArray] | None = None
        self._updates = 0
        self._combine()

    @property
    def pose_cov(self) -> FloatArray:
        """The combined pose's 6x6 covariance (``POSE_COVARIANCE``)."""
        out: FloatArray = self.P[:6, :6].copy()
        return out

    def _delta(self) -> FloatArray:
        """The moving model's state relative to the still one's, as an error state."""
        d = np.empty(12)
        d[:3] = self.ts[1] - self.ts[0]
        d[3:6] = so3_log(self.Rs[1] @ self.Rs[0].T)
        d[6:9] = self.vs[1] - self.vs[0]
        d[9:] = self.ws[1] - self.ws[0]
        return d

    def _combine(self) -> None:
        d = self._delta()
        mu0, mu1 = float(self.mu[0]), float(self.mu[1])
        ref, step = (0, mu1 * d) if mu0 >= mu1 else (1, -mu0 * d)
        self.t = self.ts[ref] + step[:3]
        self.R = so3_exp(step[3:6]) @ self.Rs[ref]
        self.P = mu0 * self.Ps[0] + mu1 * self.Ps[1] + (mu0 * mu1) * np.outer(d, d)

    def _process_noise(self, dt: float) -> FloatArray:
        """The process noise of both models over ``dt`` seconds."""
        if self._q_cache is not None and self._q_cache[0] == dt:
            return self._q_cache[1]
        Q = np.zeros((2, 12, 12))
        idx = np.arange(6)
        Q[0, idx, idx] = self.q[0] * dt  # still: a random walk of the pose
        Q[1, idx, idx] = self.q[1] * (dt**3 / 3.0)  # moving: white acceleration
        Q[1, idx, idx + 6] = self.q[1] * (dt**2 / 2.0)
        Q[1, idx + 6, idx] = self.q[1] * (dt**2 / 2.0)
        Q[1, idx + 6, idx + 6] = self.q[1] * dt
        self._q_cache = (dt, Q)
        return Q

    def predict(self, stamp_ns: int, max_dt_s: float) -> float:
        """Mix, then move both models to ``stamp_ns``; returns the step in seconds.

        A stamp equal to or older than the state's does not move it (a filter
        does not run backwards; the step is 0). A step longer than
        ``max_dt_s`` is cut to it, so a gap cannot extrapolate the velocity
        far beyond anything the marker could still be doing.
        """
        dt = (int(stamp_ns) - self.stamp_ns) / 1e9
        if dt <= 0.0:
            return 0.0
        self.stamp_ns = int(stamp_ns)
        dt = min(dt, max_dt_s)
        # Mixing: into each model goes the other's state, weighted by the chance that the
        # marker switched to this model from the other one.
        p = 1.0 - math.exp(-self.switch_rate_hz * dt)
        mu0, mu1 = float(self.mu[0]), float(self.mu[1])
        c0, c1 = (1.0 - p) * mu0 + p * mu1, p * mu0 + (1.0 - p) * mu1
        w10, w01 = p * mu1 / c0, p * mu0 / c1  # model 1's share in model 0, and back
        d = self._delta()
        dd = np.outer(d, d)
        P0, P1 = self.Ps[0], self.Ps[1]
        self.Ps = np.stack(
            [
                P0 + w10 * (P1 - P0) + (w10 * (1.0 - w10)) * dd,
                P1 + w01 * (P0 - P1) + (w01 * (1.0 - w01)) * dd,
            ]
        )
        step = np.stack([w10 * d, -w01 * d])
        self.ts = self.ts + step[:, :3]
        self.Rs = np.stack([so3_exp(step[0, 3:6]), so3_exp(step[1, 3:6])]) @ self.Rs
        self.vs = self.vs + step[:, 6:9]
        self.ws = self.ws + step[:, 9:]
        self.mu = np.array([c0, c1])
        # Prediction: the still model stays where it is (and drops the velocity it was
        # mixed with); the moving one moves on at its velocity.
        self.vs[0] = 0.0
        self.ws[0] = 0.0
        Q = self._process_noise(dt)
        phi = self.ws[1] * dt
        rot = so3_exp(phi)
        F = np.eye(12)
        F[0:3, 6:9] = _I3 * dt
        F[3:6, 3:6] = rot
        F[3:6, 9:12] = left_jacobian(phi) * dt
        self.ts[1] = self.ts[1] + self.vs[1] * dt
        self.Rs[1] = rot @ self.Rs[1]
        P = np.empty((2, 12, 12))
        P[0] = self.Ps[0]
        P[0, 6:, :] = 0.0  # the still model: F = diag(I6, 0), its pose as it was
        P[0, :, 6:] = 0.0
        P[1] = F @ self.Ps[1] @ F.T
        self.Ps = P + Q
        return dt

    def innovation(self, R_m: FloatArray, t_m: FloatArray, C: FloatArray) -> Innovation:
        """The measurement ``(R_m, t_m)`` of covariance ``C`` against both models."""
        r = np.empty((2, 6))
        r[:, :3] = t_m - self.ts
        r[:, 3:] = so3_log_many(R_m @ self.Rs.transpose(0, 2, 1))
        S = self.Ps[:, :6, :6] + C
        S = (S + S.transpose(0, 2, 1)) / 2.0
        S_inv = np.linalg.inv(S)
        d2 = np.einsum("mi,mij,mj->m", r, S_inv, r)
        _, log_det = np.linalg.slogdet(S)
        return Innovation(r, np.asarray(S_inv, dtype=np.float64), d2, log_det)

    def update(self, C: FloatArray, inn: Innovation) -> None:
        """Update both models with one measurement and weigh them by its likelihood."""
        K = self.Ps[:, :, :6] @ inn.S_inv  # (2, 12, 6): P H^T S^-1
        d = np.einsum("mij,mj->mi", K, inn.residual)
        self.ts = self.ts + d[:, :3]
        self.Rs = np.stack([so3_exp(d[0, 3:6]), so3_exp(d[1, 3:6])]) @ self.Rs
        self.vs = self.vs + d[:, 6:9]
        self.ws = self.ws + d[:, 9:]
        # Joseph form (I - K H) P (I - K H)^T + K C K^T, with H = [I6 0] written out.
        Kt = K.transpose(0, 2, 1)
        A = self.Ps - K @ self.Ps[:, :6, :]
        P = A - A[:, :, :6] @ Kt + K @ C @ Kt
        self.Ps = (P + P.transpose(0, 2, 1)) / 2.0
        self._updates += 1
        if self._updates % 256 == 0:  # products of rotations drift from the group by rounding
            u, _, vt = np.linalg.svd(self.Rs)
            self.Rs = u @ vt
        # Model weights by the measurement's likelihood under each (in logs, then floored so
        # that neither model is ever ruled out for good).
        (d2_0, d2_1), (ld_0, ld_1) = inn.d2.tolist(), inn.log_det_S.tolist()
        mu0, mu1 = self.mu.tolist()
        w0 = math.log(max(mu0, 1e-300)) - 0.5 * (d2_0 + ld_0)
        w1 = math.log(max(mu1, 1e-300)) - 0.5 * (d2_1 + ld_1)
        top = max(w0, w1)
        e0, e1 = math.exp(w0 - top), math.exp(w1 - top)
        m0, m1 = max(e0 / (e0 + e1), 1e-6), max(e1 / (e0 + e1), 1e-6)
        self.mu = np.array([m0, m1]) / (m0 + m1)
        self._combine()

    def coast(self) -> None:
        """No measurement taken this step: the combined estimate is the prediction."""
        self._combine()
