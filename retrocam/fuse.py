"""Fusion of the colour and IR detections of one frame pair into one pose per marker.

The paper's four cases, per marker id:

- neither stream saw it: nothing;
- colour only / IR only: that stream's pose, tagged with its source;
- both: one fused pose.

Done correctly:

- IR poses are moved into the colour optical frame with ``T_color_ir`` first.
- Where a stream's pose is ambiguous (IPPE's two solutions fit about equally),
  the pair of solutions on which the streams agree best is used.
- Rotations are averaged as quaternions by Markley's eigenvector method, never
  as Euler angles; translations by the weighted mean.
- Weights (``weights: uncertainty``) are the inverse variance of a simple corner
  noise model: a pose's error grows with the corner noise ``sigma`` and shrinks
  with the marker's apparent side ``s`` in pixels, so ``w = (s / sigma)^2`` with
  ``sigma^2 = reproj_px^2 + corner_noise_px^2``. ``weights: equal`` reproduces the
  paper's plain average.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from .detect import Detection, PoseCandidate
from .geometry import (
    FloatArray,
    Transform,
    average_quaternions,
    matrix_from_quat,
    rotation_angle,
)
from .schema import check, in_range, positive

Weights = Literal["uncertainty", "equal"]

#: The convention of every pose covariance in retrocam (and of the output contract's
#: ``cov``): 6x6, order x y z rx ry rz, in the frame the pose is given in. A pose
#: (R, t) with error d = (dt, dtheta) is t = t_hat + dt and R = Exp(dtheta) @ R_hat:
#: position error and a small rotation, both about the axes of that frame, as in
#: ROS's geometry_msgs/PoseWithCovariance. Moving a pose into another frame by a
#: rotation R_ab moves its covariance by blockdiag(R_ab, R_ab).
POSE_COVARIANCE = "x y z rx ry rz, fixed axes of the pose's frame"


@dataclass(frozen=True)
class FusionConfig:
    """How the two streams' poses are combined."""

    weights: Weights = field(
        default="uncertainty",
        metadata={"doc": "uncertainty: inverse-variance weights; equal: the paper's plain average"},
    )
    corner_noise_px: float = field(
        default=0.3, metadata={**check(positive), "doc": "corner noise floor of the weight model"}
    )
    ambiguity_ratio: float = field(
        default=0.6,
        metadata={
            **check(in_range(0, 1)),
            "doc": "an IPPE solution counts as a rival when best/second error exceeds this",
        },
    )
    max_disagreement_deg: float = field(
        default=20.0,
        metadata={**check(positive), "doc": "streams further apart are reported, not averaged"},
    )
    max_disagreement_m: float = field(
        default=0.10,
        metadata={**check(positive), "doc": "streams further apart are reported, not averaged"},
    )


@dataclass(frozen=True, eq=False)
class StreamPose:
    """One stream's pose of a marker, in the colour optical frame.

    Attributes:
        T_color_marker: the pose.
        reproj_px: RMS corner reprojection error of this solution in that stream's image.
        side_px: apparent marker side in that stream's image.
        weight: this pose's share of the published pose, 0..1: 1.0 when it
            stands alone, its normalised weight when averaged, 1.0 or 0.0 when the
            streams disagreed and one was chosen.
        ambiguous: True when IPPE's other solution fitted nearly as well.
        detection: the detection this came from.
        cov: the pose's 6x6 covariance in the colour optical frame
            (``POSE_COVARIANCE``), None when not estimated.
    """

    T_color_marker: Transform
    reproj_px: float
    side_px: float
    weight: float
    ambiguous: bool
    detection: Detection
    cov: FloatArray | None = None


TrackState = Literal["tentative", "confirmed"]


@dataclass(frozen=True, eq=False)
class TrackInfo:
    """What a tracker stage knows of the marker's track (None without a tracker).

    Attributes:
        id: the track's number, unique per camera while the daemon runs; a marker
            seen again after its track was lost gets a new one.
        state: ``tentative`` until the track is confirmed, then ``confirmed``.
        age_s: time since the track began, by the pairs' stamps.
        updates: measurements the track has taken.
        T_measured: this pair's own (fused) measurement, kept beside the filtered
            pose that ``MarkerPose.T_color_marker`` then holds.
        cov_measured: that measurement's covariance (``POSE_COVARIANCE``).
    """

    id: int
    state: TrackState
    age_s: float
    updates: int
    T_measured: Transform | None = None
    cov_measured: FloatArray | None = None


@dataclass(frozen=True, eq=False)
class MarkerPose:
    """The fused result for one marker.

    Attributes:
        id: marker id.
        sources: the streams that saw it: ``("color", "ir")``, ``("color",)`` or ``("ir",)``
            (the output contract calls the colour stream ``rgb``).
        T_color_marker: the published pose in the colour optical frame.
        color: the colour stream's pose, or None.
        ir: the IR stream's pose (already in the colour frame), or None.
        agreement_deg: rotation between the two streams' poses, when both saw it.
        cov: the published pose's 6x6 covariance (``POSE_COVARIANCE``), None when
            not estimated.
        track: the tracker's view of this marker, None without a tracker stage.
    """

    id: int
    sources: tuple[str, ...]
    T_color_marker: Transform
    color: StreamPose | None = None
    ir: StreamPose | None = None
    agreement_deg: float | None = None
    cov: FloatArray | None = None
    track: TrackInfo | None = None

    @property
    def distance_m(self) -> float:
        """Distance from the colour camera to the marker centre."""
        return float(np.linalg.norm(self.T_color_marker.t))


def weight_of(side_px: float, reproj_px: float, cfg: FusionConfig) -> float:
    """Inverse-variance weight of one pose under the corner noise model."""
    if cfg.weights == "equal":
        return 1.0
    sigma2 = reproj_px**2 + cfg.corner_noise_px**2
    return float(side_px**2 / sigma2)


def fuse_transforms(poses: Sequence[Transform], weights: Sequence[float]) -> Transform:
    """Weighted mean pose: mean translation, Markley mean rotation."""
    w = np.asarray(weights, dtype=np.float64)
    t = np.sum([p.t * wi for p, wi in zip(poses, w, strict=True)], axis=0) / float(np.sum(w))
    q = average_quaternions(np.stack([p.quat for p in poses]), w)
    return Transform._trusted(matrix_from_quat(q), t)


def _plausible(det: Detection, cfg: FusionConfig) -> tuple[PoseCandidate, ...]:
    """The solutions worth considering: the best, plus the second when it is a rival."""
    if len(det.candidates) >= 2 and det.ambiguity >= cfg.ambiguity_ratio:
        return det.candidates[:2]
    return det.candidates[:1]


def _stream_pose(
    det: Detection,
    cand: PoseCandidate,
    T_color_cam: Transform | None,
    cfg: FusionConfig,
    weight: float | None,
) -> StreamPose:
    """``cand`` moved into the colour frame (``T_color_cam`` None: it is there already)."""
    return StreamPose(
        T_color_marker=cand.T_cam_marker
        if T_color_cam is None
        else T_color_cam @ cand.T_cam_marker,
        reproj_px=cand.reproj_px,
        side_px=det.side_px,
        weight=1.0 if weight is None else weight,
        ambiguous=len(_plausible(det, cfg)) > 1,
        detection=det,
    )


def _pair_up(
    color: list[Detection], ir: list[Detection], T_color_ir: Transform
) -> list[tuple[Detection | None, Detection | None]]:
    """Match same-id detections across streams, nearest first (ids may repeat in a scene)."""
    pairs: list[tuple[Detection | None, Detection | None]] = []
    left = list(color)
    right = list(ir)
    candidates = []
    for i, a in enumerate(left):
        for j, b in enumerate(right):
            if a.id == b.id and a.best is not None and b.best is not None:
                d = float(
                    np.linalg.norm(a.best.T_cam_marker.t - (T_color_ir @ b.best.T_cam_marker).t)
                )
                candidates.append((d, i, j))
    used_l: set[int] = set()
    used_r: set[int] = set()
    for _, i, j in sorted(candidates):
        if i not in used_l and j not in used_r:
            used_l.add(i)
            used_r.add(j)
            pairs.append((left[i], right[j]))
    pairs.extend((a, None) for i, a in enumerate(left) if i not in used_l)
    pairs.extend((None, b) for j, b in enumerate(right) if j not in used_r)
    return pairs


def fuse(
    color: Sequence[Detection],
    ir: Sequence[Detection],
    T_color_ir: Transform,
    cfg: FusionConfig | None = None,
) -> list[MarkerPose]:
    """One ``MarkerPose`` per marker seen in either stream, sorted by id.

    Detections without a pose (no intrinsics or size) are ignored. When both
    streams saw a marker but their best-agreeing solutions are further apart
    than ``max_disagreement_deg`` / ``max_disagreement_m``, no average is
    formed: the pose with the larger weight is published and both stream poses
    are reported, so a wrong match never yields a pose between two truths.
    """
    cfg = cfg or FusionConfig()
    out: list[MarkerPose] = []
    posed_color = [d for d in color if d.candidates]
    posed_ir = [d for d in ir if d.candidates]
    for a, b in _pair_up(posed_color, posed_ir, T_color_ir):
        if a is not None and b is None:
            sp = _stream_pose(a, a.candidates[0], None, cfg, None)
            out.append(MarkerPose(a.id, ("color",), sp.T_color_marker, color=sp))
        elif b is not None and a is None:
            sp = _stream_pose(b, b.candidates[0], T_color_ir, cfg, None)
            out.append(MarkerPose(b.id, ("ir",), sp.T_color_marker, ir=sp))
        elif a is not None and b is not None:
            out.append(_fuse_both(a, b, T_color_ir, cfg))
    return sorted(out, key=lambda m: (m.id, m.distance_m))


def _fuse_both(a: Detection, b: Detection, T_color_ir: Transform, cfg: FusionConfig) -> MarkerPose:
    best = None
    for ca in _plausible(a, cfg):
        for cb in _plausible(b, cfg):
            Tb = T_color_ir @ cb.T_cam_marker
            angle = rotation_angle(ca.T_cam_marker.R, Tb.R)
            # Prefer agreement; break ties by the summed reprojection error.
            score = (angle, ca.reproj_px + cb.reproj_px)
            if best is None or score < best[0]:
                best = (score, ca, cb)
    assert best is not None
    (angle, _), ca, cb = best
    wa = weight_of(a.side_px, ca.reproj_px, cfg)
    wb = weight_of(b.side_px, cb.reproj_px, cfg)
    Ta = ca.T_cam_marker
    Tb = T_color_ir @ cb.T_cam_marker
    gap_m = float(np.linalg.norm(Ta.t - Tb.t))
    agreement = float(np.degrees(angle))
    if agreement > cfg.max_disagreement_deg or gap_m > cfg.max_disagreement_m:
        share_a = 1.0 if wa >= wb else 0.0
        pa = _stream_pose(a, ca, None, cfg, share_a)
        pb = _stream_pose(b, cb, T_color_ir, cfg, 1.0 - share_a)
        chosen = pa if share_a else pb
        return MarkerPose(a.id, ("color", "ir"), chosen.T_color_marker, pa, pb, agreement)
    pa = _stream_pose(a, ca, None, cfg, wa / (wa + wb))
    pb = _stream_pose(b, cb, T_color_ir, cfg, wb / (wa + wb))
    fused = fuse_transforms([Ta, Tb], [wa, wb])
    return MarkerPose(a.id, ("color", "ir"), fused, pa, pb, agreement)
