"""The per-pair pose steps give the stored results (tests/floor_cases.py).

Each step is fed the stored inputs of the cases and must give the stored
outputs to 1e-9 relative (of the largest entry of the matrix or vector being
compared): the steps were rewritten for speed, and the rewrite reorders sums
and products of doubles, which changes the last bits and nothing else (a
change of the method, a finite-difference step or an iteration count would
show as 1e-7 or more). Poses are compared as translation in metres and
rotation angle in radians, to 1e-9 (a nanometre; far below what a marker
pose resolves). The tracker steps through whole sequences, so that an error
carried from pair to pair would show as well.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from retrocam.detect import (
    Detection,
    PoseCandidate,
    estimate_poses,
    marker_object_points,
)
from retrocam.fuse import FusionConfig, MarkerPose, fuse
from retrocam.geometry import Transform, rotation_angle
from retrocam.pose_covariance import (
    CornerNoise,
    clipped_near,
    corner_noise,
    model_for,
    pixel_jacobian,
    pixel_jacobians,
    pose_covariance,
    pose_covariances,
    with_covariances,
)
from retrocam.result import PairResult
from retrocam.sim.sensors import preset
from retrocam.stages.registry import StageConfig, build_stages
from retrocam.stages.tracker import TrackerOptions

from .floor_cases import PATH, SEQUENCES, blank_pair

REL = 1e-9
POSE_TOL = 1e-9
#: The streams' Mahalanobis distance, of a rotation difference of 1e-4 to 1e-2 rad taken
#: by OpenCV's Rodrigues log, which reads the angle as ``acos`` of the trace: a change of
#: 1e-16 in the rotation matrix (the relative rotation's product summed in another
#: order; OpenCV also orthonormalises it by SVD, the compiled fusion does not) moves an
#: angle of 1e-4 rad by 1e-12, 1e-8 of it. The fused pose
#: and covariance, taken from the same differences by two linearisation steps, agree to
#: 4e-11 and 2e-15.
D2_REL = 1e-8

pytestmark = pytest.mark.skipif(not PATH.exists(), reason="stored cases missing")


@pytest.fixture(scope="module")
def ref() -> dict[str, Any]:
    with np.load(PATH) as data:
        return {k: data[k] for k in data.files}


def _pose_of(ref: dict[str, Any], prefix: str) -> Transform:
    return Transform._trusted(ref[prefix + "R"], ref[prefix + "t"])


def _same_pose(a: Transform, b: Transform, what: str) -> None:
    dt = float(np.linalg.norm(a.t - b.t))
    da = rotation_angle(a.R, b.R)
    assert dt <= POSE_TOL and da <= POSE_TOL, f"{what}: {dt:.2e} m, {da:.2e} rad apart"


def _same(a: Any, b: Any, what: str, rel: float = REL) -> None:
    x = np.asarray(a, dtype=np.float64)
    y = np.asarray(b, dtype=np.float64)
    assert x.shape == y.shape, what
    if np.all(np.isnan(y)):
        assert np.all(np.isnan(x)), f"{what}: expected none"
        return
    scale = max(float(np.max(np.abs(y))), 1e-300)
    err = float(np.max(np.abs(x - y))) / scale
    assert err <= rel, f"{what}: {err:.2e} relative"


def _detections(ref: dict[str, Any], name: str, k: int, stream: str) -> Iterator[str]:
    for j in range(int(ref[f"{name}/{k}/{stream}/count"])):
        yield f"{name}/{k}/{stream}/{j}/"


def _stored_detection(ref: dict[str, Any], p: str, stream: str) -> Detection:
    cands = tuple(
        PoseCandidate(
            _pose_of(ref, f"{p}{i}/"),
            float(ref[f"{p}{i}/reproj"]),
            None if np.all(np.isnan(ref[f"{p}{i}/cov"])) else ref[f"{p}{i}/cov"],
        )
        for i in range(int(ref[p + "n"]))
    )
    return Detection(int(ref[p + "id"]), stream, ref[p + "corners"], float(ref[p + "size"]), cands)  # type: ignore[arg-type]


def _cases(ref: dict[str, Any]) -> Iterator[tuple[str, str, int]]:
    for name, (sensor, *_rest) in SEQUENCES.items():
        for k in range(int(ref[f"{name}/pairs"])):
            yield name, sensor, k


def test_the_cases_cover_both_streams_two_markers_and_ambiguous_poses(ref: dict[str, Any]) -> None:
    counts = {
        s: sum(int(ref[f"{n}/{k}/{s}/count"]) for n, _, k in _cases(ref)) for s in ("color", "ir")
    }
    assert counts["color"] >= 40 and counts["ir"] >= 40, counts
    ratios = [
        float(ref[p + "0/reproj"] / ref[p + "1/reproj"])
        for n, _, k in _cases(ref)
        for s in ("color", "ir")
        for p in _detections(ref, n, k, s)
        if int(ref[p + "n"]) == 2
    ]
    # Fusion considers both branches above 0.6 (FusionConfig.ambiguity_ratio).
    assert sum(r >= FusionConfig().ambiguity_ratio for r in ratios) >= 4


def test_poses_are_the_stored_ones(ref: dict[str, Any]) -> None:
    for name, sensor, k in _cases(ref):
        cams = {"color": preset(sensor).color, "ir": preset(sensor).ir}
        for stream in ("color", "ir"):
            for p in _detections(ref, name, k, stream):
                cands = estimate_poses(ref[p + "corners"], float(ref[p + "size"]), cams[stream])
                assert len(cands) == int(ref[p + "n"]), p
                for i, c in enumerate(cands):
                    _same_pose(c.T_cam_marker, _pose_of(ref, f"{p}{i}/"), p)
                    _same(c.reproj_px, ref[f"{p}{i}/reproj"], p + " reprojection")


def test_covariances_are_the_stored_ones(ref: dict[str, Any]) -> None:
    model = model_for("edges")
    for name, sensor, k in _cases(ref):
        cams = {"color": preset(sensor).color, "ir": preset(sensor).ir}
        for stream in ("color", "ir"):
            gray = ref[f"{name}/{k}/{stream}/gray"]
            raw = ref[f"{name}/{k}/{stream}/raw"]
            for p in _detections(ref, name, k, stream):
                corners = ref[p + "corners"]
                clipped = clipped_near(raw, corners)
                assert clipped == bool(ref[p + "clipped"]), p
                noise = corner_noise(gray, corners, model, clipped)
                _same(noise.sigma_px, ref[p + "sigma"], p + " sigma")
                _same(noise.common_px, ref[p + "common"], p + " common")
                det = _stored_detection(ref, p, stream)
                bare = tuple(PoseCandidate(c.T_cam_marker, c.reproj_px) for c in det.candidates)
                obj = marker_object_points(float(ref[p + "size"]))
                got = with_covariances(bare, gray, corners, obj, cams[stream], model, clipped)
                for i, c in enumerate(got):
                    _same(np.nan if c.cov is None else c.cov, ref[f"{p}{i}/cov"], f"{p}{i} cov")


def _fused(ref: dict[str, Any], name: str, sensor: str, k: int) -> list[MarkerPose]:
    color = [_stored_detection(ref, p, "color") for p in _detections(ref, name, k, "color")]
    ir = [_stored_detection(ref, p, "ir") for p in _detections(ref, name, k, "ir")]
    return fuse(color, ir, preset(sensor).T_color_ir, FusionConfig())


def test_fused_poses_are_the_stored_ones(ref: dict[str, Any]) -> None:
    for name, sensor, k in _cases(ref):
        markers = _fused(ref, name, sensor, k)
        f = f"{name}/{k}/fused/"
        assert len(markers) == int(ref[f + "count"]), f
        for i, m in enumerate(markers):
            p = f"{f}{i}/"
            assert m.id == int(ref[p + "id"]) and ",".join(m.sources) == str(ref[p + "sources"])
            _same_pose(m.T_color_marker, _pose_of(ref, p), p)
            _same(np.nan if m.cov is None else m.cov, ref[p + "cov"], p + " cov")
            d2 = np.nan if m.streams_d2 is None else m.streams_d2
            _same(d2, ref[p + "d2"], p + " d2", D2_REL)
            agreement = np.nan if m.agreement_deg is None else m.agreement_deg
            _same(agreement, ref[p + "agreement"], p + " agreement")
            for stream, sp in (("color", m.color), ("ir", m.ir)):
                if sp is None:
                    assert f"{p}{stream}/R" not in ref, p
                    continue
                _same_pose(sp.T_color_marker, _pose_of(ref, f"{p}{stream}/"), f"{p}{stream}")
                _same(sp.weight, ref[f"{p}{stream}/weight"], f"{p}{stream} weight")
                _same(_cov(sp.cov), ref[f"{p}{stream}/cov"], f"{p}{stream} cov")


def _cov(c: Any) -> Any:
    return np.full((6, 6), np.nan) if c is None else c


def test_tracker_states_are_the_stored_ones(ref: dict[str, Any]) -> None:
    for name, (sensor, *_rest) in SEQUENCES.items():
        (stage,) = build_stages((StageConfig("tracker", TrackerOptions()),), sensor)
        for k in range(int(ref[f"{name}/pairs"])):
            markers = tuple(_fused(ref, name, sensor, k))
            out = stage.process(PairResult(blank_pair(sensor, k), (), (), markers))
            t = f"{name}/{k}/track/"
            assert len(out.markers) == int(ref[t + "count"]), t
            for i, m in enumerate(out.markers):
                p = f"{t}{i}/"
                assert m.track is not None
                assert m.track.state == str(ref[p + "state"]), p
                assert m.track.id == int(ref[p + "track_id"]), p
                assert m.track.updates == int(ref[p + "updates"]), p
                _same_pose(m.T_color_marker, _pose_of(ref, p), p)
                _same(_cov(m.cov), ref[p + "cov"], p + " cov")
                _same(_cov(m.track.cov_measured), ref[p + "cov_measured"], p + " measured cov")
        stored = {str(a): str(b) for a, b in ref[f"{name}/counters"]}
        assert {a: str(b) for a, b in stage.counters().items()} == stored, name


def _noise() -> CornerNoise:
    return CornerNoise(np.array([0.1, 0.12, 0.09, 0.11]), 0.05, 1.0, np.full(4, 90.0), np.ones(4))


def test_solutions_together_give_what_each_gives_alone(ref: dict[str, Any]) -> None:
    # Stacked arrays run the same formulas; only the order of a few sums may differ.
    p = next(_detections(ref, "d435_headon", 0, "color"))
    det = _stored_detection(ref, p, "color")
    assert len(det.candidates) == 2
    cam = preset("d435").color
    obj = marker_object_points(float(ref[p + "size"]))
    poses = [c.T_cam_marker for c in det.candidates]
    errs = [c.reproj_px for c in det.candidates]
    together = pose_covariances(poses, errs, obj, det.corners_px, cam, _noise())
    for T, e, cov in zip(poses, errs, together, strict=True):
        alone = pose_covariance(T, obj, det.corners_px, cam, _noise(), e)
        assert cov is not None and alone is not None
        _same(cov, alone, "together vs alone")
        _same(pixel_jacobians([T], obj, cam)[0], pixel_jacobian(T, obj, cam), "jacobian")


def test_a_quad_without_an_outward_direction_has_no_covariance() -> None:
    # A corner on the quad's centre: no in/out direction for the common error (before,
    # a division by zero made the covariance NaN, hence None; now it says so directly).
    corners = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 3.0], [1.0, 1.0]])
    T = Transform.from_euler_xyz((0.3, 0.2, 0.0), (0.0, 0.0, 1.0))
    obj = marker_object_points(0.15)
    assert pose_covariance(T, obj, corners, preset("d435").color, _noise(), 0.1) is None
