"""The ``tracker`` stage: one filtered track per camera and marker (per copy of an id).

::

    stages:
      - tracker: {gate_probability: 0.999, lost_after_s: 0.5}

Every marker a pair's fusion produced is a *measurement* of a track, kept per
camera and marker id in the colour optical frame. An id printed more than once
has a track per copy: the copies in a pair are matched one to one to where
the tracks predict them, with the least summed distance
(``assignment.assign``), a copy left over starts a track of its own, and where
two of the pair's measurements lie within half a side of each other (one
marker handed over twice) the track with fewer updates goes (counted as lost). A track is a pose with its
linear and angular velocity, filtered on SE(3) by an error-state Kalman
filter (``se3_filter.py``) that runs two motion models as an interacting
multiple model: a *moving* one, constant velocity driven by white
acceleration, whose prediction carries a marker in motion; and a *still*
one, the pose held with a slow random walk, which averages the noise of a
marker that does not move.

Per pair, by its stamp (``pair.stamp_ns``):

- Tracks without an update for longer than ``lost_after_s`` are *lost* and
  forgotten; a marker seen again later starts a new track with a new id.
- Each track is predicted to the pair's stamp (a stamp that does not move
  forward predicts nothing; a gap is predicted over at most
  ``lost_after_s``).
- **Branch continuity.** A marker seen by one stream only, whose IPPE
  solutions are ambiguous, is measured by whichever of the two solutions is
  nearer the prediction (Mahalanobis); a pick other than fusion's is counted
  in ``branch_flips_corrected``.
- **Gate.** A measurement further from the prediction than the
  ``gate_probability`` quantile of chi-square with 6 degrees of freedom (for
  both models) is not taken: a tentative track starts over from it, a
  confirmed one counts it and publishes its prediction; after
  ``reinit_after`` such measurements in a row it starts over too (a marker
  that was moved while unseen is re-acquired).
- A track is ``tentative`` until it has taken ``tentative_updates``
  measurements, then ``confirmed``.

Each marker goes out with the filtered pose in ``T_color_marker`` and its
covariance in ``cov``; ``track`` holds the track's id, state, age and updates,
and the measurement itself (``T_measured``, ``cov_measured``). Only markers
seen in the pair are output: a track whose marker was not seen is carried on
but not published.

The measurement covariance is the pose's own ``cov`` when fusion provides
one. Without it (``cov`` None), a fallback from the corner noise model is used:
``sigma = hypot(reproj_px, fallback_corner_px)`` pixels on a marker of side
``L`` metres, seen ``s`` pixels wide at distance ``d``:

- position: ``sigma * L / s`` across the line of sight, ``sigma * d / s``
  along it (depth follows the apparent size);
- rotation: ``2 sigma / s`` about the marker's normal, ``2 sigma / s *
  max(1, d / L)`` about its two in-plane axes (tilt is what a square seen
  nearly head-on determines worst);

and for a marker seen by both streams the two streams' fallbacks are combined
as independent measurements.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np

from ..assignment import assign
from ..fuse import MarkerPose, StreamPose, TrackInfo, TrackState
from ..geometry import FloatArray, Transform
from ..result import PairResult
from ..schema import check, in_range, positive
from ..small_arrays import norm
from ..stats import chi2_quantile
from .se3_filter import ImmPoseFilter


@dataclass(frozen=True)
class TrackerOptions:
    """Options of the ``tracker`` stage."""

    accel_lin: float = field(
        default=3.0,
        metadata={
            **check(positive),
            "doc": "moving model: spectral density of linear acceleration, m^2/s^3",
        },
    )
    accel_ang: float = field(
        default=3.0,
        metadata={
            **check(positive),
            "doc": "moving model: spectral density of angular acceleration, rad^2/s^3",
        },
    )
    still_drift_lin: float = field(
        default=1e-8,
        metadata={
            **check(positive),
            "doc": "still model: spectral density of the position's random walk, m^2/s "
            "(smaller smooths a still marker more)",
        },
    )
    still_drift_ang: float = field(
        default=1e-7,
        metadata={
            **check(positive),
            "doc": "still model: spectral density of the rotation's random walk, rad^2/s",
        },
    )
    switch_rate_hz: float = field(
        default=0.01,
        metadata={
            **check(positive),
            "doc": "how often a marker is expected to switch between holding still and moving",
        },
    )
    gate_probability: float = field(
        default=0.999,
        metadata={
            **check(in_range(0, 1)),
            "doc": "a measurement is taken when it lies within this chi-square (6 dof) "
            "quantile of the prediction",
        },
    )
    reinit_after: int = field(
        default=2,
        metadata={
            **check(positive),
            "doc": "a confirmed track starts over after this many gated-out measurements in a row",
        },
    )
    tentative_updates: int = field(
        default=3,
        metadata={**check(positive), "doc": "measurements before a track is confirmed"},
    )
    lost_after_s: float = field(
        default=0.5,
        metadata={**check(positive), "doc": "a track without a measurement this long is lost"},
    )
    fallback_corner_px: float = field(
        default=0.3,
        metadata={
            **check(positive),
            "doc": "corner noise of the fallback measurement covariance, used while a pose "
            "has no cov of its own",
        },
    )
    initial_speed_m_s: float = field(
        default=2.0,
        metadata={**check(positive), "doc": "a new track's linear velocity uncertainty (1 sigma)"},
    )
    initial_spin_rad_s: float = field(
        default=3.0,
        metadata={**check(positive), "doc": "a new track's angular velocity uncertainty (1 sigma)"},
    )


def _isotropic_about(axis: FloatArray, along: float, across: float) -> FloatArray:
    """A 3x3 covariance of standard deviation ``along`` on ``axis``, ``across`` orthogonal to it."""
    u = axis / max(norm(axis), 1e-12)
    uu = np.outer(u, u)
    out: FloatArray = across**2 * (np.eye(3) - uu) + along**2 * uu
    return out


def fallback_cov(
    T: Transform, side_px: float, reproj_px: float, size_m: float, corner_px: float
) -> FloatArray:
    """The fallback measurement covariance of one stream's pose; see the module docstring."""
    s = max(side_px, 1.0)
    sigma = math.hypot(reproj_px, corner_px)
    d = max(norm(T.t), 1e-3)
    cov = np.zeros((6, 6))
    cov[:3, :3] = _isotropic_about(T.t, sigma * d / s, sigma * size_m / s)
    spin = 2.0 * sigma / s
    cov[3:, 3:] = _isotropic_about(T.R[:, 2], spin, spin * max(1.0, d / size_m))
    return cov


def _rotated(cov: FloatArray, R: FloatArray) -> FloatArray:
    """``cov`` moved into another frame by the rotation ``R`` (blockdiag(R, R))."""
    out = np.empty((6, 6))
    for i in (0, 3):
        for j in (0, 3):
            out[i : i + 3, j : j + 3] = R @ cov[i : i + 3, j : j + 3] @ R.T
    return out


@dataclass
class _Track:
    id: int
    filter: ImmPoseFilter
    started_ns: int
    last_update_ns: int
    updates: int = 1
    misses: int = 0
    state: TrackState = "tentative"


class _Measurement(NamedTuple):
    T: Transform
    cov: FloatArray
    flipped: bool = False  # the other IPPE solution than fusion's


class TrackerStage:
    """Filters each marker's pose over time; see the module docstring."""

    name = "tracker"

    def __init__(self, options: TrackerOptions, camera: str) -> None:
        self.options = options
        self.camera = camera
        self._gate = chi2_quantile(options.gate_probability, 6)
        #: By marker id, a track per copy of the marker (one but for an id printed twice).
        self._tracks: dict[int, list[_Track]] = {}
        self._next_id = 1
        self._counts = {
            "tracks_started": 0,
            "tracks_confirmed": 0,
            "tracks_lost": 0,
            "tracks_reinitialised": 0,
            "gated_out": 0,
            "branch_flips_corrected": 0,
            "untracked_duplicates": 0,
        }
        self.process_ns = 0  # time spent in process(), for benchmarks

    # -- measurements -------------------------------------------------------

    def _stream_fallback(self, sp: StreamPose, T: Transform, reproj_px: float) -> FloatArray:
        size = sp.detection.size_m or 0.15
        return fallback_cov(T, sp.side_px, reproj_px, size, self.options.fallback_corner_px)

    def _measured_cov(self, m: MarkerPose) -> FloatArray:
        """The marker's own covariance, else the fallback (combined over the streams used)."""
        if m.cov is not None:
            return np.asarray(m.cov, dtype=np.float64)
        streams = [s for s in (m.color, m.ir) if s is not None and s.weight > 0.0]
        covs = [
            s.cov if s.cov is not None else self._stream_fallback(s, s.T_color_marker, s.reproj_px)
            for s in streams
        ]
        if not covs:  # a pose without a stream: nothing to go by but the defaults
            return fallback_cov(m.T_color_marker, 50.0, 0.0, 0.15, self.options.fallback_corner_px)
        if len(covs) == 1:
            return np.asarray(covs[0], dtype=np.float64)
        info = sum(np.linalg.inv(c) for c in covs)
        out: FloatArray = np.linalg.inv(info)
        return out

    def _alternatives(self, m: MarkerPose, T_color_ir: Transform) -> list[_Measurement]:
        """Fusion's pose first, then, for an ambiguous single stream, its other IPPE solution."""
        first = _Measurement(m.T_color_marker, self._measured_cov(m))
        if len(m.sources) != 1:
            return [first]
        sp = m.color if m.sources[0] == "color" else m.ir
        if sp is None or not sp.ambiguous or len(sp.detection.candidates) < 2:
            return [first]
        out = [first]
        for cand in sp.detection.candidates[:2]:
            if sp.detection.stream == "ir":
                T = T_color_ir @ cand.T_cam_marker
                cov = None if cand.cov is None else _rotated(cand.cov, T_color_ir.R)
            else:
                T, cov = cand.T_cam_marker, cand.cov
            if T.almost_equal(m.T_color_marker, atol_m=1e-9, atol_rad=1e-9):
                continue  # fusion's own pick, already first
            if cov is None:
                cov = self._stream_fallback(sp, T, cand.reproj_px)
            out.append(_Measurement(T, np.asarray(cov, dtype=np.float64), flipped=True))
        return out

    # -- tracks -------------------------------------------------------------

    def _start(self, meas: _Measurement, stamp_ns: int) -> _Track:
        o = self.options
        f = ImmPoseFilter(
            meas.T.R,
            meas.T.t,
            meas.cov,
            stamp_ns,
            (o.still_drift_lin, o.still_drift_ang),
            (o.accel_lin, o.accel_ang),
            o.switch_rate_hz,
            o.initial_speed_m_s,
            o.initial_spin_rad_s,
        )
        track = _Track(self._next_id, f, stamp_ns, stamp_ns)
        self._next_id += 1
        self._counts["tracks_started"] += 1
        if o.tentative_updates <= 1:
            track.state = "confirmed"
            self._counts["tracks_confirmed"] += 1
        return track

    def _step(
        self, track: _Track | None, alternatives: list[_Measurement], stamp_ns: int
    ) -> tuple[_Track, _Measurement]:
        """Predict, choose the branch, gate and update; returns the track and the measurement."""
        o = self.options
        if track is None:
            return self._start(alternatives[0], stamp_ns), alternatives[0]
        f = track.filter
        f.predict(stamp_ns, o.lost_after_s)
        meas = alternatives[0]
        inn = f.innovation(meas.T.R, meas.T.t, meas.cov)
        d2 = _least_d2(inn.d2)
        for other in alternatives[1:]:  # the nearest wins; on a tie, the earlier one
            other_inn = f.innovation(other.T.R, other.T.t, other.cov)
            other_d2 = _least_d2(other_inn.d2)
            if other_d2 < d2:
                d2, meas, inn = other_d2, other, other_inn
        if d2 <= self._gate:
            f.update(meas.cov, inn)
            track.updates += 1
            track.misses = 0
            track.last_update_ns = max(track.last_update_ns, stamp_ns)
            if meas.flipped:
                self._counts["branch_flips_corrected"] += 1
            if track.state == "tentative" and track.updates >= o.tentative_updates:
                track.state = "confirmed"
                self._counts["tracks_confirmed"] += 1
            return track, meas
        self._counts["gated_out"] += 1
        track.misses += 1
        if track.state == "tentative" or track.misses >= o.reinit_after:
            # Start over from the solution nearest the old track: where a marker was moved,
            # the old prediction still tells its two IPPE branches apart best.
            self._counts["tracks_reinitialised"] += 1
            if meas.flipped:
                self._counts["branch_flips_corrected"] += 1
            return self._start(meas, stamp_ns), meas
        f.coast()
        return track, alternatives[0]

    def _output(
        self, m: MarkerPose, cov_measured: FloatArray, track: _Track, stamp_ns: int
    ) -> MarkerPose:
        f = track.filter
        info = TrackInfo(
            id=track.id,
            state=track.state,
            age_s=max(0.0, (stamp_ns - track.started_ns) / 1e9),
            updates=track.updates,
            T_measured=m.T_color_marker,
            cov_measured=cov_measured,
        )
        return replace(m, T_color_marker=Transform._trusted(f.R, f.t), cov=f.pose_cov, track=info)

    def process(self, result: PairResult) -> PairResult:
        """Filter every marker of the pair; see the module docstring."""
        t0 = time.perf_counter_ns()
        stamp = int(result.pair.stamp_ns)
        for marker_id, tracks in list(self._tracks.items()):
            kept = [
                t for t in tracks if (stamp - t.last_update_ns) / 1e9 <= self.options.lost_after_s
            ]
            self._counts["tracks_lost"] += len(tracks) - len(kept)
            if kept:
                self._tracks[marker_id] = kept
            else:
                del self._tracks[marker_id]
        by_id: dict[int, list[int]] = {}
        for i, m in enumerate(result.markers):
            by_id.setdefault(m.id, []).append(i)
        out = list(result.markers)
        for marker_id, indices in by_id.items():
            tracks = self._tracks.get(marker_id, [])
            chosen = _nearest_tracks(
                tracks, [out[i].T_color_marker.t for i in indices], stamp, self.options.lost_after_s
            )
            measured = {id(t) for t in chosen if t is not None}
            kept = [t for t in tracks if id(t) not in measured]
            stepped = []
            for index, existing in zip(indices, chosen, strict=True):
                m = out[index]
                alternatives = self._alternatives(m, result.pair.T_color_ir)
                track, _ = self._step(existing, alternatives, stamp)
                stepped.append((m.T_color_marker.t, track))
                out[index] = self._output(m, alternatives[0].cov, track, stamp)
            if len(stepped) > 1:
                merged = _twins(stepped, _side_m(out[indices[0]]))
                self._counts["tracks_lost"] += len(stepped) - len(merged)
                kept += merged
            else:
                kept += [track for _, track in stepped]
            self._tracks[marker_id] = kept
        self.process_ns += time.perf_counter_ns() - t0
        return replace(result, markers=tuple(out)) if out else result

    def counters(self) -> dict[str, int]:
        """Tracks started, confirmed, lost and reinitialised; gated-out measurements;
        branch flips corrected. ``untracked_duplicates`` stays 0 since every copy of an
        id has a track of its own; it is kept because the status only ever grows."""
        return dict(self._counts)


def _least_d2(d2: FloatArray) -> float:
    """The smaller of the two models' squared distances to a measurement. One below zero
    (or not a number) is the rounding of a residual covariance that is numerically
    singular, not a near measurement: it counts as infinitely far, so that such a
    measurement is gated out rather than taken."""
    usable = [v for v in d2.tolist() if v >= 0.0]
    return min(usable) if usable else math.inf


def _nearest_tracks(
    tracks: list[_Track], positions: list[FloatArray], stamp_ns: int, max_dt_s: float
) -> list[_Track | None]:
    """For each position (the copies of one id in a pair), the track it measures, None
    for a copy left over: ``assignment.assign`` of the copies to where each track
    predicts its marker at ``stamp_ns`` (its position moved on by the moving model's
    velocity, as far as that model's weight says). One copy and one track always go
    together, as a marker seen once always measures its own track (whose gate then
    decides)."""
    if len(positions) == 1 and len(tracks) <= 1:
        return [tracks[0] if tracks else None]
    at = []
    for t in tracks:
        f = t.filter
        dt = min(max(0.0, (stamp_ns - f.stamp_ns) / 1e9), max_dt_s)
        at.append(f.t + f.mu[1] * dt * f.vs[1])
    matched = assign([[norm(p - a) for a in at] for p in positions])
    return [None if k is None else tracks[k] for k in matched]


def _side_m(m: MarkerPose) -> float:
    """The marker's side in metres, from either stream's detection (0.15 when neither has it)."""
    for sp in (m.color, m.ir):
        if sp is not None and sp.detection.size_m:
            return float(sp.detection.size_m)
    return 0.15


def _twins(measured: list[tuple[FloatArray, _Track]], side_m: float) -> list[_Track]:
    """The tracks of one id a pair measured, ``(measured position, track)`` each, less
    those that measured the same copy as another: two prints of a marker cannot both
    be seen within half a side of each other, so two such measurements are one marker
    handed over twice, and of their tracks the one with fewer updates goes. Only the
    pair's measurements are compared, not the tracks' states: a track that coasted
    (its measurement gated out) may sit anywhere, and a copy not seen in the pair is
    left alone (one passing in front of another hides it). A position that is not a
    number is no one's twin."""
    keep: list[tuple[FloatArray, _Track]] = []
    for at, t in sorted(measured, key=lambda pair: -pair[1].updates):
        if all(not norm(at - k_at) < side_m / 2.0 for k_at, _ in keep):
            keep.append((at, t))
    return [t for _, t in keep]
