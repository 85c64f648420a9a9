"""Tracking in place (retrocam/search/track.py): predicted markers refined and verified
without OpenCV's search, and every way a prediction can be wrong left to that search.

The pairs are bench/search_cost.py's simulated D435 sequence; predictions are made
from its ground truth, so what each test feeds the search is known exactly. Where
a marker is left to OpenCV, its corners are compared with those of the search
without tracking to 1e-3 px: the crops differ (OpenCV's corners in a crop agree
with the whole image's to that, tests/test_search.py).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from bench.search_cost import DICT, moving_sequence, processors, scene_at
from retrocam.detect import Detection, MarkerDetector, marker_object_points
from retrocam.detector_config import MarkersConfig
from retrocam.dictionary import load_dictionary
from retrocam.frame_ids import optical_frame
from retrocam.frames import Frame, FramePair, MarkerTruth
from retrocam.geometry import Transform
from retrocam.search import Prediction
from retrocam.search.stream import StreamCost, search_stream
from retrocam.search.track import (
    MAX_SIGMA_MODULES,
    can_track,
    read_cells,
    same_place,
    verified,
)
from retrocam.sim.imaging import COLOR_OPTICS, D435_IR_OPTICS, render_color, render_ir
from retrocam.sim.scene import facing
from retrocam.sim.sensors import preset

#: A prediction as good as the tracker's for a marker at rest: 1 mm and 0.2 degrees.
TIGHT = np.diag([1e-3**2] * 3 + [np.radians(0.2) ** 2] * 3)


@pytest.fixture(scope="module")
def pairs() -> list[FramePair]:
    return moving_sequence("d435", 12, seed=5)


@pytest.fixture(scope="module")
def detectors() -> dict[str, MarkerDetector]:
    full = processors()["full"]
    return {"color": full.color, "ir": full.ir}


def _predictions(pair: FramePair, cov: np.ndarray = TIGHT) -> list[Prediction]:
    return [Prediction(t.id, t.size_m, t.T_color_marker, cov, 1 / 30) for t in pair.truth]


def _search(
    det: MarkerDetector, pair: FramePair, preds: list[Prediction], in_place: bool = True
) -> tuple[list[Detection], StreamCost]:
    ir = det.stream == "ir"
    return search_stream(
        det,
        pair.ir if ir else pair.color,
        preds,
        pair.T_color_ir.inverse() if ir else Transform.identity(),
        whole=False,
        discover=False,
        padding_sigmas=3.0,
        discovery_scale=0.5,
        max_area_fraction=0.5,
        in_place=in_place,
    )


def _by_id(dets: list[Detection]) -> dict[int, np.ndarray]:
    return {d.id: d.corners_px for d in dets}


@pytest.mark.parametrize("stream", ["color", "ir"])
def test_tracked_corners_are_those_of_the_search(
    pairs: list[FramePair], detectors: dict[str, MarkerDetector], stream: str
) -> None:
    # The same markers, and corners within 0.05 px of those that OpenCV's corners lead
    # to: only the refinement's starting point differs, and it converges on the same
    # edges (measured: 0.008 px median, 0.031 px at most, on this sequence).
    det = detectors[stream]
    tracked = compared = 0
    for pair in pairs[2::3]:
        preds = _predictions(pair)
        got, cost = _search(det, pair, preds)
        want, _ = _search(det, pair, preds, in_place=False)
        assert sorted(_by_id(got)) == sorted(_by_id(want))
        for marker_id, corners in _by_id(want).items():
            np.testing.assert_allclose(_by_id(got)[marker_id], corners, atol=0.05)
            compared += 1
        tracked += cost.tracked
    assert compared >= 6
    assert tracked == compared  # every marker of these pairs was tracked in place


def test_a_swapped_id_is_not_taken(
    pairs: list[FramePair], detectors: dict[str, MarkerDetector]
) -> None:
    # Markers 7 and 3 (both 15 cm) each predicted where the other is: the cells read at
    # each place are the other marker's, so neither is taken in place, and OpenCV's
    # search in the regions finds both under their own ids.
    det = detectors["color"]
    pair = pairs[2]
    truth = {t.id: t for t in pair.truth}
    assert truth[7].size_m == truth[3].size_m
    swapped = [
        Prediction(3, 0.15, truth[7].T_color_marker, TIGHT, 1 / 30),
        Prediction(7, 0.15, truth[3].T_color_marker, TIGHT, 1 / 30),
    ]
    got, cost = _search(det, pair, swapped)
    want, _ = _search(det, pair, _predictions(pair), in_place=False)
    assert cost.tracked == 0
    assert set(_by_id(got)) == {3, 7}
    for marker_id in (3, 7):
        np.testing.assert_allclose(_by_id(got)[marker_id], _by_id(want)[marker_id], atol=1e-3)


def test_a_prediction_a_module_off_is_left_to_the_search(
    pairs: list[FramePair], detectors: dict[str, MarkerDetector]
) -> None:
    # Marker 7 predicted 0.8 of a module to the side, with a covariance that claims it is
    # good to 1 mm: the refinement either moves its corners further than half a module
    # or locks on to a wrong boundary that its cells then refute. OpenCV finds it.
    det = detectors["color"]
    pair = pairs[2]
    (seven,) = [t for t in pair.truth if t.id == 7]
    module_m = seven.size_m / det.modules
    for dx in (0.8 * module_m, -0.8 * module_m):
        off = Transform(seven.T_color_marker.R, seven.T_color_marker.t + np.array([dx, 0.0, 0.0]))
        got, cost = _search(det, pair, [Prediction(7, seven.size_m, off, TIGHT, 1 / 30)])
        want, _ = _search(det, pair, _predictions(pair), in_place=False)
        assert cost.tracked == 0
        np.testing.assert_allclose(_by_id(got)[7], _by_id(want)[7], atol=1e-3)


def _loose(det: MarkerDetector) -> np.ndarray:
    """A covariance that puts three sigmas of a 15 cm marker at 1.2 of its modules."""
    module_m = 0.15 / det.modules
    sigma = 1.2 * module_m / 3.0
    assert 3.0 * sigma / module_m > MAX_SIGMA_MODULES
    return np.diag([sigma**2] * 3 + [np.radians(0.2) ** 2] * 3)


def test_a_loose_prediction_is_searched_for(
    pairs: list[FramePair], detectors: dict[str, MarkerDetector]
) -> None:
    # Three sigmas of 1.2 modules (past MAX_SIGMA_MODULES): not even tried in place.
    det = detectors["color"]
    pair = pairs[2]
    loose = _loose(det)
    got, cost = _search(det, pair, _predictions(pair, loose))
    assert cost.tracked == 0
    assert {7, 3} <= set(_by_id(got))


def test_a_loose_prior_with_a_tight_motion_is_tracked(
    pairs: list[FramePair], detectors: dict[str, MarkerDetector]
) -> None:
    # The prior's covariance past the gate, but the motion the marker has shown (its
    # ``motion_cov``) within it: tried in place, and taken with the search's corners.
    # Loose both ways: not tried.
    det = detectors["color"]
    pair = pairs[2]
    loose = _loose(det)
    want, _ = _search(det, pair, _predictions(pair), in_place=False)
    shown = [replace(p, motion_cov=TIGHT) for p in _predictions(pair, loose)]
    got, cost = _search(det, pair, shown)
    assert cost.tracked == len(_by_id(want)) >= 2
    for marker_id, corners in _by_id(want).items():
        np.testing.assert_allclose(_by_id(got)[marker_id], corners, atol=0.05)
    neither = [replace(p, motion_cov=loose) for p in _predictions(pair, loose)]
    _, cost = _search(det, pair, neither)
    assert cost.tracked == 0


def test_a_still_small_marker_is_tracked_from_its_fourth_pair() -> None:
    # A 6 cm marker standing still at 0.7 m, 30 fps: the prior alone (5 m/s^2, 20
    # rad/s^2) puts three sigmas of its corners at about 0.8 of a module in every pair,
    # past the gate, whatever the distance. Its misses are the pose noise, so once two
    # of its observations have been compared with their predictions (the fourth pair)
    # it is tracked in place, in both streams, with the corners the search gives.
    from retrocam.pipeline.processor import PairProcessor
    from retrocam.search import SearchConfig

    still = MarkerTruth(7, facing((0.02, 0.01, 0.7), yaw_deg=20.0), 0.06)
    pairs = [_scene_pair((still,), k) for k in range(8)]
    det = _sized({7: 0.06})
    corners: dict[bool, list[np.ndarray]] = {True: [], False: []}
    for in_place in (True, False):
        proc = PairProcessor(det["color"], det["ir"], search=SearchConfig(in_place=in_place))
        for pair in pairs:
            result = proc.process(pair)
            assert proc.last_costs is not None
            (c,) = [d.corners_px for d in result.color]
            corners[in_place].append(c)
            if in_place:
                prior_only = pair.seq < 4
                tracked = [cost.tracked for cost in proc.last_costs]
                assert tracked == ([0, 0] if prior_only else [1, 1]), (pair.seq, tracked)
    for a, b in zip(corners[True], corners[False], strict=True):
        np.testing.assert_allclose(a, b, atol=0.05)


def _hide_a_white_bit(pair: FramePair, det: MarkerDetector, marker_id: int) -> FramePair:
    """``pair`` with one white bit of ``marker_id`` painted black in the colour image."""
    (truth,) = [t for t in pair.truth if t.id == marker_id]
    corners = pair.color.model.project(truth.T_color_marker @ marker_object_points(truth.size_m))
    n = float(det.modules)
    square = np.array([[0, 0], [n, 0], [n, n], [0, n]], dtype=np.float32)
    H = cv2.getPerspectiveTransform(square, corners.astype(np.float32))
    rows, cols = np.nonzero(det.cells(marker_id))
    r, c = int(rows[0]), int(cols[0])
    cell = np.array([[[c, r], [c + 1, r], [c + 1, r + 1], [c, r + 1]]], dtype=np.float32)
    quad = cv2.perspectiveTransform(cell, H)[0]
    image = pair.color.image.copy()
    cv2.fillConvexPoly(image, np.round(quad * 16).astype(np.int32), (20, 20, 20), cv2.LINE_AA, 4)
    return replace(pair, color=replace(pair.color, image=image))


def test_a_hidden_bit_is_left_to_the_search(
    pairs: list[FramePair], detectors: dict[str, MarkerDetector]
) -> None:
    # One white bit of marker 7 covered: its cells no longer read as id 7, so it is not
    # taken in place; whatever OpenCV's search makes of it (its error correction may
    # still decode it) is what the search without tracking gives.
    det = detectors["color"]
    pair = _hide_a_white_bit(pairs[2], det, 7)
    got, cost = _search(det, pair, _predictions(pair))
    want, _ = _search(det, pair, _predictions(pair), in_place=False)
    assert cost.tracked == 1  # marker 3 only
    assert sorted(_by_id(got)) == sorted(_by_id(want))
    if 7 in _by_id(want):
        np.testing.assert_allclose(_by_id(got)[7], _by_id(want)[7], atol=1e-3)


def test_a_marker_predicted_twice_is_found_once(
    pairs: list[FramePair], detectors: dict[str, MarkerDetector]
) -> None:
    # guide ir_first predicts each of an IR detection's pose candidates: one detection per id.
    for det in detectors.values():
        pair = pairs[5]
        preds = _predictions(pair)
        got, cost = _search(det, pair, preds + preds)
        assert sorted(d.id for d in got) == sorted({d.id for d in got})
        assert cost.tracked == len(got) >= 2


def test_cells_verify_only_the_marker_they_show() -> None:
    expected = np.zeros((6, 6), dtype=bool)
    expected[2, 3] = expected[3, 1] = expected[4, 4] = True
    cells = np.where(expected, 200.0, 30.0)
    assert verified(cells, expected)
    flipped = cells.copy()
    flipped[2, 3] = 30.0
    assert not verified(flipped, expected)
    border = cells.copy()
    border[0, 2] = 200.0  # a white cell on the black border
    assert not verified(border, expected)
    assert not verified(np.where(expected, 40.0, 30.0), expected)  # 10 levels: no contrast
    assert not verified(cells, np.ones((6, 6), dtype=bool))  # nothing black to compare with
    assert not verified(cells[:5, :5], expected)  # another dictionary's size


def test_the_compiled_check_gives_numpys_verdicts() -> None:
    # The check as numpy made it (two masked means, the midpoint, the comparison) against
    # the compiled one, on random cells around both thresholds: the same verdict for all.
    def numpy_verified(cells: np.ndarray, expected: np.ndarray) -> bool:
        if expected.all() or not expected.any():
            return False
        white, black = float(cells[expected].mean()), float(cells[~expected].mean())
        if white - black < 16.0:
            return False
        return bool(np.array_equal(cells > 0.5 * (white + black), expected))

    rng = np.random.default_rng(11)
    passed = 0
    for _ in range(5000):
        expected = rng.random((6, 6)) < rng.uniform(0.0, 1.0)
        contrast = rng.uniform(0.0, 40.0)
        cells = np.where(expected, 100.0 + contrast, 100.0) + rng.normal(
            0.0, rng.uniform(0.0, 12.0), (6, 6)
        )
        assert verified(cells, expected) == numpy_verified(cells, expected)
        passed += verified(cells, expected)
    assert 500 < passed < 4500  # both verdicts, often


def test_cells_off_the_image_are_not_read() -> None:
    gray = np.full((100, 100), 128, dtype=np.uint8)
    inside = np.array([[10.0, 10.0], [70.0, 10.0], [70.0, 70.0], [10.0, 70.0]])
    cells = read_cells(gray, inside, 6)
    assert cells is not None and cells.shape == (6, 6)
    np.testing.assert_allclose(cells, 128.0)
    assert read_cells(gray, inside + np.array([40.0, 0.0]), 6) is None


def _opencv_cells(gray: np.ndarray, quad: np.ndarray, modules: int) -> np.ndarray | None:
    """The cells read as OpenCV's four calls read them (the form the compiled one replaced):
    homography, sample points, bilinear remap (to 1/32 px and whole grey levels), means."""
    n = float(modules)
    square = np.array([[0.0, 0.0], [n, 0.0], [n, n], [0.0, n]], dtype=np.float32)
    offsets = (-0.25, 0.0, 0.25)
    off = np.array([(dx, dy) for dy in offsets for dx in offsets])
    centres = np.stack(np.meshgrid(np.arange(modules) + 0.5, np.arange(modules) + 0.5), axis=-1)
    grid = (centres[:, :, None, :] + off[None, None]).reshape(-1, 1, 2).astype(np.float32)
    H = cv2.getPerspectiveTransform(square, np.asarray(quad, dtype=np.float32))
    pts = cv2.perspectiveTransform(grid, H).reshape(modules * modules, 9, 2)
    h, w = gray.shape
    if pts.min() < 0.0 or pts[..., 0].max() > w - 1 or pts[..., 1].max() > h - 1:
        return None
    values = cv2.remap(gray, pts, None, cv2.INTER_LINEAR)
    return np.asarray(cv2.reduce(values, 1, cv2.REDUCE_AVG, dtype=cv2.CV_32F)).reshape(
        modules, modules
    )


def _homography(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """The 3x3 homography taking the four points ``src`` to ``dst``, in float64 (an 8x8 solve)."""
    a, b = [], []
    for (x, y), (u, v) in zip(src, dst, strict=True):
        a.append([x, y, 1, 0, 0, 0, -u * x, -u * y])
        a.append([0, 0, 0, x, y, 1, -v * x, -v * y])
        b += [u, v]
    return np.append(np.linalg.solve(np.array(a), np.array(b)), 1.0).reshape(3, 3)


def test_cells_of_a_plane_are_read_exactly_through_any_perspective() -> None:
    # Bilinear interpolation of a plane is the plane, so on a ramp image (I = x) every
    # cell's mean is the mean x of its nine points mapped through the quad's homography:
    # known to rounding. (OpenCV's form placed points to 1/32 px and rounded each sample
    # to a whole grey level.)
    ramp = np.tile(np.arange(240, dtype=np.uint8), (200, 1))
    square = np.array([[0.0, 0.0], [6.0, 0.0], [6.0, 6.0], [0.0, 6.0]])
    offsets = (-0.25, 0.0, 0.25)
    rng = np.random.default_rng(3)
    for _ in range(200):
        quad = np.array([[40.0, 30.0], [180.0, 40.0], [170.0, 170.0], [50.0, 160.0]])
        quad += rng.uniform(-25.0, 25.0, (4, 2))
        cells = read_cells(ramp, quad, 6)
        assert cells is not None
        H = _homography(square, quad)
        for r in range(6):
            for c in range(6):
                pts = np.array(
                    [[c + 0.5 + dx, r + 0.5 + dy, 1.0] for dy in offsets for dx in offsets]
                )
                mapped = pts @ H.T
                assert abs(cells[r, c] - float(np.mean(mapped[:, 0] / mapped[:, 2]))) < 1e-9
    # A quad with no area has no homography: nothing is read.
    assert (
        read_cells(ramp, np.array([[10.0, 10.0], [50.0, 10.0], [90.0, 10.0], [30.0, 10.0]]), 6)
        is None
    )
    assert read_cells(ramp, np.full((4, 2), np.nan), 6) is None


def test_cells_read_as_opencv_read_them_to_its_rounding(
    pairs: list[FramePair], detectors: dict[str, MarkerDetector]
) -> None:
    # The compiled form against OpenCV's on the sequence's markers, where OpenCV finds
    # them, and on quads shifted by up to a module: within 0.6 grey levels (OpenCV rounds
    # each sample to a whole level, half a level at most in a flat cell; a sample on an
    # edge moves by the gradient times its 1/64 px placement, which the middle half of a
    # cell keeps away from: 0.503 the most seen over 60,000 random quads), and the same
    # verdict for every one.
    rng = np.random.default_rng(7)
    compared = verdicts = 0
    for pair in pairs:
        for stream, det in detectors.items():
            frame = pair.ir if stream == "ir" else pair.color
            gray = det.prepare(frame.image, frame.metadata.get("emitter_on"))
            corners, ids = det.find_corners(gray)
            for quad, marker_id in zip(corners, ids.tolist(), strict=True):
                module = float(np.linalg.norm(quad[1] - quad[0])) / det.modules
                for shift in (0.0, 0.3, 1.0):
                    moved = quad + rng.uniform(-shift, shift, (4, 2)) * module
                    want, got = (
                        _opencv_cells(gray, moved, det.modules),
                        read_cells(gray, moved, det.modules),
                    )
                    assert (want is None) == (got is None)
                    if want is None or got is None:
                        continue
                    assert np.abs(got - want).max() <= 0.6
                    expected = det.cells(marker_id)
                    assert verified(got, expected) == verified(want, expected)
                    compared += 1
                    verdicts += verified(got, expected)
    assert compared >= 60
    assert 0 < verdicts < compared  # both verdicts were reached


def test_cells_are_read_from_a_grey_image_only() -> None:
    quad = np.array([[10.0, 10.0], [70.0, 10.0], [70.0, 70.0], [10.0, 70.0]])
    for image in (np.zeros((100, 100), np.uint16), np.zeros((100, 100, 3), np.uint8)):
        image.setflags(write=False)
        with pytest.raises(ValueError, match="2-D uint8"):
            read_cells(image, quad, 6)
    cells = np.where(np.eye(6, dtype=bool), 200.0, 30.0)
    assert verified(cells, np.eye(6, dtype=bool))
    assert not verified(cells.reshape(36), np.eye(6, dtype=bool).reshape(36))
    assert not verified(cells[None], np.eye(6, dtype=bool)[None])


def test_a_quad_with_a_corner_not_a_number_is_no_place() -> None:
    quad = np.array([[10.0, 10.0], [70.0, 10.0], [70.0, 70.0], [10.0, 70.0]])
    assert same_place(quad, quad + 1.0)
    for k in range(8):
        odd = quad.copy().reshape(8)
        odd[k] = np.nan
        assert not same_place(odd.reshape(4, 2), quad)
        assert not same_place(quad, odd.reshape(4, 2))


def test_only_the_edges_refinement_tracks_in_place(detectors: dict[str, MarkerDetector]) -> None:
    det = detectors["color"]
    assert can_track(det)
    for cfg in (replace(det.cfg, refinement="subpix"), replace(det.cfg, inverted=True)):
        other = MarkerDetector(load_dictionary("DICT_4X4_50"), det.markers, cfg, stream="color")
        assert not can_track(other)


def test_in_place_false_searches_for_every_marker(pairs: list[FramePair]) -> None:
    # detection.search.in_place: false is the search as it was: OpenCV in every region.
    from retrocam.config import parse_config
    from retrocam.pipeline.processor import PairProcessor
    from retrocam.search import SearchConfig

    data = {
        "cameras": {"a": {"backend": "synthetic"}},
        "detection": {"search": {"in_place": False}},
    }
    cfg = parse_config(data, "test", Path.cwd())
    assert cfg.detection.search.in_place is False
    full = processors()["full"]
    tracked = {}
    for in_place in (True, False):
        proc = PairProcessor(full.color, full.ir, search=SearchConfig(in_place=in_place))
        count = 0
        for pair in pairs[:8]:
            proc.process(pair)
            assert proc.last_costs is not None
            count += sum(c.tracked for c in proc.last_costs)
        tracked[in_place] = count
    assert tracked[False] == 0
    assert tracked[True] >= 8  # two markers in both streams once they are predicted


def _scene_pair(truth: tuple[MarkerTruth, ...], k: int, psf_px: float | None = None) -> FramePair:
    """A simulated D435 pair of ``truth`` (pair ``k`` of a 30 fps sequence), with both
    streams' lens blur set to ``psf_px`` (sigma, pixels) when given."""
    p = preset("d435")
    rng = np.random.default_rng(5 + k)
    stamp = 1_700_000_000_000_000_000 + round(k * 1e9 / 30)
    co, io = COLOR_OPTICS, D435_IR_OPTICS
    if psf_px is not None:
        co, io = replace(co, psf_sigma_px=psf_px), replace(io, psf_sigma_px=psf_px)
    color_image = render_color(p, truth, DICT, rng, 5, co)
    color = Frame(color_image, stamp, stamp, k, p.color, optical_frame("cam", "color"))
    ir_image = render_ir(p, truth, DICT, rng, False, 5, io)
    ir = Frame(ir_image, stamp + p.skew_ns, stamp, k, p.ir, optical_frame("cam", "ir"))
    return FramePair(color, ir, p.T_color_ir, "cam", k, truth)


def _sized(sizes: dict[int, float]) -> dict[str, MarkerDetector]:
    d, m = load_dictionary(DICT), MarkersConfig(sizes_m=sizes)
    return {s: MarkerDetector(d, m, stream=s) for s in ("color", "ir")}


def test_a_new_marker_beside_a_tracked_one_is_found() -> None:
    # Marker 7 (20 cm, turned 45 degrees about its normal) stands still and is tracked in
    # place; a 5 cm marker appears at pair 4 beside one of its sides, inside its bounding
    # box. The discovery scan's region for it is about another id, so it is searched:
    # found from the pair its scan is due, as without tracking.
    from retrocam.pipeline.processor import PairProcessor
    from retrocam.search import SearchConfig

    big = MarkerTruth(7, facing((0.0, 0.0, 0.8)) @ Transform.from_euler_xyz((0, 0, 0.785)), 0.20)
    small = MarkerTruth(11, facing((0.105, 0.105, 0.8)), 0.05)
    pairs = [_scene_pair((big,) if k < 4 else (big, small), k) for k in range(10)]
    det = _sized({7: 0.20, 11: 0.05})
    found: dict[bool, list[set[int]]] = {}
    for in_place in (True, False):
        proc = PairProcessor(det["color"], det["ir"], search=SearchConfig(in_place=in_place))
        found[in_place] = []
        for pair in pairs:
            result = proc.process(pair)
            found[in_place].append({d.id for d in result.color} | {d.id for d in result.ir})
            assert proc.last_costs is not None
            if in_place and pair.seq >= 2:
                assert proc.last_costs[0].tracked >= 1  # marker 7, in colour
    assert found[True] == found[False]
    assert all(ids == {7, 11} for ids in found[True][5:])


def test_two_copies_of_an_id_are_two_markers() -> None:
    # Two copies of marker 7, each predicted (the Predictor keeps a history per copy;
    # guide ir_first predicts from each of IR's detections): each is tracked in place,
    # neither hides the other.
    a = MarkerTruth(7, facing((-0.15, 0.0, 0.8)), 0.12)
    b = MarkerTruth(7, facing((0.25, 0.05, 0.9)), 0.12)
    pair = _scene_pair((a, b), 0)
    det = _sized({7: 0.12})
    preds = [Prediction(t.id, t.size_m, t.T_color_marker, TIGHT, 1 / 30) for t in (a, b)]
    for stream in ("color", "ir"):
        got, cost = _search(det[stream], pair, preds)
        want, _ = _search(det[stream], pair, preds, in_place=False)
        assert cost.tracked == 2
        xs = sorted(float(d.corners_px[:, 0].mean()) for d in got)
        assert len(xs) == 2 and xs[1] - xs[0] > 50.0
        np.testing.assert_allclose(
            xs, sorted(float(d.corners_px[:, 0].mean()) for d in want), atol=0.05
        )


def test_two_copies_of_an_id_are_found_in_every_pair() -> None:
    # Two prints of marker 7, one still and one sliding at 0.3 m/s, beside marker 11,
    # through the whole search: both copies are found in every pair, as the full-frame
    # search finds them, and from the third pair each is tracked in place in both
    # streams. (Before each copy had a prediction of its own, the two were found only on
    # the pairs with a discovery scan, every second one, while marker 11 was tracked.)
    from retrocam.pipeline.processor import PairProcessor
    from retrocam.search import SearchConfig

    pairs = [
        _scene_pair(
            (
                MarkerTruth(7, facing((-0.15, 0.0, 0.8)), 0.12),
                MarkerTruth(7, facing((0.2 + 0.01 * k, 0.05, 0.9)), 0.12),
                MarkerTruth(11, facing((0.0, -0.2, 1.0)), 0.12),
            ),
            k,
        )
        for k in range(8)
    ]
    det = _sized({7: 0.12, 11: 0.12})
    roi = PairProcessor(det["color"], det["ir"], search=SearchConfig())
    full = PairProcessor(det["color"], det["ir"], search=SearchConfig(mode="full"))
    for pair in pairs:
        got, want = roi.process(pair), full.process(pair)
        assert roi.last_costs is not None
        for stream in ("color", "ir"):
            copies = [d for d in getattr(got, stream) if d.id == 7]
            xs = sorted(float(d.corners_px[:, 0].mean()) for d in copies)
            ref = sorted(
                float(d.corners_px[:, 0].mean()) for d in getattr(want, stream) if d.id == 7
            )
            assert len(xs) == 2, (pair.seq, stream)
            np.testing.assert_allclose(xs, ref, atol=0.1)
        if pair.seq >= 2:
            assert [c.tracked for c in roi.last_costs] == [3, 3], pair.seq
        assert sorted(m.id for m in got.markers) == [7, 7, 11]


@pytest.mark.parametrize(
    ("psf_px", "near"),
    [(2.0, False), (2.5, True)],
    ids=["three markers, 7 px modules", "one near marker, 21 px modules"],
)
def test_a_blurred_marker_is_taken_only_where_the_refinement_settles(
    psf_px: float, near: bool
) -> None:
    # A blurred IR image and starts up to 0.6 of a module off, in steps of a fortieth: a
    # start far enough off leaves one refinement short of the edges by tenths of a
    # pixel, so such a marker is refined again and taken only if it settles. Whatever is
    # taken is no further from the true corners than the search's own result, plus
    # 0.05 px (the refinement's noise on these renders).
    if near:
        turned = Transform.from_euler_xyz((0.3, 0.2, 0.1))
        truth = (MarkerTruth(7, facing((0.0, 0.0, 0.7)) @ turned, 0.20),)
        det = _sized({7: 0.20})["ir"]
    else:
        truth = scene_at(11 / 30)
        det = _sized({23: 0.10})["ir"]
    pair = _scene_pair(truth, 11, psf_px=psf_px)
    T_ir_color = pair.T_color_ir.inverse()
    taken = 0
    for t in pair.truth:
        obj = marker_object_points(t.size_m)
        true_px = pair.ir.model.project(T_ir_color @ t.T_color_marker @ obj)
        exact = [Prediction(t.id, t.size_m, t.T_color_marker, TIGHT, 0)]
        ref = _by_id(_search(det, pair, exact, False)[0])
        if t.id not in ref:
            continue
        ref_err = float(np.abs(ref[t.id] - true_px).max())
        for frac in np.linspace(-0.6, 0.6, 49):
            shift = t.T_color_marker.R @ np.array([frac, frac / 2, 0.0]) * t.size_m / det.modules
            T = Transform(t.T_color_marker.R, t.T_color_marker.t + shift)
            got, cost = _search(det, pair, [Prediction(t.id, t.size_m, T, TIGHT, 0)])
            if cost.tracked:
                taken += 1
                assert float(np.abs(_by_id(got)[t.id] - true_px).max()) <= ref_err + 0.05, frac
    assert taken >= 2  # the nearest starts, at least
