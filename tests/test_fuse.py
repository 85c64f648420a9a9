"""Fusion: the paper's four cases, frames, ambiguity, weights, and averaging properties."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from retrocam.detect import Detection, PoseCandidate
from retrocam.fuse import FusionConfig, extrinsic_covariance, fuse, weight_of
from retrocam.geometry import Transform, pose_difference, quat_angle, rotation_angle
from retrocam.pose_covariance import rotate_covariance
from retrocam.pose_fusion import chi2_quantile_6dof, fuse_information

T_COLOR_IR = Transform.from_euler_xyz((0.004, -0.01, 0.002), (0.015, 0.0003, -0.0002))

angles = st.floats(-math.pi, math.pi, allow_nan=False)
coords = st.floats(-0.5, 0.5, allow_nan=False)
dists = st.floats(0.3, 3.0, allow_nan=False)


@st.composite
def poses(draw: st.DrawFn) -> Transform:
    a, b, c = draw(angles), draw(angles), draw(angles)
    return Transform.from_euler_xyz((a, b, c), (draw(coords), draw(coords), draw(dists)))


def detection(
    marker_id: int, stream: str, *poses_and_errors: tuple[Transform, float], side_px: float = 80.0
) -> Detection:
    h = side_px / 2
    corners = np.array([[-h, -h], [h, -h], [h, h], [-h, h]]) + 400.0
    cands = tuple(PoseCandidate(T, e) for T, e in poses_and_errors)
    return Detection(marker_id, stream, corners, 0.15, cands)  # type: ignore[arg-type]


def in_ir(T_color_marker: Transform) -> Transform:
    return T_COLOR_IR.inverse() @ T_color_marker


def test_neither_stream_means_nothing() -> None:
    assert fuse([], [], T_COLOR_IR) == []


@given(poses())
def test_color_only_publishes_the_color_pose(T: Transform) -> None:
    (m,) = fuse([detection(3, "color", (T, 0.2))], [], T_COLOR_IR)
    assert m.sources == ("color",)
    assert m.T_color_marker.almost_equal(T)
    assert m.ir is None
    assert m.distance_m == pytest.approx(float(np.linalg.norm(T.t)))


@given(poses())
def test_ir_only_publishes_the_ir_pose_in_the_colour_frame(T: Transform) -> None:
    (m,) = fuse([], [detection(3, "ir", (in_ir(T), 0.2))], T_COLOR_IR)
    assert m.sources == ("ir",)
    assert m.T_color_marker.almost_equal(T, atol_m=1e-9, atol_rad=1e-7)
    assert m.color is None


@given(poses(), st.sampled_from(["uncertainty", "equal"]), st.floats(10, 300), st.floats(10, 300))
def test_identical_poses_fuse_to_themselves(
    T: Transform, weights: str, side_a: float, side_b: float
) -> None:
    cfg = FusionConfig(weights=weights)  # type: ignore[arg-type]
    (m,) = fuse(
        [detection(1, "color", (T, 0.1), side_px=side_a)],
        [detection(1, "ir", (in_ir(T), 0.3), side_px=side_b)],
        T_COLOR_IR,
        cfg,
    )
    assert m.sources == ("color", "ir")
    assert m.T_color_marker.almost_equal(T, atol_m=1e-9, atol_rad=1e-6)


@settings(max_examples=60)
@given(poses(), poses())
def test_fusion_is_symmetric_in_the_streams(A: Transform, B: Transform) -> None:
    # With co-located cameras and equal evidence, swapping which stream saw which pose
    # changes nothing. Poses far apart are not averaged (see the disagreement test).
    # Two rotations (nearly) 180 degrees apart have no unique mean: every rotation on the
    # great circle between them is one, so the property holds only away from that case.
    assume(math.degrees(quat_angle(A.quat, B.quat)) < 170.0)
    cfg = FusionConfig(max_disagreement_deg=180.0, max_disagreement_m=10.0)
    one = fuse([detection(1, "color", (A, 0.2))], [detection(1, "ir", (B, 0.2))], Transform(), cfg)[
        0
    ]
    two = fuse([detection(1, "color", (B, 0.2))], [detection(1, "ir", (A, 0.2))], Transform(), cfg)[
        0
    ]
    assert np.allclose(one.T_color_marker.t, two.T_color_marker.t, atol=1e-9)
    assert quat_angle(one.T_color_marker.quat, two.T_color_marker.quat) < 1e-6


def test_plus_minus_180_degrees_averages_to_180() -> None:
    t = (0.1, 0.0, 1.0)
    a = Transform.from_euler_xyz((0.0, 0.0, math.radians(179.0)), t)
    b = Transform.from_euler_xyz((0.0, 0.0, math.radians(-179.0)), t)
    cfg = FusionConfig(weights="equal")
    (m,) = fuse(
        [detection(1, "color", (a, 0.1))], [detection(1, "ir", (in_ir(b), 0.1))], T_COLOR_IR, cfg
    )
    half_turn = Transform.from_euler_xyz((0.0, 0.0, math.pi)).R
    # An Euler-angle average would give 0 degrees: 180 degrees off.
    assert math.degrees(rotation_angle(m.T_color_marker.R, half_turn)) < 1e-4
    assert m.agreement_deg == pytest.approx(2.0, abs=1e-6)


def test_equal_weights_give_the_midpoint() -> None:
    a = Transform.from_euler_xyz((math.pi, 0.3, 0.0), (0.0, 0.0, 1.0))
    b = Transform.from_euler_xyz((math.pi, 0.3, 0.0), (0.02, 0.0, 1.04))
    (m,) = fuse(
        [detection(1, "color", (a, 0.1), side_px=200)],
        [detection(1, "ir", (in_ir(b), 0.9), side_px=20)],
        T_COLOR_IR,
        FusionConfig(weights="equal"),
    )
    assert np.allclose(m.T_color_marker.t, (a.t + b.t) / 2, atol=1e-9)


def test_uncertainty_weights_favour_the_larger_sharper_view() -> None:
    a = Transform.from_euler_xyz((math.pi, 0.3, 0.0), (0.0, 0.0, 1.0))
    b = Transform.from_euler_xyz((math.pi, 0.3, 0.0), (0.02, 0.0, 1.0))
    (m,) = fuse(
        [detection(1, "color", (a, 0.1), side_px=120)],
        [detection(1, "ir", (in_ir(b), 0.1), side_px=40)],
        T_COLOR_IR,
    )
    w_rgb, w_ir = weight_of(120, 0.1, FusionConfig()), weight_of(40, 0.1, FusionConfig())
    assert w_rgb == pytest.approx(9 * w_ir)
    assert m.T_color_marker.t[0] == pytest.approx(0.02 * w_ir / (w_rgb + w_ir), abs=1e-9)
    assert m.color is not None
    assert m.ir is not None
    assert m.color.weight == pytest.approx(0.9)  # its share of the fused pose
    assert m.ir.weight == pytest.approx(0.1)


def test_ambiguity_is_resolved_by_agreement_between_the_streams() -> None:
    truth = Transform.from_euler_xyz((math.pi + 0.05, 0.08, 0.0), (0.0, 0.0, 1.5))
    flip = Transform.from_euler_xyz((math.pi - 0.4, -0.45, 0.0), (0.001, 0.0, 1.5))
    # Colour ranks the wrong solution first by a hair; IR ranks the right one first.
    rgb = detection(5, "color", (flip, 0.20), (truth, 0.21))
    ir = detection(5, "ir", (in_ir(truth), 0.30), (in_ir(flip), 0.33))
    (m,) = fuse([rgb], [ir], T_COLOR_IR)
    assert rotation_angle(m.T_color_marker.R, truth.R) < 1e-6
    assert m.color is not None
    assert m.color.ambiguous
    # Alone, colour would have published the flipped pose.
    (alone,) = fuse([rgb], [], T_COLOR_IR)
    assert rotation_angle(alone.T_color_marker.R, flip.R) < 1e-9


def test_a_clear_second_solution_is_not_considered() -> None:
    truth = Transform.from_euler_xyz((math.pi, 0.5, 0.0), (0.0, 0.0, 1.0))
    other = Transform.from_euler_xyz((math.pi, -0.5, 0.0), (0.0, 0.0, 1.0))
    rgb = detection(5, "color", (truth, 0.1), (other, 2.0))  # ratio 0.05: unambiguous
    ir = detection(5, "ir", (in_ir(other), 0.1), (in_ir(truth), 2.0))
    (m,) = fuse([rgb], [ir], T_COLOR_IR)
    assert m.color is not None
    assert not m.color.ambiguous
    # The two disagree by 57 degrees: not averaged, the heavier (equal here: rgb) wins.
    assert m.agreement_deg == pytest.approx(57.3, abs=0.1)
    assert m.T_color_marker.almost_equal(truth, atol_m=1e-9, atol_rad=1e-9)
    assert m.ir is not None
    assert (m.color.weight, m.ir.weight) == (1.0, 0.0)


def test_repeated_ids_pair_up_by_position() -> None:
    left = Transform.from_euler_xyz((math.pi, 0.3, 0.0), (-0.3, 0.0, 1.0))
    right = Transform.from_euler_xyz((math.pi, 0.3, 0.0), (0.3, 0.0, 1.0))
    out = fuse(
        [detection(9, "color", (left, 0.1)), detection(9, "color", (right, 0.1))],
        [detection(9, "ir", (in_ir(right), 0.1)), detection(9, "ir", (in_ir(left), 0.1))],
        T_COLOR_IR,
    )
    assert [m.sources for m in out] == [("color", "ir"), ("color", "ir")]
    assert sorted(round(float(m.T_color_marker.t[0]), 6) for m in out) == [-0.3, 0.3]
    assert all(m.agreement_deg is not None and m.agreement_deg < 1e-6 for m in out)


def test_detections_without_poses_are_ignored() -> None:
    bare = Detection(4, "color", np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]]))
    assert fuse([bare], [], T_COLOR_IR) == []


def test_fused_pose_beats_the_better_stream_under_its_noise_model() -> None:
    # Corner noise of sigma px on a marker of s px gives pose noise proportional to
    # sigma / s. Simulate exactly that for both streams; inverse-variance weights must
    # then make the fused error smaller than the better stream's (over 2000 draws the
    # mean is known to about 2%, the expected gain here is about 20%).
    rng = np.random.default_rng(5)
    truth = Transform.from_euler_xyz((math.pi, 0.4, 0.1), (0.05, -0.02, 1.2))
    errs = {"rgb": [], "ir": [], "fused": []}
    side_rgb, side_ir, sigma = 90.0, 60.0, 0.3
    for _ in range(2000):
        noisy = {}
        for name, side in (("rgb", side_rgb), ("ir", side_ir)):
            scale = sigma / side
            noisy[name] = Transform.from_quat(
                truth.quat + rng.normal(0, scale, 4) * [1, 1, 1, 0],
                truth.t + rng.normal(0, scale, 3),
            )
        (m,) = fuse(
            [detection(1, "color", (noisy["rgb"], sigma), side_px=side_rgb)],
            [detection(1, "ir", (in_ir(noisy["ir"]), sigma), side_px=side_ir)],
            T_COLOR_IR,
        )
        for name, T in (("rgb", noisy["rgb"]), ("ir", noisy["ir"]), ("fused", m.T_color_marker)):
            errs[name].append(np.linalg.norm(T.t - truth.t))
    mean = {k: float(np.mean(v)) for k, v in errs.items()}
    assert mean["fused"] < 0.95 * min(mean["rgb"], mean["ir"])


# -- covariance fusion ------------------------------------------------------------------------


def diag_cov(pos_m: tuple[float, float, float], rot_rad: float = 1e-3) -> np.ndarray:
    return np.diag([pos_m[0] ** 2, pos_m[1] ** 2, pos_m[2] ** 2] + [rot_rad**2] * 3)


def with_cov(
    marker_id: int,
    stream: str,
    *poses: tuple[Transform, float, np.ndarray],
    side_px: float = 80.0,
) -> Detection:
    h = side_px / 2
    corners = np.array([[-h, -h], [h, -h], [h, h], [-h, h]]) + 400.0
    cands = tuple(PoseCandidate(T, e, c) for T, e, c in poses)
    return Detection(marker_id, stream, corners, 0.15, cands)  # type: ignore[arg-type]


def ir_cov(cov_color: np.ndarray) -> np.ndarray:
    """A covariance given in the colour frame, expressed in the IR frame."""
    return rotate_covariance(cov_color, T_COLOR_IR.R.T)


def test_chi_square_quantiles_of_6_dof() -> None:
    assert chi2_quantile_6dof(0.95) == pytest.approx(12.592, abs=1e-3)
    assert chi2_quantile_6dof(0.999) == pytest.approx(22.458, abs=1e-3)


def test_single_streams_publish_their_covariance_in_the_colour_frame() -> None:
    T = Transform.from_euler_xyz((math.pi, 0.3, 0.0), (0.1, 0.0, 1.2))
    cov_ir = diag_cov((0.001, 0.002, 0.01))
    exact = FusionConfig(extrinsic_rotation_deg=0.0, extrinsic_translation_m=0.0)
    (m,) = fuse([], [with_cov(3, "ir", (in_ir(T), 0.1, cov_ir))], T_COLOR_IR, exact)
    assert m.cov is not None
    assert m.ir is not None
    assert m.ir.cov is not None
    assert np.allclose(m.cov, rotate_covariance(cov_ir, T_COLOR_IR.R))
    assert np.allclose(m.ir.cov, m.cov)
    # By default the extrinsic's calibration error comes on top: 0.1 degrees at 1.2 m is
    # about 2 mm across the ray, more than these IR corners allow.
    cfg = FusionConfig()
    (d,) = fuse([], [with_cov(3, "ir", (in_ir(T), 0.1, cov_ir))], T_COLOR_IR)
    assert d.cov is not None
    lever = d.T_color_marker.t - T_COLOR_IR.t
    extra = extrinsic_covariance(lever, cfg)
    assert np.allclose(d.cov, rotate_covariance(cov_ir, T_COLOR_IR.R) + extra)
    assert math.sqrt(extra[0, 0]) > 0.0015
    (c,) = fuse([with_cov(3, "color", (T, 0.1, cov_ir))], [], T_COLOR_IR)
    assert c.cov is not None
    assert np.allclose(c.cov, cov_ir)


def test_information_fusion_takes_each_direction_from_the_stream_that_knows_it() -> None:
    truth = Transform.from_euler_xyz((math.pi, 0.3, 0.0), (0.0, 0.0, 1.0))
    # Colour knows x well and z badly; IR the other way round.
    a = Transform(truth.R, truth.t + np.array([0.001, 0.0, 0.02]))
    b = Transform(truth.R, truth.t + np.array([0.02, 0.0, 0.001]))
    cov_a = diag_cov((0.001, 0.001, 0.02))
    cov_b = diag_cov((0.02, 0.001, 0.001))
    # The algebra of the information form, with the extrinsic taken as exact.
    exact = FusionConfig(extrinsic_rotation_deg=0.0, extrinsic_translation_m=0.0)
    (m,) = fuse(
        [with_cov(1, "color", (a, 0.1, cov_a))],
        [with_cov(1, "ir", (in_ir(b), 0.1, ir_cov(cov_b)))],
        T_COLOR_IR,
        exact,
    )
    assert m.cov is not None
    err = m.T_color_marker.t - truth.t
    assert abs(err[0]) < 0.0015  # from colour
    assert abs(err[2]) < 0.0015  # from IR
    # A scalar weight can only slide along the line between the two.
    (s,) = fuse(
        [with_cov(1, "color", (a, 0.1, cov_a))],
        [with_cov(1, "ir", (in_ir(b), 0.1, ir_cov(cov_b)))],
        T_COLOR_IR,
        FusionConfig(weights="uncertainty"),
    )
    assert np.linalg.norm(err) < 0.5 * np.linalg.norm(s.T_color_marker.t - truth.t)
    # The fused covariance is the inverse of the summed information.
    expected = np.linalg.inv(np.linalg.inv(cov_a) + np.linalg.inv(cov_b))
    assert np.allclose(m.cov, expected, rtol=1e-3, atol=1e-12)
    assert m.color is not None
    assert m.ir is not None
    assert m.color.weight + m.ir.weight == pytest.approx(1.0)
    assert m.color.weight == pytest.approx(0.5, abs=0.01)  # symmetric information


@given(poses(), st.floats(0.0005, 0.01), st.floats(0.0005, 0.01))
def test_information_fusion_of_identical_poses_is_that_pose(
    T: Transform, sa: float, sb: float
) -> None:
    fused, cov = fuse_information([T, T], [diag_cov((sa, sa, 3 * sa)), diag_cov((sb, sb, sb))])
    assert fused.almost_equal(T, atol_m=1e-12, atol_rad=1e-9)
    assert np.all(np.diag(cov) <= np.diag(diag_cov((sb, sb, sb))) + 1e-18)


def test_fused_rotation_is_the_information_weighted_tangent_mean() -> None:
    base = Transform.from_euler_xyz((math.pi, 0.2, 0.1), (0.0, 0.0, 1.0))
    tilt = Transform.from_euler_xyz((0.02, 0.0, 0.0)).R
    other = Transform(tilt @ base.R, base.t)
    cov_a = diag_cov((0.001,) * 3, 0.01)
    cov_b = diag_cov((0.001,) * 3, 0.01 * math.sqrt(3))  # a third of the information
    fused, _ = fuse_information([base, other], [cov_a, cov_b])
    d = pose_difference(base, fused)
    assert d[3] == pytest.approx(0.02 * 0.25, rel=1e-3)
    assert abs(d[4]) < 1e-9
    assert abs(d[5]) < 1e-9


def test_branches_are_chosen_by_mahalanobis_distance() -> None:
    truth = Transform.from_euler_xyz((math.pi + 0.05, 0.08, 0.0), (0.0, 0.0, 1.5))
    flip = Transform.from_euler_xyz((math.pi - 0.4, -0.45, 0.0), (0.001, 0.0, 1.5))
    cov = diag_cov((0.002, 0.002, 0.01), 0.05)
    rgb = with_cov(5, "color", (flip, 0.20, cov), (truth, 0.21, cov))
    ir = with_cov(5, "ir", (in_ir(truth), 0.30, ir_cov(cov)), (in_ir(flip), 0.33, ir_cov(cov)))
    (m,) = fuse([rgb], [ir], T_COLOR_IR)
    assert rotation_angle(m.T_color_marker.R, truth.R) < 1e-6
    assert m.cov is not None


def test_the_chi_square_gate_flags_inconsistent_streams_and_inflates_the_covariance() -> None:
    # 2 cm apart (inside the 10 cm outer limit) with millimetre covariances: inconsistent.
    a = Transform.from_euler_xyz((math.pi, 0.3, 0.0), (0.0, 0.0, 1.0))
    b = Transform(a.R, a.t + np.array([0.02, 0.0, 0.0]))
    cov_a = diag_cov((0.001, 0.001, 0.002))
    cov_b = diag_cov((0.002, 0.002, 0.004))
    rgb = with_cov(1, "color", (a, 0.1, cov_a))
    ir = with_cov(1, "ir", (in_ir(b), 0.1, ir_cov(cov_b)))
    exact = FusionConfig(extrinsic_rotation_deg=0.0, extrinsic_translation_m=0.0)
    (m,) = fuse([rgb], [ir], T_COLOR_IR, exact)
    assert m.consistent is False
    assert m.streams_d2 == pytest.approx(0.02**2 / (0.001**2 + 0.002**2), rel=1e-3)
    # Still the information-weighted mean (4:1 in x), with a covariance that covers the gap.
    assert m.T_color_marker.t[0] == pytest.approx(0.02 * 0.2, rel=1e-3)
    plain = np.linalg.inv(np.linalg.inv(cov_a) + np.linalg.inv(cov_b))
    assert m.cov is not None
    assert np.allclose(m.cov, plain * m.streams_d2 / chi2_quantile_6dof(0.999), rtol=1e-3)
    # Within a looser gate, the same pair is consistent and its covariance is not inflated.
    loose_gate = FusionConfig(
        gate_probability=1 - 1e-15, extrinsic_rotation_deg=0.0, extrinsic_translation_m=0.0
    )
    (loose,) = fuse([rgb], [ir], T_COLOR_IR, loose_gate)
    assert loose.consistent is True
    assert loose.cov is not None
    assert np.allclose(loose.cov, plain, rtol=1e-3)


def test_the_outer_limits_hold_whatever_the_covariances_say() -> None:
    a = Transform.from_euler_xyz((math.pi, 0.3, 0.0), (0.0, 0.0, 1.0))
    b = Transform(a.R, a.t + np.array([0.15, 0.0, 0.0]))
    huge = diag_cov((1.0, 1.0, 1.0), 1.0)
    (m,) = fuse(
        [with_cov(1, "color", (a, 0.1, huge))],
        [with_cov(1, "ir", (in_ir(b), 0.1, ir_cov(huge)))],
        T_COLOR_IR,
    )
    assert m.color is not None
    assert {m.color.weight, m.ir.weight if m.ir else None} == {1.0, 0.0}


def test_scalar_weights_still_give_a_covariance() -> None:
    a = Transform.from_euler_xyz((math.pi, 0.3, 0.0), (0.0, 0.0, 1.0))
    cov = diag_cov((0.001, 0.001, 0.004))
    (m,) = fuse(
        [with_cov(1, "color", (a, 0.1, cov))],
        [with_cov(1, "ir", (in_ir(a), 0.1, ir_cov(cov)))],
        T_COLOR_IR,
        FusionConfig(weights="equal"),
    )
    assert m.cov is not None
    assert np.allclose(m.cov, cov / 2)


def test_a_stream_pose_with_another_weight_or_covariance_keeps_every_other_field() -> None:
    """``with_weight`` and ``with_cov`` build the pose field by field (for speed); they must
    equal ``dataclasses.replace``. A field added to ``StreamPose`` must be added to both
    builders too (a new field with a default would otherwise be reset), so the fields
    are listed here and a new one fails this test until the builders are seen to."""
    import dataclasses

    from retrocam.fuse import StreamPose

    assert [f.name for f in dataclasses.fields(StreamPose)] == [
        "T_color_marker",
        "reproj_px",
        "side_px",
        "weight",
        "ambiguous",
        "detection",
        "cov",
    ]

    det = Detection(3, "ir", np.array([[0.0, 0], [10, 0], [10, 10], [0, 10]]))
    sp = StreamPose(
        Transform(t=np.array([0.1, 0.2, 1.0])), 0.3, 10.0, 0.7, True, det, np.eye(6) * 1e-4
    )
    cov = np.eye(6) * 2e-4
    for made, wanted in (
        (sp.with_weight(0.25), dataclasses.replace(sp, weight=0.25)),
        (sp.with_cov(cov), dataclasses.replace(sp, cov=cov)),
        (sp.with_cov(None), dataclasses.replace(sp, cov=None)),
    ):
        for f in dataclasses.fields(StreamPose):
            assert getattr(made, f.name) is getattr(wanted, f.name) or (
                getattr(made, f.name) == getattr(wanted, f.name)
            ), f.name


def test_a_detections_side_is_numpys_mean_of_its_four_sides_to_the_last_bit() -> None:
    """``side_px`` is worked out in plain floats in numpy's order (it is in every pose's
    weight and the contract's ``side_px``, so replays must not change by a bit)."""
    rng = np.random.default_rng(11)
    for _ in range(2000):
        c = rng.normal(0.0, 200.0, (4, 2)) + rng.uniform(0.0, 1000.0, 2)
        want = float(np.mean(np.linalg.norm(c - np.roll(c, -1, axis=0), axis=1)))
        assert Detection(1, "color", c).side_px == want
