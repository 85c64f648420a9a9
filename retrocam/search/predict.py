"""Where each known marker will be at a pair's stamp: poses, covariances, image corners.

``Predictor`` keeps, per camera and marker id, the last few fused poses
(``T_color_marker`` and its covariance) that detection produced, and
extrapolates them to the stamp of the pair about to be detected (an id
printed more than once has such a history per copy, ``Predictor.observe``):

- with two observations, at constant linear and angular velocity (the
  velocity from the two poses' difference);
- with one, at rest, with a velocity uncertainty of ``_SPEED_M_S`` /
  ``_SPIN_RAD_S`` (a marker just found may be moving at any speed a hand or a
  robot gives it).

Each stream is predicted where it saw the marker itself: the fused pose
moved by the offset between that stream's own pose and the fused one at the
newest observation (``Prediction.pose_in``), for a stream pose that fusion
took and that turns no more than 5 degrees from the fused one (IPPE's other
solution turns tens of degrees away, and the wrong way as the marker turns).
Guided predictions (``guide: ir_first``) are IR's pose of the pair itself; in
colour they carry the offset from IR's pose to colour's of the marker's
prediction from earlier pairs, where there is one
(``guide.with_color_offsets``: on the D435 moving-marker sequence it brought
the median distance from colour's predicted corners to its refined ones from
0.30 to 0.20 px). The fused pose lies between the two streams' poses, which
differ by their calibrations and noise; the offset, in the marker's frame,
moves with the marker. On the simulated moving-marker sequences it brought
the median distance from a stream's predicted corners to where the
refinement put them from 0.009 to 0.008 of a module (D435) and from 0.010 to
0.007 (Kinect V2); the larger misses are the motion's.

The predicted covariance is the newer pose's, plus that of the velocity
estimate times the step (the two poses taken as independent), plus white
acceleration of ``accel_m_s2`` / ``spin_accel_rad_s2`` (1 sigma) over the
step: ``(a dt^2 / 2)^2``. That prior bounds where a marker can be: it sizes the
regions searched, and must hold when a still marker starts to move.

**The motion a marker has shown.** Each observation also records how far it
lay from the constant-velocity prediction the two observations before it
gave, as the constant acceleration that would have made that miss: a
prediction over ``dt`` from a velocity measured over ``span`` misses by
``a dt (dt + span) / 2`` (translation and rotation). A prediction then
carries a second covariance, ``motion_cov``: the same propagation with the
larger of the accelerations of the two observations it starts from in place
of the prior's, carried over its own ``dt`` and ``span`` the same way, so a
velocity measured across a gap is trusted as little as it should be. An
observation that arrives out of order (two workers) has the misses of those
after it measured again. ``motion_cov`` says how well this marker's path has
been predicted lately, and is what tracking in place is gated on
(``track.py``), never what a region is sized by: a marker that then moves
unexpectedly is caught by the refinement or fails tracking's checks and is
searched for in its region, as it would have been. On the live stand-ins a
still 10 cm marker at 1.05 m was predicted to 2.8 mm and 0.64 degrees (1
sigma) by the prior at 30 fps, which put three sigmas at 0.6 of a module,
just outside tracking's gate, in every pair; its misses were tenths of a
millimetre.

**Why the detection results and not the tracker's tracks.** The tracker runs on
the delivery thread, after the pairs are put back in order; with two workers
and a queue of four its state lags the pair being detected by up to six
pairs. The fused results are known as soon as a worker finishes a pair, so
they are the freshest source there is, and they exist with or without a
tracker stage.

**Threads.** Detection workers call ``observe`` and ``predict`` concurrently and
out of order (pair n+1 may be detected before pair n is done). Every call
takes one lock; ``predict`` uses the two observations nearest the stamp
asked for, before or after it (one after is an interpolation), so a
prediction a frame or two stale is extrapolated over the gap and an
observation that arrives late still counts. Observations further than
``lost_after_s`` from the stamp are not used (a replay started over, a
marker gone); a marker without any is not predicted.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, replace
from functools import partial

import numpy as np

from ..assignment import assign
from ..corners.aot import kernel_input, predictor_kernels, read_only
from ..geometry import FloatArray, Transform
from ..small_arrays import norm
from ..stages.se3_filter import so3_log

#: Observations kept per marker: enough for two workers finishing out of order.
_HISTORY = 6
#: A marker seen once may be moving at up to about this speed (1 sigma).
_SPEED_M_S = 1.0
_SPIN_RAD_S = 2.0
#: A stream's pose turned further than this from the fused one is no offset to carry
#: (IPPE's other solution, which fitted the corners of that moment but turns the wrong
#: way as the marker moves); on the simulated sequences the offsets kept within 2.2 degrees.
_MAX_OFFSET_RAD = math.radians(5.0)
#: A pose without a covariance (fusion weights other than ``covariance``) is taken
#: as good to this (1 sigma): 5 mm, 2 degrees.
_FALLBACK_STD = (0.005, math.radians(2.0))
_FALLBACK_COV = kernel_input(
    np.diag([_FALLBACK_STD[0] ** 2] * 3 + [_FALLBACK_STD[1] ** 2] * 3), (6, 6)
)


@dataclass(frozen=True, eq=False)
class Prediction:
    """One marker's predicted pose at a stamp, in the colour optical frame.

    Attributes:
        id: marker id.
        size_m: its side length.
        T_color_marker: the predicted pose.
        cov: its 6x6 covariance (x y z rx ry rz, fixed axes of the colour frame).
        age_s: time from the newest observation used to the stamp.
        offsets: by stream, that stream's own pose relative to the fused one
            (``pose_in``).
        motion_cov: the covariance with the acceleration the marker has shown in
            place of the prior's (see the module docstring); None until two
            observations have each been compared with the prediction of the two before.
    """

    id: int
    size_m: float
    T_color_marker: Transform
    cov: FloatArray
    age_s: float
    offsets: Mapping[str, Transform] = field(default_factory=dict)
    motion_cov: FloatArray | None = None

    def pose_in(self, stream: str | None) -> Transform:
        """The predicted pose as ``stream`` will see it (colour frame): the fused pose
        moved by the offset between that stream's own pose and the fused one in the
        observation the prediction starts from, or the fused pose where that observation
        has none for the stream (it did not see the marker, fusion did not take its pose,
        or its pose turned more than 5 degrees from the fused one)."""
        offset = self.offsets.get(stream) if stream is not None else None
        return self.T_color_marker if offset is None else self.T_color_marker @ offset


@dataclass(frozen=True, eq=False)
class _Observation:
    stamp_ns: int
    T: Transform
    cov: FloatArray
    size_m: float
    offsets: Mapping[str, Transform]
    #: How far this pose lay from the constant-velocity prediction of the two
    #: observations before it in time, as accelerations (``_missed``); None with fewer.
    miss: tuple[float, float] | None = None


#: An observation's miss where it has none (``extrapolate`` reads NaN so).
_NO_MISS = (math.nan, math.nan)


class Predictor:
    """Recent fused poses per camera and marker, extrapolated on request; thread-safe."""

    def __init__(
        self, accel_m_s2: float = 5.0, spin_accel_rad_s2: float = 20.0, lost_after_s: float = 0.25
    ) -> None:
        self.lost_after_ns = round(lost_after_s * 1e9)
        #: The prior speeds and accelerations, as ``extrapolate`` takes them (read-only:
        #: a predictor's accelerations are fixed when it is made).
        self._prior = kernel_input([_SPEED_M_S, _SPIN_RAD_S, accel_m_s2, spin_accel_rad_s2], (4,))
        self._lock = threading.Lock()
        #: By camera and marker id, a history per copy of the marker (one but for an id
        #: printed more than once).
        self._seen: dict[str, dict[int, list[deque[_Observation]]]] = {}

    def observe(
        self,
        camera: str,
        stamp_ns: int,
        markers: Iterable[tuple[int, float, Transform, FloatArray | None]],
        streams: Mapping[int, Mapping[str, Transform]] | None = None,
    ) -> None:
        """Poses detected in a pair: ``(id, size_m, T_color_marker, cov or None)`` each,
        and by id each stream's own pose of it (colour frame), when known.

        An id seen more than once in a pair (two prints of one marker) has a history
        per copy: each copy continues the history nearest it (``_copies``), and a
        copy no history is left for starts one. Its streams' poses are not used (by
        id, they cannot say which copy they are of).
        """
        streams = streams or {}
        by_id: dict[int, list[tuple[float, Transform, FloatArray | None]]] = {}
        for marker_id, size, T, cov in markers:
            if np.isfinite(T.t).all():  # a pose that is not a number predicts nothing
                by_id.setdefault(marker_id, []).append((size, T, cov))
        with self._lock:
            seen = self._seen.setdefault(camera, {})
            for marker_id, copies in by_id.items():
                histories = seen.setdefault(marker_id, [])
                own = streams.get(marker_id, {}) if len(copies) == 1 else {}
                poses = [T for _, T, _ in copies]
                where = partial(self._where, histories, stamp_ns)
                for k, (size, T, cov) in zip(_copies(histories, poses, where), copies, strict=True):
                    if k == len(histories):
                        histories.append(deque(maxlen=_HISTORY))
                    self._add(histories[k], stamp_ns, size, T, cov, own)
            # Forget what is far older than this pair (markers gone for good).
            far = 4 * self.lost_after_ns
            for marker_id, histories in list(seen.items()):
                live = [h for h in histories if any(abs(o.stamp_ns - stamp_ns) <= far for o in h)]
                if not live:
                    del seen[marker_id]
                elif len(live) < len(histories):
                    seen[marker_id] = live

    @property
    def accel_m_s2(self) -> float:
        """The unforeseen linear acceleration of the prior (1 sigma, m/s^2)."""
        return float(self._prior[2])

    @property
    def spin_accel_rad_s2(self) -> float:
        """... and the angular one (rad/s^2)."""
        return float(self._prior[3])

    def _where(self, histories: list[deque[_Observation]], stamp_ns: int, k: int) -> FloatArray:
        """Where history ``k`` puts its marker at ``stamp_ns``: predicted from its two
        observations nearest it, or at its newest if none is within ``lost_after_s``."""
        h = histories[k]
        obs = sorted(
            (o for o in h if 0 < abs(o.stamp_ns - stamp_ns) <= self.lost_after_ns),
            key=lambda o: abs(o.stamp_ns - stamp_ns),
        )[:2]
        if not obs:
            return max(h, key=lambda o: o.stamp_ns).T.t
        ref = obs[0]
        if len(obs) < 2 or obs[1].stamp_ns == ref.stamp_ns:
            return ref.T.t
        # ``_extrapolate``'s position, without the rotation and covariances it also works out.
        span = (ref.stamp_ns - obs[1].stamp_ns) / 1e9
        return ref.T.t + (ref.T.t - obs[1].T.t) * ((stamp_ns - ref.stamp_ns) / 1e9 / span)

    @staticmethod
    def _add(
        history: deque[_Observation],
        stamp_ns: int,
        size: float,
        T: Transform,
        cov: FloatArray | None,
        streams: Mapping[str, Transform],
    ) -> None:
        if any(o.stamp_ns == stamp_ns for o in history):
            return
        # Read-only, C-ordered float64: as the predictor's kernels read it.
        c = _FALLBACK_COV if cov is None else kernel_input(cov, (6, 6))
        offsets = {}
        for name, T_stream in streams.items():
            offset = T.inverse() @ T_stream
            if norm(so3_log(offset.R)) <= _MAX_OFFSET_RAD:
                offsets[name] = offset
        obs = _Observation(int(stamp_ns), T, c, size, offsets)
        history.append(replace(obs, miss=_missed(history, obs)))
        if any(o.stamp_ns > stamp_ns for o in history):
            # Out of order (two workers): the later ones' misses were measured without
            # this one, against observations that are no longer the two before them.
            for k, o in enumerate(history):
                if o.stamp_ns > stamp_ns:
                    history[k] = replace(o, miss=_missed(history, o))

    def forget(self, camera: str) -> None:
        """Drop everything known of ``camera`` (it reconnected, a replay started over)."""
        with self._lock:
            self._seen.pop(camera, None)

    def predict(self, camera: str, stamp_ns: int) -> list[Prediction]:
        """Every marker of ``camera`` seen within ``lost_after_s`` of ``stamp_ns``, predicted to it."""
        with self._lock:
            seen = self._seen.get(camera, {})
            nearest = [
                (
                    marker_id,
                    sorted(
                        (o for o in h if 0 < abs(o.stamp_ns - stamp_ns) <= self.lost_after_ns),
                        key=lambda o: abs(o.stamp_ns - stamp_ns),
                    )[:2],
                )
                for marker_id, histories in seen.items()
                for h in histories
            ]
        return [self._extrapolate(marker_id, obs, stamp_ns) for marker_id, obs in nearest if obs]

    def _extrapolate(self, marker_id: int, obs: list[_Observation], stamp_ns: int) -> Prediction:
        """``obs``' nearest (``obs[0]``) carried to ``stamp_ns``: at the velocity it showed
        since ``obs[1]`` when there is one (see the module docstring), its covariance
        grown by the prior (predictor_kernels.extrapolate)."""
        ref = obs[0]  # nearest in time
        dt = (stamp_ns - ref.stamp_ns) / 1e9
        two = len(obs) == 2 and obs[1].stamp_ns != ref.stamp_ns
        other = obs[1] if two else ref
        span = (ref.stamp_ns - other.stamp_ns) / 1e9 if two else 1.0
        miss = read_only(np.array([*(ref.miss or _NO_MISS), *(other.miss or _NO_MISS)]), float)
        R, t, cov, motion_cov = np.empty((3, 3)), np.empty(3), np.empty((6, 6)), np.empty((6, 6))
        extrapolate, _ = predictor_kernels()
        moved = extrapolate(
            ref.T.R,
            ref.T.t,
            ref.cov,
            other.T.R,
            other.T.t,
            other.cov,
            two,
            dt,
            span,
            miss,
            self._prior,
            R,
            t,
            cov,
            motion_cov,
        )
        return Prediction(
            marker_id,
            ref.size_m,
            Transform._trusted(R, t),
            cov,
            abs(dt),
            ref.offsets,
            motion_cov if moved else None,
        )


def _copies(
    histories: list[deque[_Observation]], poses: list[Transform], where: Callable[[int], FloatArray]
) -> list[int]:
    """For each pose of one id in a pair, the index of the history it continues
    (``assignment.assign``: one pose per history, the least summed distance from
    each to where ``where(k)`` predicts history ``k``); ``len(histories)`` and up for
    poses left over (a copy just come into view). One pose and one history always go
    together, as an id seen once always continues its one history."""
    if len(poses) == 1 and len(histories) <= 1:
        return [0]
    at = [where(k) for k in range(len(histories))]
    matched = assign([[norm(T.t - a) for a in at] for T in poses])
    out = []
    new = len(histories)
    for k in matched:
        out.append(new if k is None else k)
        new += k is None
    return out


def _missed(history: Iterable[_Observation], obs: _Observation) -> tuple[float, float] | None:
    """How far ``obs`` lies from the constant-velocity prediction of the two observations
    before it in time, as the constant acceleration that would have made that miss:
    predicting over ``dt`` from a velocity measured over ``span`` misses by
    ``a dt (dt + span) / 2`` (m/s^2 and rad/s^2); None with fewer than two before it."""
    before = sorted((o for o in history if o.stamp_ns < obs.stamp_ns), key=lambda o: o.stamp_ns)
    if len(before) < 2:
        return None
    other, ref = before[-2], before[-1]
    span = (ref.stamp_ns - other.stamp_ns) / 1e9
    dt = (obs.stamp_ns - ref.stamp_ns) / 1e9
    out = np.empty(2)
    _, missed = predictor_kernels()
    missed(obs.T.R, obs.T.t, ref.T.R, ref.T.t, other.T.R, other.T.t, dt, span, out)
    return float(out[0]), float(out[1])
