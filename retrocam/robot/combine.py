"""One marker seen by several cameras: their poses in the output frame made into one.

Each camera's pose of the marker (after that camera's stages, moved into the
output frame by ``transform.py``) is a *contribution*. With covariances they
are fused in information form on SE(3) (``pose_fusion.fuse_information``): the fused
covariance is ``(sum_i cov_i^-1)^-1`` and each contribution's weight is its
information share, ``trace(cov_fused cov_i^-1) / 6``, as ``fuse.py`` weighs
the colour and IR streams.

**The gate.** The cameras are independent estimates of one pose, so at the
fused pose ``x`` the statistic ``d2 = sum_i d_i^T cov_i^-1 d_i`` (``d_i`` the
i-th pose's difference from ``x``) is chi-square with ``6 (n - 1)`` degrees
of freedom for ``n`` cameras (for two it is their Mahalanobis distance).
Beyond the ``gate_probability`` quantile the cameras disagree by more than
their covariances allow: a mount that is off, a calibration that drifted, an
IPPE branch flipped in one camera. An average would then be a pose no camera
saw, with a covariance that claims more certainty than either, so it is not
formed: the most certain camera's pose (the largest information, by trace) is
published with its own covariance and weight 1, the others get weight 0, and
the marker says ``consistent: false``. A robot that sees that flag knows that
the cameras need their mounts checked.

Without a covariance on any contribution (a configuration without one) the
poses are averaged with equal weights (``pose_fusion.fuse_transforms``) and the
published covariance is None.

**Covariances that cannot be used.** A covariance with a NaN or an infinity,
or one that is not positive definite (a zero or singular matrix, a negative
variance), says nothing trustworthy about its pose: inverted it would turn the
fused pose and covariance into NaN or raise. ``usable_covariance`` tells them
apart; the fuser removes such a covariance from its camera's pose (and counts
it, ``bad_covariance``). When some of a marker's cameras still have one, only
those are fused (the others get weight 0): a pose without a stated
uncertainty is not averaged, as an equal, into poses that have one.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..geometry import FloatArray, Transform, pose_difference
from ..pose_fusion import fuse_information, fuse_transforms
from ..stats import chi2_quantile
from .result import Contribution, RobotMarker


@dataclass(frozen=True, eq=False)
class Seen:
    """One camera's pose of one marker in the output frame, before it is combined."""

    camera: str
    seq: int
    stamp_ns: int
    T_frame_marker: Transform
    cov: FloatArray | None


def usable_covariance(cov: FloatArray | None) -> bool:
    """True when ``cov`` is a finite, symmetric positive definite 6x6 matrix."""
    if cov is None:
        return False
    c = np.asarray(cov, dtype=np.float64)
    if c.shape != (6, 6) or not np.isfinite(c).all():
        return False
    try:
        np.linalg.cholesky(0.5 * (c + c.T))
    except np.linalg.LinAlgError:
        return False
    # Positive definite, but so close to singular that its inverse is not finite.
    return bool(np.isfinite(np.linalg.inv(c)).all())


def _contribution(s: Seen, weight: float) -> Contribution:
    return Contribution(s.camera, s.seq, s.stamp_ns, s.T_frame_marker, s.cov, float(weight))


def combine(
    marker_id: int, size_m: float, seen: Sequence[Seen], gate_probability: float
) -> RobotMarker:
    """The one pose of ``marker_id`` from what each camera saw (see the module docstring)."""
    views = sorted(seen, key=lambda s: s.camera)
    if not views:
        msg = "combine needs at least one camera's pose"
        raise ValueError(msg)
    if len(views) == 1:
        v = views[0]
        return RobotMarker(marker_id, v.T_frame_marker, v.cov, size_m, (_contribution(v, 1.0),))
    with_cov = [v for v in views if v.cov is not None]
    if with_cov and len(with_cov) < len(views):
        part = combine(marker_id, size_m, with_cov, gate_probability)
        weights = {c.camera: c.weight for c in part.contributions}
        contributions = tuple(_contribution(v, weights.get(v.camera, 0.0)) for v in views)
        return RobotMarker(
            marker_id,
            part.T_frame_marker,
            part.cov,
            size_m,
            contributions,
            part.consistent,
            part.cameras_d2,
        )
    if not with_cov:
        w = 1.0 / len(views)
        fused = fuse_transforms([v.T_frame_marker for v in views], [w] * len(views))
        return RobotMarker(
            marker_id, fused, None, size_m, tuple(_contribution(v, w) for v in views)
        )
    covs = [np.asarray(v.cov) for v in views]
    infos = [np.linalg.inv(c) for c in covs]
    fused, cov = fuse_information([v.T_frame_marker for v in views], covs)
    d2 = float(
        sum(
            (e := pose_difference(fused, v.T_frame_marker)) @ info @ e
            for v, info in zip(views, infos, strict=True)
        )
    )
    consistent = d2 <= chi2_quantile(gate_probability, 6 * (len(views) - 1))
    if not consistent:
        best = int(np.argmax([np.trace(i) for i in infos]))
        contributions = tuple(
            _contribution(v, 1.0 if i == best else 0.0) for i, v in enumerate(views)
        )
        chosen = views[best]
        return RobotMarker(
            marker_id, chosen.T_frame_marker, chosen.cov, size_m, contributions, False, d2
        )
    shares = [float(np.clip(np.trace(cov @ info) / 6.0, 0.0, 1.0)) for info in infos]
    total = sum(shares) or 1.0
    contributions = tuple(_contribution(v, s / total) for v, s in zip(views, shares, strict=True))
    return RobotMarker(marker_id, fused, cov, size_m, contributions, True, d2)
