"""The robot frame, the cross-camera fuser and host stamps against input that makes no sense.

Each test is a way a user's file, a camera or a detection can go wrong; the
expectation is the one docs/failure-behaviour.md states: bad configuration
costs one readable line naming the key, and a running fuser keeps publishing
whatever a bad value did not touch, counting what it had to set aside.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from retrocam.fuse import MarkerPose
from retrocam.geometry import Transform
from retrocam.host_time import ClockMapper
from retrocam.robot.combine import Seen, combine, usable_covariance
from tests.test_host_time import FPS, LATENCY_MS, errors_ms, mapped, simulate
from tests.test_multi_camera import (
    COV,
    T_BASE_MARKER,
    Capture,
    _finish,
    _fuser,
    _result,
    _seen_by,
    _tree,
)

# -- covariances that cannot be used -------------------------------------------------------------

_NAN = COV.copy()
_NAN[1, 1] = np.nan
_INF = COV.copy()
_INF[2, 2] = np.inf
_BAD_COVARIANCES = {
    "nan": _NAN,
    "inf": _INF,
    "zero": np.zeros((6, 6)),
    "negative": -COV,
    "rank5": np.diag([1e-4, 1e-4, 1e-4, 1e-4, 1e-4, 0.0]),
}


@pytest.mark.parametrize("kind", sorted(_BAD_COVARIANCES))
def test_a_bad_covariance_is_recognised(kind: str) -> None:
    assert not usable_covariance(_BAD_COVARIANCES[kind])
    assert usable_covariance(COV)
    assert usable_covariance(COV * 1e-20)  # tiny but positive definite: kept


def _two_camera_run(bad: np.ndarray) -> tuple[Capture, dict]:
    """Both cameras see marker 7 for three instants; left's third pose carries ``bad``."""
    tree = _tree()
    capture = Capture()
    fuser, worker = _fuser(tree, capture)
    for seq in (1, 2, 3):
        left = _seen_by(tree, "left")
        if seq == 3:
            left = MarkerPose(7, ("color",), left.T_color_marker, cov=bad)
        fuser.submit(_result("left", seq, [left]))
        fuser.submit(_result("right", seq, [_seen_by(tree, "right")]))
        time.sleep(0.02)  # each instant is over before the next begins
    _finish(fuser, worker)
    return capture, fuser.counters()


@pytest.mark.parametrize("kind", sorted(_BAD_COVARIANCES))
def test_a_bad_covariance_does_not_poison_the_fused_pose(kind: str) -> None:
    """A NaN, infinite or singular covariance from one camera: that camera's pose is kept
    without it, the other camera's pose (with its covariance) is the published one, and
    the fuser neither fails nor holds the instant back. Before, a singular matrix made
    the fuser retry the instant in a loop (hundreds of errors) and never publish it, and
    a NaN one was published as the marker's covariance."""
    capture, counters = _two_camera_run(_BAD_COVARIANCES[kind])
    assert counters["errors"] == 0
    assert counters["bad_covariance"] == 1
    assert counters["pending"] == 0
    third = [r for _, r in capture.robot if r.stamp_ns == _result("left", 3, []).pair.host_stamp_ns]
    assert len(third) == 1 and len(third[0].markers) == 1
    m = third[0].markers[0]
    assert m.cov is not None and np.isfinite(m.cov).all()
    weights = {c.camera: c.weight for c in m.contributions}
    assert weights == {"left": 0.0, "right": 1.0}
    # The published pose is right's own, exactly where the marker is (1e-9: rounding).
    assert np.allclose(m.T_frame_marker.t, T_BASE_MARKER.t, atol=1e-9)
    assert np.allclose(m.cov, third[0].markers[0].contributions[1].cov)


def test_a_bad_covariance_of_a_single_camera_is_published_without_one() -> None:
    tree = _tree()
    capture = Capture()
    fuser, worker = _fuser(tree, capture)
    p = _seen_by(tree, "left")
    fuser.submit(_result("left", 1, [MarkerPose(7, ("color",), p.T_color_marker, cov=_NAN)]))
    _finish(fuser, worker)
    [(_, r)] = capture.robot
    assert r.markers[0].cov is None
    assert fuser.counters()["bad_covariance"] == 1


def test_an_unmounted_cameras_bad_covariance_is_removed_too() -> None:
    tree = _tree(mounted=("left",), extra=("front",))
    capture = Capture()
    fuser, worker = _fuser(tree, capture)
    fuser.submit(_result("front", 1, [MarkerPose(3, ("color",), T_BASE_MARKER, cov=_INF)]))
    _finish(fuser, worker)
    [(_, r)] = capture.robot
    assert r.markers[0].cov is None and r.markers[0].contributions[0].cov is None
    assert fuser.counters()["bad_covariance"] == 1


def test_combine_fuses_only_the_poses_with_a_covariance() -> None:
    """Mixed: a pose without a covariance gets weight 0, not an equal share."""
    far = Transform.from_euler_xyz((0.0, 0.0, 0.0), (9.0, 9.0, 9.0))
    seen = [
        Seen("a", 1, 0, T_BASE_MARKER, COV),
        Seen("b", 1, 0, T_BASE_MARKER, COV),
        Seen("c", 1, 0, far, None),
    ]
    m = combine(7, 0.15, seen, 0.999)
    assert [round(c.weight, 6) for c in m.contributions] == [0.5, 0.5, 0.0]
    assert np.allclose(m.T_frame_marker.t, T_BASE_MARKER.t, atol=1e-9)
    assert m.consistent is True and m.cov is not None


# -- host stamps of odd clocks ---------------------------------------------------------------------


@pytest.mark.parametrize("drift_ppm", [-10000.0, 10000.0])
def test_a_clock_one_percent_off_is_mapped_not_reset(drift_ppm: float) -> None:
    """A device clock 1 % off (a frame counter multiplied by the wrong period) is still a
    line. Before, the fit's slope was clamped at 5000 ppm: the stamps then slid away from
    the arrivals until a reset, 20 ms off at +1 % and 100 ms off at -1 %."""
    run = simulate(7, 30.0, drift_ppm=drift_ppm)
    latency = round(LATENCY_MS * 1e6)
    mapper = ClockMapper(latency_ns=latency)
    stamps = mapped(run, mapper)
    err = errors_ms(run, stamps)
    # From 3 s on (the drift is estimated from 2 s of frames) within a millisecond, as
    # any other clock (measured 0.1 ms); before it, a level line is off by up to
    # 1 % of the 2 s (measured 17 ms), which is what the bound of the first 3 s allows.
    assert err[int(3 * FPS) :].max() < 1.0
    assert err.max() < 25.0
    assert mapper.resets == 0
    assert mapper.drift_ppm == pytest.approx(-drift_ppm / (1 + drift_ppm * 1e-6), rel=0.01)
    assert np.all(np.diff(stamps) >= 0) and np.all(stamps <= run.arrival - latency)
