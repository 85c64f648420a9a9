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

The filter runs on every marker of every pair, on 3x3 to 12x12 matrices,
where numpy's cost would be its per-call overhead, not the arithmetic. So the
two models are held as stacked arrays, their steps (mixing and prediction,
innovation, update, the combined estimate) run in compiled loops
(``retrocam/corners/tracker_kernels.py``: SO(3)'s ``Exp``, ``Log`` and left
Jacobian in the closed forms of ``so3_exp`` and ``so3_log`` below), and what
depends only on the step length (the process noise, the transitions) is
cached here.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..corners.aot import kernel_input, tracker_kernels
from ..geometry import FloatArray

_I3 = np.eye(3)
Matrix3 = list[list[float]]


def so3_exp(phi: FloatArray) -> FloatArray:
    """The rotation matrix of the rotation vector ``phi`` (Rodrigues), in scalar arithmetic:
    ``I + a hat(phi) + b hat(phi)^2`` with ``a = sin|phi| / |phi|``, ``b = (1 - cos|phi|)
    / |phi|^2`` and ``hat(phi)^2 = phi phi^T - |phi|^2 I``."""
    x, y, z = (float(v) for v in phi)
    a2 = x * x + y * y + z * z
    if a2 < 1e-12:
        a, b = 1.0 - a2 / 6.0, 0.5 - a2 / 24.0
    else:
        angle = math.sqrt(a2)
        a, b = math.sin(angle) / angle, (1.0 - math.cos(angle)) / a2
    return np.array(
        [
            [1.0 + b * (x * x - a2), b * x * y - a * z, b * x * z + a * y],
            [b * x * y + a * z, 1.0 + b * (y * y - a2), b * y * z - a * x],
            [b * x * z - a * y, b * y * z + a * x, 1.0 + b * (z * z - a2)],
        ]
    )


def _log_list(m: Matrix3) -> tuple[float, float, float] | None:
    """The rotation vector of the rotation ``m`` (nested lists); None near a half turn."""
    (xx, xy, xz), (yx, yy, yz), (zx, zy, zz) = m
    ax, ay, az = zy - yz, xz - zx, yx - xy
    sin2 = math.sqrt(ax * ax + ay * ay + az * az)  # 2 sin(angle)
    angle = math.atan2(sin2 / 2.0, (xx + yy + zz - 1.0) / 2.0)
    if angle < 1e-8:
        return ax / 2.0, ay / 2.0, az / 2.0
    if angle < math.pi - 1e-6:
        k = angle / sin2
        return ax * k, ay * k, az * k
    return None


def so3_log(R: FloatArray) -> FloatArray:
    """The rotation vector of ``R``, of length in ``[0, pi]``."""
    m = np.asarray(R, dtype=np.float64)
    phi = _log_list(m.tolist())
    if phi is not None:
        return np.array(phi)
    # Near a half turn the antisymmetric part vanishes: take the axis from R + I.
    (xx, xy, xz), (yx, yy, yz), (zx, zy, zz) = m.tolist()
    angle = math.atan2(math.hypot(zy - yz, xz - zx, yx - xy) / 2.0, (xx + yy + zz - 1.0) / 2.0)
    s = (m + _I3) / 2.0
    i = int(np.argmax(np.diag(s)))
    axis = s[:, i] / math.sqrt(max(float(s[i, i]), 1e-12))
    out: FloatArray = axis * angle
    return out


class Innovation(NamedTuple):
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


def _process_noise_terms(q: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The process noise's coefficients of ``dt``, ``dt^2/2`` and ``dt^3/3``, (2, 12, 12)
    each, for the spectral densities ``q`` (2, 6: still, moving)."""
    idx = np.arange(6)
    terms = np.zeros((3, 2, 12, 12))
    terms[0, 0, idx, idx] = q[0]  # still: a random walk of the pose
    terms[0, 1, idx + 6, idx + 6] = q[1]  # moving: white acceleration
    terms[1, 1, idx, idx + 6] = q[1]
    terms[1, 1, idx + 6, idx] = q[1]
    terms[2, 1, idx, idx] = q[1]
    return terms[0], terms[1], terms[2]


def _transition_terms() -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """``F = F0 + F_dt dt`` and ``G = G0 + G_dt dt``, (2, 12, 12) each.

    The still model keeps its pose and drops any velocity: diag(I6, 0). The moving
    one: t' = t + v dt; its rotation blocks depend on w, so predict writes them.
    ``G`` is the same for x, whose rotation slots stay zero.
    """
    F0 = np.zeros((2, 12, 12))
    F0[0, :6, :6] = np.eye(6)
    F0[1] = np.eye(12)
    F_dt = np.zeros((2, 12, 12))
    F_dt[1, 0:3, 6:9] = _I3
    G0, G_dt = F0.copy(), F_dt.copy()
    G0[:, 3:6, :] = 0.0
    G_dt[:, 3:6, :] = 0.0
    for a in (F0, F_dt, G0, G_dt):
        a.setflags(write=False)
    return F0, F_dt, G0, G_dt


_TRANSITIONS = _transition_terms()


class _StepConstants(NamedTuple):
    """What a prediction over one step length needs besides the state (see ``predict``)."""

    dt: float
    Q: FloatArray  # (2, 12, 12): each model's process noise
    F: FloatArray  # (2, 12, 12): each model's transition; predict fills in the rotation blocks
    G: FloatArray  # (2, 12, 12): the transitions of the vector part of the state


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
    into.

    The models are held stacked, the still one first, in arrays the compiled
    steps write in place: covariances ``Ps`` (2, 12, 12), the vector part of
    the state ``x`` (2, 12) in the error state's layout, ``(t, 0, v, w)``, and
    the rotations ``Rs`` (2, 3, 3). The rotation slots of
    ``x`` stay zero (the rotations are in ``Rs``), so one addition applies an
    error-state correction to ``t``, ``v`` and ``w`` at once.
    ``R``, ``t`` and ``pose_cov`` are the combined estimate, the moment-matched
    mixture of the two.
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
        self.Rs = np.repeat(np.asarray(R, dtype=np.float64).reshape(1, 3, 3), 2, axis=0)
        self.x = np.zeros((2, 12))
        self.x[:, :3] = t
        P0 = np.zeros((12, 12))
        P0[:6, :6] = (cov + cov.T) / 2.0
        P0[6:9, 6:9] = _I3 * sigma_v0**2
        P0[9:, 9:] = _I3 * sigma_w0**2
        self.Ps = np.repeat(P0[None], 2, axis=0)
        self.q = np.array([[lin] * 3 + [ang] * 3 for lin, ang in (q_still, q_moving)])
        self.Ps[0, 6:, :] = 0.0  # the still model has no velocity
        self.Ps[0, :, 6:] = 0.0
        self.mu = (0.5, 0.5)
        self.switch_rate_hz = switch_rate_hz
        self.stamp_ns = int(stamp_ns)
        self._constants: _StepConstants | None = None
        self._q_terms = _process_noise_terms(self.q)
        self._updates = 0
        self._d = np.empty(12)
        self._kernels = tracker_kernels()
        self._combine()

    # Copies: the steps write the state in place, and a view kept would change with it.
    @property
    def ts(self) -> FloatArray:
        """Each model's position, (2, 3)."""
        return self.x[:, :3].copy()

    @property
    def vs(self) -> FloatArray:
        """Each model's linear velocity, (2, 3)."""
        return self.x[:, 6:9].copy()

    @property
    def ws(self) -> FloatArray:
        """Each model's angular velocity, (2, 3)."""
        return self.x[:, 9:].copy()

    def _combine(self) -> None:
        """The combined estimate, from the moving model's state relative to the still one's.

        That difference, an error state ``d``, is kept for the next ``predict`` to mix
        the models with: this runs after every change of their states, so it is current.
        The pose and its 6x6 covariance (POSE_COVARIANCE) are new arrays each time: the
        results handed on hold them.
        """
        self.t, self.R, self.pose_cov = np.empty(3), np.empty((3, 3)), np.empty((6, 6))
        mu0, mu1 = self.mu
        self._kernels[3](self.Rs, self.x, self.Ps, mu0, mu1, self._d, self.t, self.R, self.pose_cov)

    def _step_constants(self, dt: float) -> _StepConstants:
        """The process noise and the transitions over ``dt`` seconds, computed once per step
        length (the pairs of a camera mostly come at one rate; stamps that jitter by
        nanoseconds make every step new, so a new one is a few array products on the
        templates ``_q_terms`` and ``_TRANSITIONS``: 13 against 62 us).

        Still: a random walk of the pose, ``q_still dt``. Moving: white acceleration,
        ``q dt^3/3`` on the pose, ``q dt^2/2`` between pose and velocity, ``q dt`` on the
        velocity. Every entry has one term, so the sums are the products exactly.
        """
        if self._constants is not None and self._constants.dt == dt:
            return self._constants
        q_dt, q_dt2, q_dt3 = self._q_terms
        Q = q_dt * dt + q_dt2 * (dt**2 / 2.0) + q_dt3 * (dt**3 / 3.0)
        F0, F_dt, G0, G_dt = _TRANSITIONS
        self._constants = _StepConstants(dt, Q, F0 + F_dt * dt, G0 + G_dt * dt)
        return self._constants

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
        mu0, mu1 = self.mu
        c0, c1 = (1.0 - p) * mu0 + p * mu1, p * mu0 + (1.0 - p) * mu1
        w10, w01 = p * mu1 / c0, p * mu0 / c1  # model 1's share in model 0, and back
        self.mu = (c0, c1)
        shares = np.array([w10, -w01])
        spreads = np.array([w10 * (1.0 - w10), w01 * (1.0 - w01)])
        # Prediction: the still model stays where it is (and drops the velocity it was
        # mixed with); the moving one moves on at its velocity.
        k = self._step_constants(dt)
        self._kernels[0](self.Rs, self.x, self.Ps, self._d, shares, spreads, dt, k.Q, k.F, k.G)
        return dt

    def innovation(self, R_m: FloatArray, t_m: FloatArray, C: FloatArray) -> Innovation:
        """The measurement ``(R_m, t_m)`` of covariance ``C`` against both models.

        Raises:
            numpy.linalg.LinAlgError: a residual's covariance is singular (as numpy's inverse).
            ValueError: an input is not of its shape.
        """
        r, S_inv, d2, log_det = np.empty((2, 6)), np.empty((2, 6, 6)), np.empty(2), np.empty(2)
        inputs = (kernel_input(R_m, (3, 3)), kernel_input(t_m, (3,)), kernel_input(C, (6, 6)))
        if not self._kernels[1](self.Rs, self.x, self.Ps, *inputs, r, S_inv, d2, log_det):
            msg = "Singular matrix"
            raise np.linalg.LinAlgError(msg)
        return Innovation(r, S_inv, d2, log_det)

    def update(self, C: FloatArray, inn: Innovation) -> None:
        """Update both models with one measurement and weigh them by its likelihood.

        Raises:
            ValueError: ``C`` or the innovation is not of its shape.
        """
        # The kernel writes nothing it is given here: read-only copies serve as they are.
        residual, S_inv = kernel_input(inn.residual, (2, 6)), kernel_input(inn.S_inv, (2, 6, 6))
        self._kernels[2](self.Rs, self.x, self.Ps, kernel_input(C, (6, 6)), residual, S_inv)
        self._updates += 1
        if self._updates % 256 == 0:  # products of rotations drift from the group by rounding
            u, _, vt = np.linalg.svd(self.Rs)
            self.Rs = np.ascontiguousarray(u @ vt)
        # Model weights by the measurement's likelihood under each (in logs, then floored so
        # that neither model is ever ruled out for good).
        (d2_0, d2_1), (ld_0, ld_1) = inn.d2.tolist(), inn.log_det_S.tolist()
        mu0, mu1 = self.mu
        w0 = math.log(max(mu0, 1e-300)) - 0.5 * (d2_0 + ld_0)
        w1 = math.log(max(mu1, 1e-300)) - 0.5 * (d2_1 + ld_1)
        top = max(w0, w1)
        e0, e1 = math.exp(w0 - top), math.exp(w1 - top)
        m0, m1 = max(e0 / (e0 + e1), 1e-6), max(e1 / (e0 + e1), 1e-6)
        self.mu = (m0 / (m0 + m1), m1 / (m0 + m1))
        self._combine()

    def coast(self) -> None:
        """No measurement taken this step: the combined estimate is the prediction."""
        self._combine()
