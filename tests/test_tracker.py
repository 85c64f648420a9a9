"""The ``tracker`` stage: SE(3) filtering, gating, branch continuity, track lifecycle.

Two kinds of sequences, named in each test:

- *synthesized*: ``MarkerPose`` measurements drawn around a known true pose with a
  known covariance, which the measurement also carries (``cov``), at 30 Hz;
- *rendered*: frame pairs rendered by the simulator (``retrocam.sim``, the D435
  preset) and detected and fused by ``PairProcessor``, as the daemon does.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import time
from collections.abc import Iterable, Iterator
from dataclasses import replace

import numpy as np
import pytest

from retrocam.camera_model import CameraModel
from retrocam.config import parse_config
from retrocam.detect import Detection, PoseCandidate
from retrocam.detector_config import MarkersConfig
from retrocam.frames import Frame, FramePair, MarkerTruth
from retrocam.fuse import MarkerPose, StreamPose
from retrocam.geometry import Transform, rotation_angle
from retrocam.result import PairResult
from retrocam.sim.imaging import render_color, render_ir
from retrocam.sim.scene import facing
from retrocam.sim.sensors import preset
from retrocam.stages.registry import StageConfig, build_stages
from retrocam.stages.se3_filter import so3_exp, so3_log
from retrocam.stages.tracker import TrackerOptions, TrackerStage, fallback_cov
from retrocam.stats import chi2_quantile
from tests.conftest import REPO, fusing_processor

START_NS = 1_700_000_000_000_000_000
PERIOD_NS = 33_333_333  # 30 Hz
_TINY = CameraModel.pinhole(8, 6, 5.0)
#: Measurement noise of the synthesized sequences (1 sigma), about the camera's axes:
#: 0.5 mm across, 4 mm in depth; 1.5 degrees of tilt, 0.3 degrees about the normal.
NOISE_SIGMA = np.array([0.0005, 0.0005, 0.004, math.radians(1.5), math.radians(1.5), 0.005])


def _noise_cov() -> np.ndarray:
    """``NOISE_SIGMA`` turned by a fixed rotation, so the covariance has cross terms."""
    R = so3_exp(np.array([0.3, -0.2, 0.1]))
    base = np.diag(NOISE_SIGMA**2)
    out = np.zeros((6, 6))
    out[:3, :3] = R @ base[:3, :3] @ R.T
    out[3:, 3:] = R @ base[3:, 3:] @ R.T
    return out


def _pair(stamp_ns: int, seq: int) -> FramePair:
    """A pair of blank images: what the stage reads of it is the stamp."""
    color = Frame(np.zeros((6, 8, 3), np.uint8), stamp_ns, stamp_ns, seq, _TINY)
    ir = Frame(np.zeros((6, 8), np.uint8), stamp_ns, stamp_ns, seq, _TINY)
    return FramePair(color, ir, Transform.identity(), "cam", seq)


def _measured(
    T: Transform, cov: np.ndarray, rng: np.random.Generator, marker_id: int = 7
) -> MarkerPose:
    """``T`` with noise drawn from ``cov`` (``POSE_COVARIANCE``), carrying ``cov``."""
    d = rng.multivariate_normal(np.zeros(6), cov)
    noisy = Transform._trusted(so3_exp(d[3:]) @ T.R, T.t + d[:3])
    return MarkerPose(marker_id, ("color",), noisy, cov=cov)


def _result(stamp_ns: int, seq: int, markers: Iterable[MarkerPose]) -> PairResult:
    return PairResult(_pair(stamp_ns, seq), (), (), tuple(markers))


def _error(T: Transform, truth: Transform) -> np.ndarray:
    """The 6-vector error of ``T`` in the ``POSE_COVARIANCE`` convention."""
    return np.concatenate([T.t - truth.t, so3_log(T.R @ truth.R.T)])


def _track(stage: TrackerStage, results: Iterable[PairResult]) -> Iterator[PairResult]:
    for r in results:
        yield stage.process(r)


# -- synthesized sequences ----------------------------------------------------------


def test_static_marker_spread_shrinks_threefold_without_bias() -> None:
    # Synthesized: 300 measurements of a still marker at 1.5 m, noise = their covariance.
    rng = np.random.default_rng(11)
    truth = facing((0.1, -0.05, 1.5), yaw_deg=20.0, pitch_deg=10.0)
    cov = _noise_cov()
    stage = TrackerStage(TrackerOptions(), "cam")
    raw, filtered = [], []
    for k in range(300):
        out = stage.process(_result(START_NS + k * PERIOD_NS, k, [_measured(truth, cov, rng)]))
        m = out.markers[0]
        assert m.track is not None and m.track.T_measured is not None
        if k >= 30:  # past the start, where the track has had only a few measurements
            raw.append(_error(m.track.T_measured, truth))
            filtered.append(_error(m.T_color_marker, truth))
    raw_a, filt_a = np.array(raw), np.array(filtered)
    shrink = raw_a.std(axis=0) / filt_a.std(axis=0)
    print(f"static: std shrinks by {np.round(shrink, 1)} (x y z rx ry rz)")
    assert np.all(shrink >= 3.0), shrink
    # No added bias: the filtered mean stays within a quarter sigma of the truth.
    bias = np.abs(filt_a.mean(axis=0)) / NOISE_SIGMA.max()
    print(f"static: filtered mean / raw std {np.round(filt_a.mean(axis=0) / raw_a.std(axis=0), 3)}")
    assert np.all(np.abs(filt_a.mean(axis=0)) <= 0.25 * raw_a.std(axis=0)), bias
    assert stage.counters()["gated_out"] == 0


def test_marker_at_one_metre_per_second_is_followed_without_lag() -> None:
    # Synthesized: a marker crossing the view at 1 m/s, 1.5 m away, for 3 s.
    rng = np.random.default_rng(12)
    cov = _noise_cov()
    stage = TrackerStage(TrackerOptions(), "cam")
    v = np.array([1.0, 0.0, 0.0])
    step_m = float(np.linalg.norm(v)) * PERIOD_NS / 1e9  # one frame of travel
    base = facing((-1.5, 0.0, 1.5), yaw_deg=10.0)
    lags = []
    for k in range(90):
        s = k * PERIOD_NS / 1e9
        truth = Transform._trusted(base.R, base.t + v * s)
        out = stage.process(_result(START_NS + k * PERIOD_NS, k, [_measured(truth, cov, rng)]))
        if k >= 10:
            along = float(np.dot(out.markers[0].T_color_marker.t - truth.t, v))
            lags.append(-along / step_m)  # frames behind the truth (negative: ahead)
    lag = np.array(lags)
    print(f"1 m/s: lag mean {lag.mean():+.3f} frames, worst {np.abs(lag).max():.3f} frames")
    assert np.abs(lag).max() <= 1.0
    assert abs(lag.mean()) <= 0.1  # the prediction carries it: no systematic lag at all
    assert stage.counters()["gated_out"] == 0


def test_track_lifecycle_tentative_confirmed_lost_and_new_id() -> None:
    # Synthesized: a still marker seen for 5 pairs, then unseen for 0.6 s, then again.
    rng = np.random.default_rng(13)
    truth = facing((0.0, 0.0, 1.0))
    cov = _noise_cov()
    stage = TrackerStage(TrackerOptions(tentative_updates=3, lost_after_s=0.5), "cam")
    states, ids = [], []
    for k in range(5):
        out = stage.process(_result(START_NS + k * PERIOD_NS, k, [_measured(truth, cov, rng)]))
        assert out.markers[0].track is not None
        states.append(out.markers[0].track.state)
        ids.append(out.markers[0].track.id)
    assert states == ["tentative", "tentative", "confirmed", "confirmed", "confirmed"]
    last = out.markers[0].track
    assert last is not None and last.updates == 5
    assert last.age_s == pytest.approx(4 * PERIOD_NS / 1e9)
    # Pairs without the marker: no marker goes out for its track.
    gap = START_NS + 4 * PERIOD_NS
    for k in range(5, 20):
        assert stage.process(_result(gap + (k - 4) * 40_000_000, k, [])).markers == ()
    later = gap + 600_000_000
    out = stage.process(_result(later, 20, [_measured(truth, cov, rng)]))
    track = out.markers[0].track
    assert track is not None
    assert track.id != ids[0] and track.state == "tentative" and track.updates == 1
    assert stage.counters() == {
        "tracks_started": 2,
        "tracks_confirmed": 1,
        "tracks_lost": 1,
        "tracks_reinitialised": 0,
        "gated_out": 0,
        "branch_flips_corrected": 0,
        "untracked_duplicates": 0,
    }


def test_each_copy_of_an_id_has_a_track_of_its_own() -> None:
    # Synthesized: two prints of marker 7, 30 cm apart and still, handed over in either
    # order. Each copy is filtered by a track of its own (two ids, both confirmed, each
    # nearer its own truth than its raw measurements are); with one copy covered up, the
    # other keeps its track, and the covered one's is lost after lost_after_s.
    rng = np.random.default_rng(21)
    left, right = facing((-0.15, 0.0, 1.2)), facing((0.15, 0.0, 1.2))
    cov = _noise_cov()
    stage = TrackerStage(TrackerOptions(tentative_updates=3, lost_after_s=0.5), "cam")
    errors: dict[int, list[float]] = {}
    raw: dict[int, list[float]] = {}
    for k in range(60):
        copies = [_measured(left, cov, rng), _measured(right, cov, rng)]
        out = stage.process(_result(START_NS + k * PERIOD_NS, k, copies[:: 1 - 2 * (k % 2)]))
        assert len(out.markers) == 2
        for m in out.markers:
            assert m.track is not None and m.track.T_measured is not None
            truth = left if m.T_color_marker.t[0] < 0 else right
            if k >= 30:
                errors.setdefault(m.track.id, []).append(_error(m.T_color_marker, truth)[2])
                raw.setdefault(m.track.id, []).append(_error(m.track.T_measured, truth)[2])
    assert sorted(errors) == [1, 2]  # two tracks, never swapped or started again
    for track_id, filtered in errors.items():
        assert np.std(filtered) < np.std(raw[track_id]) / 2.0
    assert out.markers[0].track is not None and out.markers[0].track.state == "confirmed"
    for k in range(60, 80):  # the right copy covered up for 0.67 s
        out = stage.process(_result(START_NS + k * PERIOD_NS, k, [_measured(left, cov, rng)]))
        (m,) = out.markers
        assert m.track is not None and m.track.id in errors and m.T_color_marker.t[0] < 0
    counts = stage.counters()
    assert counts["tracks_started"] == 2 and counts["tracks_lost"] == 1
    assert counts["untracked_duplicates"] == 0 and counts["tracks_reinitialised"] == 0


def _sized(m: MarkerPose, size_m: float) -> MarkerPose:
    """``m`` as seen by the colour stream, detected as a marker of ``size_m``."""
    corners = np.array([[0.0, 0.0], [40.0, 0.0], [40.0, 40.0], [0.0, 40.0]])
    det = Detection(m.id, "color", corners, size_m, (PoseCandidate(m.T_color_marker, 0.1),))
    sp = StreamPose(m.T_color_marker, 0.1, 40.0, 1.0, False, det, m.cov)
    return replace(m, color=sp)


def test_a_copy_passing_in_front_of_another_keeps_its_track() -> None:
    # Synthesized: a 5 cm print moving at 2 m/s (6.7 cm a pair) passes 3 cm in front of a
    # still copy, which it hides in the pair it covers it. Then the moving copy's new
    # place is 4.5 cm from the still one's track and 6.7 cm from its own track's last
    # position: matched to where each track predicts it, it keeps its own track, and the
    # hidden copy keeps its.
    rng = np.random.default_rng(23)
    cov = _noise_cov() * 0.01
    stage = TrackerStage(TrackerOptions(), "cam")
    still = facing((0.0, 0.0, 1.23))
    for k in range(30):
        x = -0.6 + 2.0 * k * PERIOD_NS / 1e9
        copies = [_sized(_measured(facing((x, 0.0, 1.2)), cov, rng), 0.05)]
        if abs(x) > 0.02:  # hidden behind the moving copy while it covers it
            copies.append(_sized(_measured(still, cov, rng), 0.05))
        out = stage.process(_result(START_NS + k * PERIOD_NS, k, copies[:: 1 - 2 * (k % 2)]))
        for m in out.markers:
            assert m.track is not None
            assert m.track.id == (1 if m.T_color_marker.t[2] < 1.215 else 2), k
    assert stage.counters()["gated_out"] == 0


def test_copies_moving_together_keep_their_tracks_and_a_twin_track_goes() -> None:
    # Synthesized: two prints 12 cm apart on a board moving at 2 m/s (6.7 cm a pair, more
    # than half their spacing): matched to where each track predicts it, each copy keeps
    # its track, nothing gated out. Then one copy is handed over twice in a pair (a
    # detection counted twice): the second track on it goes, and one id is published.
    rng = np.random.default_rng(22)
    cov = _noise_cov() * 0.01
    stage = TrackerStage(TrackerOptions(), "cam")
    for k in range(30):
        x = -0.5 + 2.0 * k * PERIOD_NS / 1e9
        copies = [_measured(facing((x + dx, 0.0, 1.2)), cov, rng) for dx in (0.0, 0.12)]
        out = stage.process(_result(START_NS + k * PERIOD_NS, k, copies[:: 1 - 2 * (k % 2)]))
        by_x = sorted(out.markers, key=lambda m: float(m.T_color_marker.t[0]))
        assert [m.track.id for m in by_x if m.track is not None] == [1, 2], k
    counts = stage.counters()
    assert counts["gated_out"] == 0 and counts["tracks_started"] == 2
    still = facing((0.0, 0.3, 1.0))
    later = START_NS + 60 * PERIOD_NS  # 1 s on: the board's two tracks are lost
    ids = set()
    for k in range(30):
        copies = [_measured(still, cov, rng) for _ in range(2 if k == 0 else 1)]
        out = stage.process(_result(later + k * PERIOD_NS, 60 + k, copies))
        if k:
            ids |= {m.track.id for m in out.markers if m.track is not None}
    assert ids == {3} and [t.id for t in stage._tracks[7]] == [3]
    assert stage.counters()["tracks_lost"] == 3  # the board's two, and the twin


def test_a_copy_that_is_not_a_number_takes_no_other_copys_track() -> None:
    # Synthesized: a broken copy (NaN pose) handed over before the real one in every
    # pair. It is nobody's twin and matches no track: the real copy keeps one track.
    rng = np.random.default_rng(24)
    cov = _noise_cov()
    truth = facing((0.1, 0.0, 1.1))
    broken = MarkerPose(7, ("color",), Transform._trusted(truth.R, np.full(3, np.nan)), cov=cov)
    stage = TrackerStage(TrackerOptions(), "cam")
    ids = set()
    with np.errstate(invalid="ignore"):
        for k in range(30):
            out = stage.process(
                _result(START_NS + k * PERIOD_NS, k, [broken, _measured(truth, cov, rng)])
            )
            real = [m for m in out.markers if np.isfinite(m.T_color_marker.t).all()]
            ids |= {m.track.id for m in real if m.track is not None}
    assert len(ids) == 1
    (track,) = [t for t in stage._tracks[7] if t.id in ids]
    assert track.updates == 30 and track.state == "confirmed"


def test_equal_and_backward_stamps_do_not_move_the_track() -> None:
    # Synthesized: the same stamp twice, then one from the past.
    rng = np.random.default_rng(14)
    truth = facing((0.0, 0.0, 1.0))
    cov = _noise_cov()
    stage = TrackerStage(TrackerOptions(), "cam")
    for k in range(5):
        stage.process(_result(START_NS + k * PERIOD_NS, k, [_measured(truth, cov, rng)]))
    now = START_NS + 4 * PERIOD_NS
    for stamp in (now, now - 3 * PERIOD_NS):
        out = stage.process(_result(stamp, 9, [_measured(truth, cov, rng)]))
        m = out.markers[0]
        assert m.track is not None and m.track.age_s >= 0.0 and m.track.id == 1
        assert np.linalg.norm(m.T_color_marker.t - truth.t) < 2 * NOISE_SIGMA[2]
        assert stage._tracks[7][0].filter.stamp_ns == now  # the state never goes back in time
    assert stage.counters()["gated_out"] == 0


def test_one_outlier_is_gated_out_and_the_prediction_published() -> None:
    # Synthesized: a confirmed still track, then one measurement 30 cm off, then normal again.
    rng = np.random.default_rng(15)
    truth = facing((0.0, 0.0, 1.0))
    cov = _noise_cov()
    stage = TrackerStage(TrackerOptions(), "cam")
    for k in range(10):
        out = stage.process(_result(START_NS + k * PERIOD_NS, k, [_measured(truth, cov, rng)]))
    first = out.markers[0].track
    assert first is not None
    off = Transform._trusted(truth.R, truth.t + np.array([0.3, 0.0, 0.0]))
    out = stage.process(
        _result(START_NS + 10 * PERIOD_NS, 10, [MarkerPose(7, ("color",), off, cov=cov)])
    )
    m = out.markers[0]
    assert m.track is not None and m.track.id == first.id
    assert m.track.T_measured is off  # the measurement is kept beside the prediction
    assert np.linalg.norm(m.T_color_marker.t - truth.t) < 0.002
    out = stage.process(_result(START_NS + 11 * PERIOD_NS, 11, [_measured(truth, cov, rng)]))
    assert out.markers[0].track is not None and out.markers[0].track.id == first.id
    assert stage.counters()["gated_out"] == 1
    assert stage.counters()["tracks_reinitialised"] == 0


def test_a_pose_without_covariance_is_measured_with_the_fallback() -> None:
    # Synthesized: one colour detection with no covariance (cov None) anywhere.
    T = facing((0.2, 0.0, 2.0), yaw_deg=30.0)
    det = Detection(
        7,
        "color",
        np.array([[0, 0], [60, 0], [60, 60], [0, 60]], float),
        0.15,
        (PoseCandidate(T, 0.2),),
    )
    sp = StreamPose(T, 0.2, det.side_px, 1.0, False, det)
    stage = TrackerStage(TrackerOptions(fallback_corner_px=0.3), "cam")
    out = stage.process(_result(START_NS, 0, [MarkerPose(7, ("color",), T, color=sp)]))
    m = out.markers[0]
    expected = fallback_cov(T, 60.0, 0.2, 0.15, 0.3)
    assert m.track is not None and m.track.cov_measured is not None
    np.testing.assert_allclose(m.track.cov_measured, expected)
    assert m.cov is not None and np.all(np.linalg.eigvalsh(m.cov) > 0)
    # The fallback: depth worse than across, and tilt worse than spin about the normal.
    sigma = math.hypot(0.2, 0.3)
    d = float(np.linalg.norm(T.t))
    u = T.t / d
    assert float(u @ expected[:3, :3] @ u) == pytest.approx((sigma * d / 60.0) ** 2)
    across = np.cross(u, [0.0, 1.0, 0.0])
    across /= np.linalg.norm(across)
    assert float(across @ expected[:3, :3] @ across) == pytest.approx((sigma * 0.15 / 60.0) ** 2)
    n = T.R[:, 2]
    assert float(n @ expected[3:, 3:] @ n) == pytest.approx((2 * sigma / 60.0) ** 2)
    assert np.all(np.linalg.eigvalsh(expected) > 0)


def test_chi2_quantile_matches_known_values() -> None:
    assert chi2_quantile(0.95, 6) == pytest.approx(12.5916, abs=1e-4)
    assert chi2_quantile(0.999, 6) == pytest.approx(22.4577, abs=1e-4)
    assert chi2_quantile(0.5, 2) == pytest.approx(2 * math.log(2), abs=1e-9)


def test_cost_per_pair_with_two_markers() -> None:
    # Synthesized: two still markers, 400 pairs; prints the stage's own time per pair.
    rng = np.random.default_rng(16)
    cov = _noise_cov()
    truths = [facing((0.1, 0.0, 1.0)), facing((-0.2, 0.1, 1.4), yaw_deg=20.0)]
    results = [
        _result(
            START_NS + k * PERIOD_NS,
            k,
            [_measured(T, cov, rng, marker_id=i) for i, T in enumerate(truths)],
        )
        for k in range(400)
    ]
    stage = TrackerStage(TrackerOptions(), "cam")
    wall, cpu = [], []
    for r in results:
        t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
        stage.process(r)
        wall.append(time.perf_counter_ns() - t0)
        cpu.append(time.thread_time_ns() - c0)
    per_pair_us = np.array(wall[20:]) / 1e3
    cpu_us = np.array(cpu[20:]) / 1e3
    # Wall time includes waiting for a core on a shared machine; the thread's CPU time not.
    print(
        f"tracker cost per pair, two markers: wall median {np.median(per_pair_us):.0f} us "
        f"(p95 {np.percentile(per_pair_us, 95):.0f} us), CPU median {np.median(cpu_us):.0f} us, "
        f"load average {os.getloadavg()[0]:.1f}"
    )
    assert np.median(per_pair_us) < 5000  # a regression guard only: the machine may be busy


# -- rendered sequences -------------------------------------------------------------


def _render(truth: tuple[MarkerTruth, ...], k: int, color_sees: bool = True) -> FramePair:
    """Pair ``k`` of the D435 preset showing ``truth`` (the colour image empty unless
    ``color_sees``)."""
    p = preset("d435")
    rng = np.random.default_rng([7, k])
    color = render_color(p, truth if color_sees else (), "DICT_4X4_50", rng, 7)
    ir = render_ir(p, truth, "DICT_4X4_50", rng, False, 7)
    stamp = START_NS + k * PERIOD_NS
    return FramePair(
        Frame(color, stamp, stamp, k, p.color),
        Frame(ir, stamp, stamp, k, p.ir),
        p.T_color_ir,
        "cam",
        k,
        truth,
    )


def test_ir_only_frames_after_both_streams_keep_the_right_branch() -> None:
    # Rendered: a 10 cm marker 2.5 m away, 3 degrees from head-on, still. Both streams
    # see it for 10 pairs; then only the IR stream, whose two IPPE solutions then fit
    # about equally well (the colour image is rendered without the marker).
    T = facing((0.05, 0.02, 2.5), pitch_deg=3.0)
    truth = (MarkerTruth(7, T, 0.10),)
    proc = fusing_processor(MarkersConfig(sizes_m={7: 0.10}))
    stage = TrackerStage(TrackerOptions(), "cam")
    raw, filtered, ambiguous = [], [], 0
    for k in range(60):
        out = stage.process(proc.process(_render(truth, k, color_sees=k < 10)))
        assert len(out.markers) == 1
        m = out.markers[0]
        if k < 10:
            assert m.sources == ("color", "ir")
            continue
        assert m.sources == ("ir",) and m.ir is not None and m.track is not None
        assert m.track.T_measured is not None
        ambiguous += m.ir.ambiguous
        raw.append(math.degrees(rotation_angle(m.track.T_measured.R, T.R)))
        filtered.append(m.T_color_marker)
    errors = np.array([math.degrees(rotation_angle(f.R, T.R)) for f in filtered])
    jumps = np.array(
        [math.degrees(rotation_angle(a.R, b.R)) for a, b in itertools.pairwise(filtered)]
    )
    raw_a = np.array(raw)
    print(
        f"IR only, 50 pairs ({ambiguous} ambiguous): per-frame error p95 {np.percentile(raw_a, 95):.1f} deg, "
        f"{np.mean(raw_a > 5):.0%} over 5 deg; tracked p95 {np.percentile(errors, 95):.1f} deg, "
        f"worst {errors.max():.1f} deg, largest jump {jumps.max():.2f} deg; {stage.counters()}"
    )
    # The scene must pose the problem: ambiguous solutions on most IR-only frames.
    assert ambiguous >= 25, "the IR-only frames are no longer ambiguous: make the scene harder"
    assert np.mean(errors <= 5.0) >= 0.95
    assert jumps.max() <= 5.0


def test_teleported_marker_is_reacquired_within_three_frames() -> None:
    # Rendered: a 15 cm marker standing still, then at pair 15 somewhere else (1.7 m,
    # turned the other way): a teleport between two frames.
    before = (MarkerTruth(7, facing((0.0, 0.0, 1.2), yaw_deg=20.0), 0.15),)
    after = (MarkerTruth(7, facing((0.35, -0.1, 1.7), yaw_deg=-25.0), 0.15),)
    proc = fusing_processor(MarkersConfig())
    stage = TrackerStage(TrackerOptions(), "cam")
    ids, reacquired_at = [], None
    for k in range(22):
        truth = before if k < 15 else after
        out = stage.process(proc.process(_render(truth, k)))
        m = out.markers[0]
        assert m.track is not None
        ids.append(m.track.id)
        T = truth[0].T_color_marker
        close = (
            np.linalg.norm(m.T_color_marker.t - T.t) < 0.01
            and math.degrees(rotation_angle(m.T_color_marker.R, T.R)) < 2.0
        )
        if k < 15:
            assert k < 2 or close  # tracking the still marker
        elif close and reacquired_at is None:
            reacquired_at = k - 15 + 1  # frames since the jump, this one included
    print(f"teleport: re-acquired on frame {reacquired_at} after the jump; {stage.counters()}")
    assert reacquired_at is not None and reacquired_at <= 3
    assert ids[-1] != ids[14]  # a new track
    assert stage.counters()["tracks_reinitialised"] == 1


# -- configuration --------------------------------------------------------------------


def test_tracker_is_built_from_the_stage_list() -> None:
    (stage,) = build_stages((StageConfig("tracker", TrackerOptions(lost_after_s=1.0)),), "cam")
    assert isinstance(stage, TrackerStage) and stage.options.lost_after_s == 1.0


def test_options_are_checked() -> None:
    from retrocam.errors import ConfigError

    cams = {"a": {"backend": "synthetic", "frames": 1}}
    with pytest.raises(ConfigError, match=r"stages\[0\].tracker.gate_probability"):
        parse_config(
            {"cameras": cams, "stages": [{"tracker": {"gate_probability": 1.5}}]}, "t", REPO
        )


def test_markers_pass_unchanged_apart_from_the_filtered_pose() -> None:
    # Synthesized: what the stage keeps of a marker besides its pose.
    rng = np.random.default_rng(17)
    m = _measured(facing((0.0, 0.0, 1.0)), _noise_cov(), rng)
    m = replace(m, agreement_deg=1.5)
    out = TrackerStage(TrackerOptions(), "cam").process(_result(START_NS, 0, [m])).markers[0]
    assert (out.id, out.sources, out.agreement_deg) == (7, ("color",), 1.5)
    assert out.track is not None and out.track.T_measured is m.T_color_marker
    assert out.T_color_marker.almost_equal(
        m.T_color_marker
    )  # a new track starts at its first measurement


def test_contract_has_a_track_block_and_null_without_the_tracker() -> None:
    # Synthesized: one measurement, through the contract with and without the stage.
    from retrocam.contract import dumps, result_to_dict

    rng = np.random.default_rng(18)
    result = _result(START_NS, 0, [_measured(facing((0.0, 0.0, 1.0)), _noise_cov(), rng)])
    assert result_to_dict(result)["markers"][0]["track"] is None
    out = TrackerStage(TrackerOptions(), "cam").process(result)
    mk = json.loads(dumps(result_to_dict(out)))["markers"][0]
    assert mk["track"]["id"] == 1 and mk["track"]["state"] == "tentative"
    assert mk["track"]["age_s"] == 0.0 and mk["track"]["updates"] == 1
    measured = mk["track"]["measured"]
    assert set(measured) == {"t", "q", "cov"} and len(measured["cov"]) == 36
    m = result.markers[0]
    assert measured["t"] == pytest.approx(list(m.T_color_marker.t), abs=1e-6)
    assert len(mk["cov"]) == 36  # the filtered pose's covariance


def test_the_default_chain_is_the_tracker_and_an_empty_list_turns_it_off() -> None:
    cams = {"a": {"backend": "synthetic", "frames": 1}}
    default = parse_config({"cameras": cams}, "t", REPO)
    assert [(s.kind, s.options) for s in default.stages] == [("tracker", TrackerOptions())]
    assert parse_config({"cameras": cams, "stages": []}, "t", REPO).stages == ()
    only_filter = parse_config({"cameras": cams, "stages": ["filter"]}, "t", REPO)
    assert [s.kind for s in only_filter.stages] == ["filter"]  # a list replaces the default


@pytest.mark.parametrize("dt", [1e-9, 0.0333333, 0.1, 0.5, 1.0])
def test_a_steps_noise_and_transitions_are_the_models(dt: float) -> None:
    """The step's process noise and transitions, built from templates, equal the two models
    written out entry by entry, to the bit (each entry has one term)."""
    from retrocam.stages.se3_filter import ImmPoseFilter

    q_still, q_moving = (1e-4, 2e-5), (0.7, 3.0)
    f = ImmPoseFilter(np.eye(3), np.zeros(3), np.eye(6) * 1e-4, 0, q_still, q_moving, 2.0, 1, 1)
    c = f._step_constants(dt)
    Q = np.zeros((2, 12, 12))
    for k in range(6):
        still, moving = (q_still[k // 3], q_moving[k // 3])
        Q[0, k, k] = still * dt  # a random walk of the pose
        Q[1, k, k] = moving * (dt**3 / 3.0)  # white acceleration
        Q[1, k, k + 6] = Q[1, k + 6, k] = moving * (dt**2 / 2.0)
        Q[1, k + 6, k + 6] = moving * dt
    F = np.zeros((2, 12, 12))
    F[0, :6, :6] = np.eye(6)  # still: the pose kept, no velocity
    F[1] = np.eye(12)
    F[1, 0:3, 6:9] = np.eye(3) * dt  # moving: t' = t + v dt
    G = F.copy()
    G[:, 3:6, :] = 0.0  # the vector part has no rotation slots
    assert np.array_equal(c.Q, Q)
    assert np.array_equal(c.F, F)
    assert np.array_equal(c.G, G)


def test_the_filter_takes_measurements_in_any_layout_and_refuses_wrong_shapes() -> None:
    from retrocam.stages.se3_filter import ImmPoseFilter

    def filt() -> ImmPoseFilter:
        f = ImmPoseFilter(
            np.eye(3), np.zeros(3), np.eye(6) * 1e-4, 0, (1e-4, 1e-4), (1, 1), 2, 1, 1
        )
        f.predict(33_000_000, 0.5)
        return f

    R = Transform.from_euler_xyz((0.01, 0.02, -0.01)).R
    t, C = np.array([0.01, -0.02, 0.005]), np.diag([1e-6] * 3 + [1e-4] * 3)
    a, b = filt(), filt()
    inn_a = a.innovation(R, t, C)
    inn_b = b.innovation(np.asfortranarray(R), t.astype(np.float32), np.asfortranarray(C))
    assert np.allclose(inn_a.d2, inn_b.d2, rtol=1e-6)  # t in float32: 1e-7 of it
    a.update(C, inn_a)
    b.update(np.asfortranarray(C), inn_b._replace(S_inv=np.asfortranarray(inn_b.S_inv)))
    assert np.allclose(a.t, b.t, atol=1e-9) and np.allclose(a.pose_cov, b.pose_cov, rtol=1e-6)
    # A view of the state taken before a step keeps what it showed.
    held = a.vs
    before = held.copy()
    a.update(C, a.innovation(R, t + 0.01, C))
    assert not np.array_equal(a.vs, before)
    assert np.array_equal(held, before)
    for bad in ((R[:2], t, C), (R, t[:2], C), (R, t, np.eye(3)), (R, t, np.eye(12))):
        with pytest.raises(ValueError, match="shape"):
            filt().innovation(*bad)


def test_a_measurement_whose_distance_rounds_below_zero_is_gated_out() -> None:
    from retrocam.stages.tracker import _least_d2

    # A numerically singular residual covariance can round d2 to any sign; a negative
    # one is no evidence that the measurement is near.
    assert _least_d2(np.array([4.0, 9.0])) == 4.0
    assert _least_d2(np.array([-1e16, 9.0])) == 9.0
    assert _least_d2(np.array([-3.0, math.nan])) == math.inf
