"""Detection in regions of interest (retrocam/search) against full-frame detection.

The sequence is bench/search_cost.py's: three markers in front of a simulated
D435 at 30 fps, one swinging sideways at up to 1.9 m/s, one entering the view
(from pair 20 in IR, 31 in colour), one standing and then leaving it. Every
``roi`` figure is compared with ``full`` on the same pairs in this process.
"""

from __future__ import annotations

import math
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from bench.search_cost import (
    ENTERING,
    Run,
    entering_delay,
    in_view,
    missed,
    moving_sequence,
    pose_errors,
    processors,
    recall,
    run,
)
from retrocam.config import parse_config
from retrocam.detect import marker_object_points
from retrocam.errors import ConfigError
from retrocam.frames import FramePair
from retrocam.fuse import fuse
from retrocam.geometry import Transform
from retrocam.outputs.base import Output
from retrocam.pipeline import Pipeline, PipelineConfig
from retrocam.result import PairResult
from retrocam.search import Prediction, Predictor, SearchConfig
from retrocam.search.roi import (
    Region,
    crop_perimeter_rate,
    detect_in,
    merge,
    predicted_regions,
    region_around,
)
from retrocam.sim.scene import facing

FRAMES = 60  # bench/search_cost.py's sequence: marker 23 enters both views, marker 3 leaves


@pytest.fixture(scope="module")
def pairs() -> list[FramePair]:
    return moving_sequence("d435", FRAMES, seed=5)


@pytest.fixture(scope="module")
def runs(pairs: list[FramePair]) -> dict[str, Run]:
    return {name: run(proc, pairs) for name, proc in processors().items()}


# -- the search against the full detector ------------------------------------------------


def test_recall_within_one_point_of_full(runs: dict[str, Run], pairs: list[FramePair]) -> None:
    # Recall against ground truth (markers wholly in the image); the target is 1 point.
    for stream in ("color", "ir"):
        full = recall(runs["full"], pairs, stream)
        got = recall(runs["roi none"], pairs, stream)
        print(f"roi none {stream}: recall {got:.3f} (full {full:.3f})")
        assert got >= full - 0.01, (stream, got, full)


def test_ir_first_misses_only_what_ir_did_not_see(
    runs: dict[str, Run], pairs: list[FramePair]
) -> None:
    # guide ir_first has no colour discovery: IR within 1 point, and a colour detection of
    # the full search is missed only where IR did not find that marker and it was not
    # predicted (here marker 3, back in colour view at pair 32 after 23 hid it).
    guided, full = runs["roi ir_first"], runs["full"]
    assert recall(guided, pairs, "ir") >= recall(full, pairs, "ir") - 0.01
    for g, f in zip(guided.results, full.results, strict=True):
        lost = {d.id for d in f.color} - {d.id for d in g.color}
        assert not lost & {d.id for d in g.ir}
    assert missed(guided, full, "color") <= 2


@pytest.mark.parametrize("mode", ["roi none", "roi ir_first"])
def test_pose_error_within_five_percent_of_full(
    runs: dict[str, Run], pairs: list[FramePair], mode: str
) -> None:
    # RMS fused error against ground truth over the markers both modes found: the crops'
    # corners are a full search's (to 1e-3 px, see below; within 0.05 px for a marker
    # tracked in place, tests/test_track.py), so poses agree but for the markers one mode
    # found and the other did not.
    t_roi, r_roi, n_roi = pose_errors(runs[mode], runs["full"], pairs)
    t_full, r_full, n_full = pose_errors(runs["full"], runs[mode], pairs)
    print(
        f"{mode}: {t_roi:.2f} mm {r_roi:.3f} deg ({n_roi}); full {t_full:.2f} mm {r_full:.3f} deg"
    )
    assert n_roi == n_full > 50
    assert t_roi <= 1.05 * t_full
    assert r_roi <= 1.05 * r_full


def test_entering_marker_found_within_three_frames(runs: dict[str, Run]) -> None:
    # discovery_every 2: a marker is found at most 2 pairs after the full search first finds
    # it (so in the third frame at the latest), given the discovery scan sees it too.
    delay = entering_delay(runs["roi none"], runs["full"], ENTERING)
    print(f"marker {ENTERING} found {delay} frames after the full search")
    assert delay is not None
    assert 0 <= delay <= 2


def test_roi_searches_crops_most_of_the_time(runs: dict[str, Run]) -> None:
    # Whole images only at the start (nothing predicted): the crops do the work.
    whole = runs["roi none"].whole
    assert whole["color"] <= 5
    assert whole["ir"] <= 5


def test_full_mode_is_the_full_frame_detector(pairs: list[FramePair]) -> None:
    procs = processors()
    full = procs["full"]
    assert full.search is None
    for pair in pairs[::7]:
        result = full.process(pair)
        color = full.color.detect(pair.color)
        ir = full.ir.detect(pair.ir)
        assert [d.id for d in result.color] == [d.id for d in color]
        assert [d.id for d in result.ir] == [d.id for d in ir]
        for a, b in zip((*result.color, *result.ir), (*color, *ir), strict=True):
            np.testing.assert_array_equal(a.corners_px, b.corners_px)
            assert a.best is not None and b.best is not None
            np.testing.assert_array_equal(a.best.T_cam_marker.t, b.best.T_cam_marker.t)
        fused = fuse(color, ir, pair.T_color_ir, full.fusion)
        assert [m.id for m in result.markers] == [m.id for m in fused]


def test_crop_corners_agree_with_the_full_image(pairs: list[FramePair]) -> None:
    # OpenCV's corners found in a crop (margin included) are those of the whole image to
    # 1e-3 px, so the edges refinement, poses and covariances that follow are the same.
    det = processors()["full"].color
    compared = 0
    for pair in pairs[:20:4]:
        gray = det.prepare(pair.color.image)
        corners, ids = det.find_corners(gray)
        regions = [
            Region(
                max(0, int(q[:, 0].min()) - 40),
                max(0, int(q[:, 1].min()) - 40),
                min(gray.shape[1], int(q[:, 0].max()) + 41),
                min(gray.shape[0], int(q[:, 1].max()) + 41),
            )
            for q in corners
        ]
        got, got_ids = detect_in(det, gray, merge(regions))
        assert sorted(got_ids.tolist()) == sorted(ids.tolist())
        for q, i in zip(corners, ids, strict=True):
            (k,) = np.flatnonzero(got_ids == i)
            np.testing.assert_allclose(got[k], q, atol=1e-3)
            compared += 1
    assert compared >= 5


def test_crops_sized_for_their_markers_find_the_same_corners(pairs: list[FramePair]) -> None:
    # A region knows the size of the marker it was made for, and OpenCV then skips the
    # contours too small to be it: the same markers, the same corners, exactly.
    for det, which in ((processors()["full"].color, "color"), (processors()["full"].ir, "ir")):
        compared = 0
        for pair in pairs[:40:5]:
            frame = pair.color if which == "color" else pair.ir
            gray = det.prepare(frame.image)
            corners, _ = det.find_corners(gray)
            around = [region_around(q, 6.0, frame.model.size) for q in corners]
            sized = [r for r in around if r is not None]
            assert all(r.min_side_px > 20.0 for r in sized)
            assert all(crop_perimeter_rate(r) > 0.3 for r in merge(sized))
            unsized = [Region(r.x0, r.y0, r.x1, r.y1) for r in sized]
            assert all(crop_perimeter_rate(r) == 0.0 for r in unsized)
            got, got_ids = detect_in(det, gray, merge(sized))
            want, want_ids = detect_in(det, gray, merge(unsized))
            assert got_ids.tolist() == want_ids.tolist()
            np.testing.assert_array_equal(got, want)
            compared += len(got_ids)
        assert compared >= 8, which


def test_a_merged_region_is_sized_for_its_smaller_marker() -> None:
    small, large = Region(0, 0, 100, 100, 30.0), Region(50, 50, 300, 300, 120.0)
    (merged,) = merge([small, large])
    assert merged == Region(0, 0, 300, 300) and merged.min_side_px == 30.0
    # Half the small marker's perimeter over the crop's longer side, quantised down.
    assert crop_perimeter_rate(merged) == pytest.approx(0.2)
    assert crop_perimeter_rate(Region(0, 0, 300, 300)) == 0.0


def test_discovery_scans_with_two_threshold_windows() -> None:
    from retrocam.search.discovery import scan_windows

    det = processors()["full"].color
    # OpenCV's default windows are 3, 13 and 23 px; at half scale the scan thresholds
    # with 3 and 13 px (6 and 26 px of the full image); at full scale as configured.
    assert scan_windows(det, 0.5) == {
        "adaptiveThreshWinSizeMax": 13,
        "adaptiveThreshWinSizeStep": 10,
    }
    assert scan_windows(det, 1.0) == {}
    assert scan_windows(det, 0.1) == {"adaptiveThreshWinSizeMax": 3}


def test_discovery_finds_what_three_windows_find(pairs: list[FramePair]) -> None:
    # Every marker that a scan with all three windows finds lies inside a region of the
    # two-window scan, in both streams, on every pair of the moving-marker sequence.
    from retrocam.search.discovery import discover

    procs = processors()
    for det, which in ((procs["full"].color, "color"), (procs["full"].ir, "ir")):
        total = 0
        for pair in pairs:
            frame = pair.color if which == "color" else pair.ir
            gray = det.prepare(frame.image)
            h, w = gray.shape
            small = cv2.resize(gray, (round(w / 2), round(h / 2)), interpolation=cv2.INTER_AREA)
            quads, _ = det.find_corners(np.asarray(small, dtype=np.uint8), refine=False)
            regions = discover(det, gray, 0.5)
            for q in (quads + 0.5) * 2.0 - 0.5:
                assert any(
                    r.x0 <= q[:, 0].min()
                    and q[:, 0].max() < r.x1
                    and r.y0 <= q[:, 1].min()
                    and q[:, 1].max() < r.y1
                    for r in regions
                ), (which, pair.seq)
            total += len(quads)
        assert total >= 90, which


# -- predictions ------------------------------------------------------------------------


def _pose(x: float, z: float = 1.0, yaw: float = 0.0) -> Transform:
    return facing((x, 0.0, z), yaw_deg=yaw)


def test_two_copies_of_an_id_are_each_followed() -> None:
    # Two prints of marker 7, 40 cm apart, moving towards each other at 1 m/s each, handed
    # over in either order: each copy continues its own history, and each is predicted
    # at constant velocity, as one marker alone is.
    p = Predictor()
    ms = 1_000_000
    cov = np.eye(6) * 1e-8
    for k in range(4):
        left, right = _pose(-0.2 + 0.033 * k), _pose(0.2 - 0.033 * k)
        copies = [(7, 0.15, left, cov), (7, 0.15, right, cov)]
        p.observe("cam", k * 33 * ms, copies if k % 2 else copies[::-1])
    preds = sorted(p.predict("cam", 4 * 33 * ms), key=lambda q: q.T_color_marker.t[0])
    assert [q.id for q in preds] == [7, 7]
    np.testing.assert_allclose(preds[0].T_color_marker.t, _pose(-0.2 + 0.132).t, atol=1e-9)
    np.testing.assert_allclose(preds[1].T_color_marker.t, _pose(0.2 - 0.132).t, atol=1e-9)
    # Each has shown its motion (a constant velocity): both carry a motion covariance.
    assert all(q.motion_cov is not None for q in preds)
    # The right copy covered up: the left one still continues its history (even as it
    # passes where the hidden one was last seen: histories are compared where they
    # predict their copy); the hidden one's is predicted until its newest pose is
    # lost_after_s (0.25 s) old.
    p.observe("cam", 4 * 33 * ms, [(7, 0.15, _pose(-0.2 + 0.132), cov)])
    xs = sorted(float(q.T_color_marker.t[0]) for q in p.predict("cam", 5 * 33 * ms))
    assert xs == pytest.approx([-0.2 + 0.165, 0.2 - 0.165], abs=1e-9)
    for k in range(5, 13):
        p.observe("cam", k * 33 * ms, [(7, 0.15, _pose(-0.2 + 0.033 * k), cov)])
    (last,) = p.predict("cam", 13 * 33 * ms)  # the hidden copy's newest pose is 0.33 s old
    assert last.T_color_marker.t[0] == pytest.approx(-0.2 + 0.033 * 13, abs=1e-9)
    assert last.motion_cov is not None


def test_under_ir_first_each_ir_detection_replaces_one_earlier_prediction() -> None:
    # IR's detection of a marker takes the place of the nearest earlier prediction of
    # its id, however far it lies (a marker that turned back: 8 cm), and of that one
    # only: a copy on a cube's next face, 8.5 cm away, that IR did not see keeps its
    # prediction, so colour still searches for it.
    from retrocam.detect import Detection, PoseCandidate
    from retrocam.search.guide import _unguided

    def ir_det(x: float) -> Detection:
        corners = np.array([[0.0, 0.0], [40.0, 0.0], [40.0, 40.0], [0.0, 40.0]])
        return Detection(7, "ir", corners, 0.10, (PoseCandidate(_pose(x), 0.1),))

    def pred(x: float) -> Prediction:
        return Prediction(7, 0.10, _pose(x), np.eye(6) * 1e-6, 1 / 30)

    face_a, face_b = pred(0.0), pred(0.085)
    assert _unguided([face_a, face_b], [ir_det(0.001)], Transform()) == [face_b]
    assert _unguided([face_a, face_b], [ir_det(0.084)], Transform()) == [face_a]
    assert _unguided([face_a, face_b], [ir_det(0.0), ir_det(0.085)], Transform()) == []
    assert _unguided([pred(0.08)], [ir_det(0.0)], Transform()) == []
    other = Prediction(9, 0.10, _pose(0.0), np.eye(6) * 1e-6, 1 / 30)
    assert _unguided([other], [ir_det(0.0)], Transform()) == [other]


def test_predictions_of_one_marker_at_one_place_expect_one_marker() -> None:
    # Under ir_first each of IR's detections is predicted once per pose solution; the
    # two project to the same place and are one marker. Had they counted as two, the
    # one found would leave the other "missing" and scan colour on every such pair.
    from retrocam.search.roi import Projected
    from retrocam.search.stream import _copies_expected

    quad = np.array([[100.0, 100.0], [140.0, 100.0], [140.0, 140.0], [100.0, 140.0]])
    region = Region(80, 80, 160, 160)

    def at(marker_id: int, dx: float) -> Projected:
        return Projected(marker_id, quad + np.array([dx, 0.0]), 0.5, 40.0, region)

    assert _copies_expected([at(7, 0.0), at(7, 1.5)]) == {7: 1}
    assert _copies_expected([at(7, 0.0), at(7, 90.0), at(9, 0.0)]) == {7: 2, 9: 1}


def test_a_pose_that_is_not_a_number_predicts_nothing() -> None:
    p = Predictor()
    ms = 1_000_000
    broken = Transform._trusted(np.eye(3), np.array([np.nan, 0.0, 1.0]))
    for k in range(3):
        copies = [(7, 0.15, broken, None), (7, 0.15, _pose(0.01 * k), np.eye(6) * 1e-8)]
        p.observe("cam", k * 33 * ms, copies)
    (pred,) = p.predict("cam", 99 * ms)
    assert np.isfinite(pred.T_color_marker.t).all()
    assert pred.T_color_marker.t[0] == pytest.approx(0.03, abs=1e-9)


def test_constant_velocity_is_extrapolated_exactly() -> None:
    p = Predictor()
    ms = 1_000_000
    p.observe("cam", 0, [(7, 0.15, _pose(0.0, yaw=0.0), np.eye(6) * 1e-8)])
    p.observe("cam", 33 * ms, [(7, 0.15, _pose(0.033, yaw=1.0), np.eye(6) * 1e-8)])
    (pred,) = p.predict("cam", 99 * ms)
    expected = _pose(0.099, yaw=3.0)
    np.testing.assert_allclose(pred.T_color_marker.t, expected.t, atol=1e-9)
    np.testing.assert_allclose(pred.T_color_marker.R, expected.R, atol=1e-9)
    assert math.isclose(pred.age_s, 0.066)
    # Its uncertainty grows with the step: white acceleration of 5 m/s^2 over 66 ms.
    assert math.sqrt(pred.cov[0, 0]) == pytest.approx(5.0 * 0.066**2 / 2, rel=0.01)


def test_the_motion_a_marker_showed_is_measured() -> None:
    # Constant acceleration a along x, 33 ms apart: each constant-velocity prediction
    # from the two observations before misses by a dt^2 (the velocity lags half a
    # step), so from the fourth observation on the motion covariance predicts a miss of
    # a dt^2, while the prior (5 m/s^2) keeps its own. A marker at rest is predicted to
    # its poses' noise; a turning one by its angular acceleration, the same way.
    ms, dt = 1_000_000, 0.033
    cov = np.eye(6) * 1e-12
    for a, spin in ((2.0, 0.0), (0.0, 0.0), (0.0, 30.0)):
        p = Predictor()
        for k in range(4):
            t = k * dt
            pose = _pose(a * t * t / 2.0, yaw=math.degrees(spin * t * t / 2.0))
            p.observe("cam", k * 33 * ms, [(7, 0.15, pose, cov)])
            if k < 3:
                (early,) = p.predict("cam", (k + 1) * 33 * ms)
                assert early.motion_cov is None  # fewer than two misses known
        (pred,) = p.predict("cam", 4 * 33 * ms)
        assert pred.motion_cov is not None
        assert math.sqrt(pred.cov[0, 0]) == pytest.approx(5.0 * dt**2 / 2, rel=0.01)
        lin, ang = math.sqrt(pred.motion_cov[0, 0]), math.sqrt(pred.motion_cov[3, 3])
        assert lin == pytest.approx(a * dt**2, rel=0.01, abs=1e-5)
        assert ang == pytest.approx(spin * dt**2, rel=0.01, abs=1e-5)


def test_the_motion_shown_does_not_depend_on_the_order_observations_arrive() -> None:
    # A still marker with one pose 5 mm (or 10 degrees) off at pair 11 and back at 12:
    # the prediction for 13 is as uncertain whether 11 arrives before or after 12 (two
    # workers finish out of order); measured against 9 and 10 only, 12 would look still.
    ms = 1_000_000
    cov = np.eye(6) * 1e-12
    for off in (_pose(0.005), _pose(0.0, yaw=10.0)):
        sigmas = []
        for order in ((9, 10, 11, 12), (9, 10, 12, 11)):
            p = Predictor()
            for k in order:
                p.observe("cam", k * 33 * ms, [(7, 0.15, off if k == 11 else _pose(0.0), cov)])
            (pred,) = p.predict("cam", 13 * 33 * ms)
            assert pred.motion_cov is not None
            sigmas.append(np.sqrt(np.diag(pred.motion_cov)))
        np.testing.assert_allclose(sigmas[0], sigmas[1], rtol=1e-9)
        assert sigmas[0].max() > 0.004  # the miss shows: millimetres, or a radian's tenths


def test_the_motion_shown_is_carried_across_a_gap() -> None:
    # Constant acceleration, observed at pairs 0-3 and then 6 (4 and 5 not detected):
    # the prediction for 7 extrapolates a velocity measured across the gap, and the
    # motion covariance says by how much that misses (to 1 %), not the step's a dt^2.
    ms, dt, a = 1_000_000, 0.033, 2.0
    p = Predictor()
    for k in (0, 1, 2, 3, 6):
        t = k * dt
        p.observe("cam", k * 33 * ms, [(7, 0.15, _pose(a * t * t / 2.0), np.eye(6) * 1e-14)])
    (pred,) = p.predict("cam", 7 * 33 * ms)
    assert pred.motion_cov is not None
    miss = abs(float(pred.T_color_marker.t[0]) - a * (7 * dt) ** 2 / 2.0)
    assert miss == pytest.approx(a * dt * (dt + 3 * dt) / 2.0, rel=0.01)
    assert math.sqrt(pred.motion_cov[0, 0]) == pytest.approx(miss, rel=0.01)


def test_each_stream_is_predicted_where_it_saw_the_marker() -> None:
    # The fused pose lies between the streams' own poses (here IR's 4 mm behind and 1
    # degree turned). A stream's prediction carries that offset, in the marker's frame,
    # along with the fused motion; a stream without a pose of its own gets the fused one.
    p = Predictor()
    ms = 1_000_000
    turn = Transform.from_euler_xyz((0.0, 0.0, math.radians(1.0)))
    offset = Transform(turn.R, np.array([0.0, 0.0, 0.004]))
    for k in range(2):
        fused = _pose(0.033 * k, yaw=10.0 * k)
        streams = {7: {"color": fused, "ir": fused @ offset}}
        p.observe("cam", 33 * ms * k, [(7, 0.15, fused, np.eye(6) * 1e-8)], streams)
    (pred,) = p.predict("cam", 66 * ms)
    want = _pose(0.066, yaw=20.0)
    np.testing.assert_allclose(pred.pose_in(None).t, want.t, atol=1e-9)
    np.testing.assert_allclose(pred.pose_in("color").t, want.t, atol=1e-9)
    ir = pred.pose_in("ir")
    np.testing.assert_allclose(ir.t, (want @ offset).t, atol=1e-9)
    np.testing.assert_allclose(ir.R, (want @ offset).R, atol=1e-9)
    assert np.linalg.norm(ir.t - want.t) == pytest.approx(0.004)
    q = Predictor()
    q.observe("cam", 0, [(7, 0.15, want, None)], {7: {"color": want}})
    (only,) = q.predict("cam", 33 * ms)
    assert only.pose_in("ir") is only.T_color_marker
    # A stream pose turned 22 degrees from the fused one (IPPE's other solution, which
    # fits that moment's corners and turns the wrong way after) is no offset.
    flip = Transform.from_euler_xyz((math.radians(22.0), 0.0, 0.0))
    f = Predictor()
    f.observe("cam", 0, [(7, 0.15, want, None)], {7: {"ir": want @ flip}})
    (unflipped,) = f.predict("cam", 33 * ms)
    assert unflipped.pose_in("ir") is unflipped.T_color_marker


def test_ir_guided_colour_predictions_carry_the_ir_to_colour_offset() -> None:
    # IR's pose of this pair, moved by IR's and colour's offsets from earlier pairs:
    # colour is then predicted where it saw the marker, as IR's pose times O_ir^-1 O_color.
    from retrocam.search.guide import with_color_offsets

    T_ir = _pose(0.1, yaw=5.0)
    o_ir = Transform(np.eye(3), np.array([0.0, 0.0, 0.003]))
    o_color = Transform.from_euler_xyz((0.0, math.radians(0.5), 0.0))
    earlier = Prediction(
        7, 0.15, _pose(0.09), np.eye(6) * 1e-6, 0.03, {"ir": o_ir, "color": o_color}
    )
    guided = [
        Prediction(7, 0.15, T_ir, np.eye(6) * 1e-6, 0.0),
        Prediction(9, 0.15, T_ir, np.eye(6), 0.0),
    ]
    seven, nine = with_color_offsets(guided, [earlier])
    want = T_ir @ o_ir.inverse() @ o_color
    np.testing.assert_allclose(seven.pose_in("color").t, want.t, atol=1e-12)
    np.testing.assert_allclose(seven.pose_in("color").R, want.R, atol=1e-12)
    assert seven.pose_in("ir") is T_ir  # IR's own pose is where IR saw it
    assert nine is guided[1]  # nothing known of marker 9: as it was


def test_predictions_use_the_nearest_observations_in_any_order() -> None:
    # Workers finish pairs out of order: the same observations give the same prediction
    # whatever order they arrive in, and a later one interpolates.
    ms = 1_000_000
    obs = [(k * 33 * ms, _pose(0.01 * k)) for k in range(4)]
    a, b = Predictor(), Predictor()
    for stamp, T in obs:
        a.observe("cam", stamp, [(7, 0.15, T, None)])
    for stamp, T in reversed(obs):
        b.observe("cam", stamp, [(7, 0.15, T, None)])
    (pa,) = a.predict("cam", 5 * 33 * ms)
    (pb,) = b.predict("cam", 5 * 33 * ms)
    np.testing.assert_allclose(pa.T_color_marker.t, pb.T_color_marker.t)
    np.testing.assert_allclose(pa.T_color_marker.t, [0.05, 0.0, 1.0], atol=1e-12)
    # Observations too far from the stamp (a replay started over) are not used.
    assert a.predict("cam", 10**12) == []


def test_predicted_region_holds_the_true_marker() -> None:
    # A marker moving at 2 m/s, seen at two stamps, predicted two frames on: its true
    # corners fall inside the region (3 sigma of white acceleration of 5 m/s^2).
    from retrocam.sim.sensors import preset

    cam = preset("d435").color
    ms = 1_000_000
    p = Predictor()
    p.observe("cam", 0, [(7, 0.15, _pose(0.0, 1.2), np.eye(6) * 1e-7)])
    p.observe("cam", 33 * ms, [(7, 0.15, _pose(0.066, 1.2), np.eye(6) * 1e-7)])
    (pred,) = p.predict("cam", 99 * ms)
    (region,) = predicted_regions([pred], Transform(), cam, 3.0)
    # The marker braked at 5 m/s^2 meanwhile: 1 sigma of the model, within the 3 sigma.
    true_x = 0.066 + 2.0 * 0.066 - 5.0 * 0.066**2 / 2
    corners = cam.project(_pose(true_x, 1.2) @ marker_object_points(0.15))
    assert np.all(corners[:, 0] > region.x0) and np.all(corners[:, 0] < region.x1)
    assert np.all(corners[:, 1] > region.y0) and np.all(corners[:, 1] < region.y1)


def test_regions_merge_until_none_overlap() -> None:
    regions = [Region(0, 0, 10, 10), Region(5, 5, 20, 20), Region(30, 30, 40, 40)]
    out = merge([*regions, Region(18, 18, 32, 32)])
    assert out == [Region(0, 0, 40, 40)]
    assert merge(regions) == [Region(0, 0, 20, 20), Region(30, 30, 40, 40)]


def test_marker_behind_the_camera_is_not_projected() -> None:
    from retrocam.sim.sensors import preset

    behind = Prediction(7, 0.15, _pose(0.0, -1.0), np.eye(6) * 1e-6, 0.0)
    assert predicted_regions([behind], Transform(), preset("d435").color, 3.0) == []


def test_predictor_is_thread_safe() -> None:
    # Four threads observe and predict at once, as the detection workers do: nothing
    # raises, every prediction is finite and of a marker that was observed.
    p = Predictor(lost_after_s=10.0)
    errors: list[BaseException] = []
    ms = 1_000_000

    def work(offset: int) -> None:
        try:
            for k in range(300):
                stamp = (4 * k + offset) * 33 * ms
                p.observe("cam", stamp, [(offset, 0.15, _pose(0.001 * k), None)])
                for pred in p.predict("cam", stamp + 33 * ms):
                    assert np.all(np.isfinite(pred.T_color_marker.t))
                    assert pred.id in range(4)
        except BaseException as exc:  # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors


class _Collect(Output):
    def __init__(self) -> None:
        self.results: list[PairResult] = []

    def write(self, result: PairResult) -> None:
        self.results.append(result)


def test_two_workers_keep_recall(pairs: list[FramePair], runs: dict[str, Run]) -> None:
    # The pipeline's two workers detect pairs at once and out of order, each predicting
    # from whatever pairs are done. A marker one worker discovers is unknown to the pair
    # the other is detecting meanwhile: with W workers a new marker costs up to W - 1
    # pairs more than in sequence. Here two markers (re)appear in each stream (23 enters,
    # 3 comes back from behind it): at most 2 misses more than the sequential search.
    proc = processors()["roi none"]
    out = _Collect()
    pipe = Pipeline(
        proc.color,
        proc.ir,
        [out],
        config=PipelineConfig(workers=2, queue_size=2),
        search=SearchConfig(mode="roi"),
    )
    pipe.add_camera("cam", "block")
    pipe.start()
    for pair in pairs:
        pipe.submit("cam", pair)
    pipe.close_camera("cam")
    assert pipe.join(60.0)
    pipe.shutdown(10.0)
    assert pipe.counters("cam").failed == 0
    got = Run(results=out.results)
    assert [r.pair.seq for r in got.results] == [p.seq for p in pairs]
    for stream in ("color", "ir"):
        extra = missed(got, runs["full"], stream) - missed(runs["roi none"], runs["full"], stream)
        print(f"2 workers, {stream}: {extra} misses more than in sequence")
        assert extra <= 2


def test_nothing_predicted_searches_the_whole_image(pairs: list[FramePair]) -> None:
    proc = processors()["roi none"]
    proc.process(pairs[0])
    costs = proc.last_costs
    assert costs is not None
    assert costs[0].how == "whole" and costs[1].how == "whole"
    proc.process(pairs[1])
    costs = proc.last_costs
    assert costs is not None
    assert costs[0].how == "regions" and costs[1].how == "regions"


def test_a_marker_that_jumps_is_found_in_the_same_pair(pairs: list[FramePair]) -> None:
    # Marker 7 is where it was predicted up to pair 9; pair 11 (no scheduled scan: odd)
    # shows it 0.5 m to the left. Its region is empty, so a scan runs in that pair and
    # finds it there, in both streams.
    from retrocam.frames import Frame, MarkerTruth
    from retrocam.sim.imaging import render_color, render_ir
    from retrocam.sim.sensors import preset

    proc = processors()["roi none"]
    for pair in pairs[:10]:
        proc.process(pair)
    p = preset("d435")
    moved = tuple(
        MarkerTruth(
            t.id,
            Transform(t.T_color_marker.R, t.T_color_marker.t + np.array([-0.5, 0.0, 0.0])),
            0.15,
        )
        for t in pairs[11].truth
        if t.id == 7
    )
    rng = np.random.default_rng(1)
    src = pairs[11]
    jumped = replace(
        src,
        color=replace(src.color, image=render_color(p, moved, "DICT_4X4_50", rng, 5)),
        ir=replace(src.ir, image=render_ir(p, moved, "DICT_4X4_50", rng, False, 5)),
        truth=moved,
    )
    assert isinstance(jumped.color, Frame) and jumped.seq % 2 == 1
    result = proc.process(jumped)
    assert {d.id for d in result.color} == {7} and {d.id for d in result.ir} == {7}
    costs = proc.last_costs
    assert costs is not None
    assert all(c.how == "regions" and c.discovery_ms > 0.0 for c in costs)
    (m,) = result.markers
    assert np.linalg.norm(m.T_color_marker.t - moved[0].T_color_marker.t) < 0.02


def test_discovery_is_not_swallowed_by_skipped_ir_frames() -> None:
    # Interleaved projector, lit (even) IR frames skipped: IR is still scanned, on the
    # first detected frame at least discovery_every pairs after its last scan; a pair
    # arriving just out of order is not due, a sequence started over is.
    from retrocam.search import PairSearch

    procs = processors()
    search = PairSearch(SearchConfig(mode="roi"), procs["full"].color, procs["full"].ir)
    src = moving_sequence("d435", 1)[0]

    def due(seq: int) -> bool:
        return search._due(replace(src, seq=seq), "ir")

    assert [due(s) for s in (1, 3, 5, 7)] == [True, True, True, True]
    assert [due(s) for s in (9, 8, 10, 11)] == [True, False, False, True]
    assert due(41)
    assert due(0)  # far behind: the camera reopened


def test_in_view_of_ground_truth(pairs: list[FramePair]) -> None:
    # The recall's denominator: marker 23 is outside both images at the start.
    first = pairs[0]
    (m23,) = [t for t in first.truth if t.id == ENTERING]
    assert not in_view(first, m23, "color") and not in_view(first, m23, "ir")


# -- configuration ------------------------------------------------------------------------


def test_search_is_configured_under_detection(tmp_path: Path) -> None:
    def parsed(search: dict[str, Any]) -> SearchConfig:
        data = {"cameras": {"a": {"backend": "synthetic"}}, "detection": {"search": search}}
        return parse_config(data, "test", tmp_path).detection.search

    assert parsed({}) == SearchConfig()
    assert parsed({"mode": "roi", "discovery_every": 3, "guide": "ir_first"}) == replace(
        SearchConfig(), mode="roi", discovery_every=3, guide="ir_first"
    )
    with pytest.raises(ConfigError, match=r"detection\.search\.discovery_every"):
        parsed({"discovery_every": 0})
    with pytest.raises(ConfigError, match=r"detection\.search\.mode"):
        parsed({"mode": "fast"})


def test_pool_mode_matches_sequential(pairs: list[FramePair]) -> None:
    # guide none with a pool runs colour on the pool's thread: same detections.
    seq = processors()["roi none"]
    with ThreadPoolExecutor(1) as pool:
        par = processors()["roi none"]
        par._pool = pool
        for pair in pairs[:8]:
            a, b = seq.process(pair), par.process(pair)
            assert [d.id for d in a.color] == [d.id for d in b.color]
            assert [d.id for d in a.ir] == [d.id for d in b.ir]
