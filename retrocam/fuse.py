"""Fusion of the colour and IR detections of one frame pair into one pose per marker.

The paper's four cases, per marker id:

- neither stream saw it: nothing;
- colour only / IR only: that stream's pose, tagged with its source;
- both: one fused pose.

Done correctly:

- IR poses are moved into the colour optical frame with ``T_color_ir`` first.
- Where a stream's pose is ambiguous (IPPE's two solutions fit about equally),
  the pair of solutions on which the streams agree best is used.
- With ``weights: covariance`` (the default) every pose carries its 6x6
  covariance (``pose_covariance.py``), and the two are combined in information
  form in the tangent space of the colour optical frame: linearised about the
  better-determined pose, ``d = (I_a + I_b)^-1 (I_a d_a + I_b d_b)`` with
  ``I = cov^-1``, applied, and repeated once more about the result. The fused
  covariance is ``(I_a + I_b)^-1``. Each stream counts in each direction by
  how well it knows it: the coarser IR stream weighs little along the viewing
  ray, where a square's depth is weak, and more across it.
- An IR pose in the colour frame is only as good as ``T_color_ir``. Before it
  is fused its covariance gains what a calibration error of
  ``extrinsic_rotation_deg`` / ``extrinsic_translation_m`` does to it
  (``extrinsic_covariance``; both 0 by default: exact): a tenth of
  a degree moves a marker at 2 m by 3.5 mm across the ray, far more than the IR
  corners allow. Taken as exact, the extrinsic lets the two streams' thin error
  ellipsoids, a baseline apart, triangulate depth from their lateral
  disagreement, which puts the fused pose beyond both streams along the ray:
  a 0.1 degree error made a Kinect's fused translation ten times worse than
  colour alone, most pairs worse than both streams.
- IPPE branches are chosen by the Mahalanobis distance between the streams,
  ``d2 = e^T (cov_a + cov_b)^-1 e``. A pair beyond the chi-square quantile
  ``gate_probability`` (6 dof) is flagged inconsistent and its fused
  covariance inflated by ``d2 / quantile``; pairs beyond the outer limits
  ``max_disagreement_deg`` / ``max_disagreement_m`` are reported, not averaged.
- ``weights: uncertainty`` (scalar inverse variances of a corner noise model,
  ``w = (s / sigma)^2``, ``sigma^2 = reproj_px^2 + corner_noise_px^2``) and
  ``weights: equal`` (the paper's plain average) average rotations as
  quaternions by Markley's eigenvector method and translations by the weighted
  mean. Covariance fusion falls back to ``uncertainty`` for poses without a
  covariance.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from .assignment import assign_by_id
from .detect import Detection, PoseCandidate
from .geometry import (
    FloatArray,
    Transform,
    rotation_angle,
)
from .pose_covariance import rotate_covariance
from .pose_fusion import (
    chi2_quantile_6dof,
    fuse_transforms,
    fuse_two,
    mahalanobis2_two,
)
from .schema import check, in_range, non_negative, positive
from .small_arrays import norm

Weights = Literal["covariance", "uncertainty", "equal"]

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
        default="covariance",
        metadata={
            "doc": "covariance: information fusion of the poses' 6x6 covariances; "
            "uncertainty: scalar inverse-variance weights; equal: the paper's plain average"
        },
    )
    gate_probability: float = field(
        default=0.999,
        metadata={
            **check(in_range(0, 1)),
            "doc": "covariance: streams beyond this chi-square quantile (6 dof) are "
            "flagged inconsistent and the fused covariance inflated to cover them",
        },
    )
    corner_noise_px: float = field(
        default=0.3,
        metadata={**check(positive), "doc": "uncertainty: corner noise floor of the weight model"},
    )
    ambiguity_ratio: float = field(
        default=0.6,
        metadata={
            **check(in_range(0, 1)),
            "doc": "an IPPE solution counts as a rival when best/second error exceeds this",
        },
    )
    # A real T_color_ir is never exact, and fusion that takes it as exact triangulates
    # depth from the streams' small lateral gap: 0.1 degrees of calibration error made
    # the fused translation 3-12x colour's (tests/test_fusion_accuracy.py). The defaults
    # are what a factory calibration holds to (D435 and Kinect V2 alike, about 0.1
    # degrees and half a millimetre); 0 takes the extrinsic as exact.
    extrinsic_rotation_deg: float = field(
        default=0.1,
        metadata={
            **check(non_negative),
            "doc": "covariance: standard deviation, per axis, of the rotation of T_color_ir "
            "(its calibration error), added to every IR pose in the colour frame; 0 takes "
            "the extrinsic as exact",
        },
    )
    extrinsic_translation_m: float = field(
        default=0.0005,
        metadata={
            **check(non_negative),
            "doc": "covariance: standard deviation, per axis, of the translation of T_color_ir",
        },
    )
    max_disagreement_deg: float = field(
        default=20.0,
        metadata={
            **check(positive),
            "doc": "outer limit: streams further apart are reported, never averaged",
        },
    )
    max_disagreement_m: float = field(
        default=0.10,
        metadata={
            **check(positive),
            "doc": "outer limit: streams further apart are reported, never averaged",
        },
    )


@dataclass(frozen=True, eq=False)
class StreamPose:
    """One stream's pose of a marker, in the colour optical frame.

    Attributes:
        T_color_marker: the pose.
        reproj_px: RMS corner reprojection error of this solution in that stream's image.
        side_px: apparent marker side in that stream's image.
        weight: this pose's share of the published pose, 0..1: 1.0 when it
            stands alone, 1.0 or 0.0 when the streams disagreed and one was chosen;
            when averaged, its normalised weight, or under ``weights: covariance``
            its share of the fused information, ``trace(cov_fused @ cov^-1) / 6``
            (the mean over the six directions of the fraction it contributed; the
            two shares add up to 1).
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

    def with_weight(self, weight: float) -> StreamPose:
        """This pose with another ``weight``: ``dataclasses.replace`` without its cost
        (20 us a call, four calls a fused marker; a test holds the two equal)."""
        return StreamPose(
            self.T_color_marker,
            self.reproj_px,
            self.side_px,
            weight,
            self.ambiguous,
            self.detection,
            self.cov,
        )

    def with_cov(self, cov: FloatArray | None) -> StreamPose:
        """This pose with another ``cov`` (as ``with_weight``)."""
        return StreamPose(
            self.T_color_marker,
            self.reproj_px,
            self.side_px,
            self.weight,
            self.ambiguous,
            self.detection,
            cov,
        )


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
        streams_d2: squared Mahalanobis distance between the two streams' poses
            (6 dof), when both saw it and both have a covariance.
        consistent: whether ``streams_d2`` lies within the chi-square gate
            (``gate_probability``); None unless ``streams_d2`` is known.
    """

    id: int
    sources: tuple[str, ...]
    T_color_marker: Transform
    color: StreamPose | None = None
    ir: StreamPose | None = None
    agreement_deg: float | None = None
    cov: FloatArray | None = None
    track: TrackInfo | None = None
    streams_d2: float | None = None
    consistent: bool | None = None

    @property
    def distance_m(self) -> float:
        """Distance from the colour camera to the marker centre."""
        return norm(self.T_color_marker.t)


def weight_of(side_px: float, reproj_px: float, cfg: FusionConfig) -> float:
    """Inverse-variance weight of one pose under the scalar corner noise model."""
    if cfg.weights == "equal":
        return 1.0
    sigma2 = reproj_px**2 + cfg.corner_noise_px**2
    return float(side_px**2 / sigma2)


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
    if T_color_cam is None:
        T, cov = cand.T_cam_marker, cand.cov
    else:
        T = T_color_cam @ cand.T_cam_marker
        cov = None if cand.cov is None else rotate_covariance(cand.cov, T_color_cam.R)
    return StreamPose(
        T_color_marker=T,
        reproj_px=cand.reproj_px,
        side_px=det.side_px,
        weight=1.0 if weight is None else weight,
        ambiguous=len(_plausible(det, cfg)) > 1,
        detection=det,
        cov=cov,
    )


def extrinsic_covariance(lever_m: FloatArray, cfg: FusionConfig) -> FloatArray:
    """What an error in ``T_color_ir`` adds to an IR pose's covariance in the colour frame.

    With ``T_color_ir = (Exp(phi) R, t + tau)``, an IR pose ``(R_ir, t_ir)`` lands at
    ``t = Exp(phi) R t_ir + t + tau`` and ``Exp(phi) R R_ir``: its position moves by
    ``phi x lever + tau`` (``lever`` = ``R t_ir``, from the IR camera to the marker, in
    colour axes) and its rotation by ``phi``. So a calibration good to 0.1 degrees
    moves a marker at 2 m by 3.5 mm across the ray, ten times what the IR corners
    themselves allow there. The error is the same in every pair, not noise that
    averages out, which is why it belongs to the IR pose and not to the fused one.
    """
    s_phi = float(np.radians(cfg.extrinsic_rotation_deg)) ** 2
    s_tau = cfg.extrinsic_translation_m**2
    x, y, z = np.asarray(lever_m, dtype=np.float64).reshape(3).tolist()
    # d(position)/d(phi) = -[lever]x; d(rotation)/d(phi) = I.
    A = np.array(
        [
            [0.0, z, -y],
            [-z, 0.0, x],
            [y, -x, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
        ]
    )
    out = s_phi * (A @ A.T)
    for k in range(3):
        out[k, k] += s_tau
    return out


def _with_extrinsic(p: StreamPose, T_color_ir: Transform, cfg: FusionConfig) -> StreamPose:
    if p.cov is None:
        return p
    lever = p.T_color_marker.t - T_color_ir.t
    return p.with_cov(p.cov + extrinsic_covariance(lever, cfg))


def _pair_up(
    color: list[Detection], ir: list[Detection], T_color_ir: Transform
) -> list[tuple[Detection | None, Detection | None]]:
    """Match same-id detections across streams (``assignment.assign_by_id``: ids may
    repeat in a scene, and its copies are matched with the least summed distance)."""

    def cost(i: int, j: int) -> float:
        a, b = color[i].best, ir[j].best
        if a is None or b is None:
            return math.inf
        return norm(a.T_cam_marker.t - (T_color_ir @ b.T_cam_marker).t)

    matched = assign_by_id([a.id for a in color], [b.id for b in ir], cost)
    pairs: list[tuple[Detection | None, Detection | None]] = [
        (color[i], ir[j]) for i, j in enumerate(matched) if j is not None
    ]
    used = {j for j in matched if j is not None}
    pairs.extend((a, None) for a, j in zip(color, matched, strict=True) if j is None)
    pairs.extend((None, b) for j, b in enumerate(ir) if j not in used)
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
    formed: the heavier pose is published and both stream poses are reported,
    so a wrong match never yields a pose between two truths. Under
    ``weights: covariance`` a pair beyond the chi-square gate is still fused,
    flagged ``consistent=False``, with its covariance inflated to cover the gap.
    """
    cfg = cfg or FusionConfig()
    out: list[MarkerPose] = []
    posed_color = [d for d in color if d.candidates]
    posed_ir = [d for d in ir if d.candidates]
    for a, b in _pair_up(posed_color, posed_ir, T_color_ir):
        if a is not None and b is None:
            sp = _stream_pose(a, a.candidates[0], None, cfg, None)
            out.append(MarkerPose(a.id, ("color",), sp.T_color_marker, color=sp, cov=sp.cov))
        elif b is not None and a is None:
            # In the colour frame an IR pose is as uncertain as the extrinsic that put it there.
            sp = _with_extrinsic(
                _stream_pose(b, b.candidates[0], T_color_ir, cfg, None), T_color_ir, cfg
            )
            out.append(MarkerPose(b.id, ("ir",), sp.T_color_marker, ir=sp, cov=sp.cov))
        elif a is not None and b is not None:
            out.append(_fuse_both(a, b, T_color_ir, cfg))
    return sorted(out, key=lambda m: (m.id, m.distance_m))


def _with_cov(cands: tuple[PoseCandidate, ...]) -> bool:
    return all(c.cov is not None for c in cands)


def _fuse_both(a: Detection, b: Detection, T_color_ir: Transform, cfg: FusionConfig) -> MarkerPose:
    plausible_a, plausible_b = _plausible(a, cfg), _plausible(b, cfg)
    if cfg.weights == "covariance" and _with_cov(plausible_a) and _with_cov(plausible_b):
        return _fuse_covariance(a, b, plausible_a, plausible_b, T_color_ir, cfg)
    best = None
    for ca in plausible_a:
        for cb in plausible_b:
            Tb = T_color_ir @ cb.T_cam_marker
            angle = rotation_angle(ca.T_cam_marker.R, Tb.R)
            # Prefer agreement; break ties by the summed reprojection error.
            score = (angle, ca.reproj_px + cb.reproj_px)
            if best is None or score < best[0]:
                best = (score, ca, cb)
    assert best is not None
    (angle, _), ca, cb = best
    scalar = replace(cfg, weights="uncertainty") if cfg.weights == "covariance" else cfg
    wa = weight_of(a.side_px, ca.reproj_px, scalar)
    wb = weight_of(b.side_px, cb.reproj_px, scalar)
    pa = _stream_pose(a, ca, None, cfg, wa / (wa + wb))
    pb = _stream_pose(b, cb, T_color_ir, cfg, wb / (wa + wb))
    agreement = float(np.degrees(angle))
    if _beyond_limits(pa, pb, agreement, cfg):
        return _chosen(a.id, pa, pb, agreement, wa >= wb)
    fused = fuse_transforms([pa.T_color_marker, pb.T_color_marker], [wa, wb])
    cov = None
    if pa.cov is not None and pb.cov is not None:
        # The covariance of a weighted mean of two independent estimates.
        cov = pa.weight**2 * pa.cov + pb.weight**2 * pb.cov
    return MarkerPose(a.id, ("color", "ir"), fused, pa, pb, agreement, cov)


def _beyond_limits(pa: StreamPose, pb: StreamPose, agreement_deg: float, cfg: FusionConfig) -> bool:
    gap_m = norm(pa.T_color_marker.t - pb.T_color_marker.t)
    return agreement_deg > cfg.max_disagreement_deg or gap_m > cfg.max_disagreement_m


def _chosen(
    marker_id: int, pa: StreamPose, pb: StreamPose, agreement_deg: float, first: bool
) -> MarkerPose:
    """The streams disagree: publish one, report both."""
    pa = pa.with_weight(1.0 if first else 0.0)
    pb = pb.with_weight(0.0 if first else 1.0)
    chosen = pa if first else pb
    return MarkerPose(
        marker_id, ("color", "ir"), chosen.T_color_marker, pa, pb, agreement_deg, chosen.cov
    )


def _fuse_covariance(
    a: Detection,
    b: Detection,
    plausible_a: tuple[PoseCandidate, ...],
    plausible_b: tuple[PoseCandidate, ...],
    T_color_ir: Transform,
    cfg: FusionConfig,
) -> MarkerPose:
    best: tuple[tuple[float, float], StreamPose, StreamPose] | None = None
    # The IR poses with the extrinsic's uncertainty: against the colour pose, the error
    # of T_color_ir is an error of the IR pose (see extrinsic_covariance).
    poses_b = [
        _with_extrinsic(_stream_pose(b, cb, T_color_ir, cfg, None), T_color_ir, cfg)
        for cb in plausible_b
    ]
    for ca in plausible_a:
        pa = _stream_pose(a, ca, None, cfg, None)
        for cb, pb in zip(plausible_b, poses_b, strict=True):
            assert pa.cov is not None
            assert pb.cov is not None
            d2 = mahalanobis2_two(pa.T_color_marker, pa.cov, pb.T_color_marker, pb.cov)
            score = (d2, ca.reproj_px + cb.reproj_px)
            if best is None or score < best[0]:
                best = (score, pa, pb)
    assert best is not None
    (d2, _), pa, pb = best
    assert pa.cov is not None
    assert pb.cov is not None
    # fuse_information_terms of the two, and the angle between them (compiled).
    fused, cov, share_a, angle = fuse_two(pa.T_color_marker, pa.cov, pb.T_color_marker, pb.cov)
    agreement = math.degrees(angle)
    gate = chi2_quantile_6dof(cfg.gate_probability)
    consistent = d2 <= gate
    if _beyond_limits(pa, pb, agreement, cfg):
        chosen = _chosen(a.id, pa, pb, agreement, share_a >= 0.5)
        return replace(chosen, streams_d2=d2, consistent=consistent)
    if not consistent:
        # The streams differ by more than their covariances allow: at least one is
        # biased. Averaging still beats guessing which (both cannot be checked
        # here), but the published covariance must cover the disagreement.
        cov = cov * (d2 / gate)
    pa = pa.with_weight(share_a)
    pb = pb.with_weight(1.0 - share_a)
    return MarkerPose(
        a.id, ("color", "ir"), fused, pa, pb, agreement, cov, streams_d2=d2, consistent=consistent
    )
