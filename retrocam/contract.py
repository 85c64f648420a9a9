"""The output contract: one JSON object per frame pair.

::

    {"camera": "front", "stamp_ns": 1700000000000000000,
     "host_stamp_ns": 1765950000012345678, "stamp_source": "mapped",
     "seq": 12, "emitter": null, "skew_ns": 0,
     "markers": [{"id": 7, "sources": ["rgb", "ir"],
                  "t": [x, y, z], "q": [qx, qy, qz, qw], "distance": 1.234,
                  "agreement_deg": 0.4, "cov": [36 numbers] | null, "consistent": true,
                  "rgb": {"t": [...], "q": [...], "reproj_px": 0.08, "side_px": 95.1,
                          "weight": 0.82, "ambiguous": false, "cov": [...] | null} | null,
                  "ir": {...} | null}]}

- Poses are of the marker in the colour optical frame (x right, y down,
  z forward), metres; ``q`` is ``(x, y, z, w)`` with ``w >= 0``.
- ``stamp_ns`` is the colour frame's device timestamp (the camera's own
  clock, whatever it counts from); ``host_stamp_ns`` the same instant on the
  host clock (ns since the UNIX epoch, the clock ROS header stamps use), and
  ``stamp_source`` how it was obtained: ``global_time`` / ``system_time`` (the
  SDK already gave host time), ``mapped`` (device clock mapped by the offset
  and drift estimated from arrivals, ``host_time.py``), ``recorded`` (a
  replayed recording's header stamp), ``synthetic`` (a simulated camera's
  clock), or ``arrival`` (unmapped: the colour frame's arrival time). Use
  ``host_stamp_ns`` to relate pairs to anything else on the robot (TF, other
  cameras); ``stamp_ns`` only to relate pairs of one camera. ``seq`` is the pair's
  sequence number; ``emitter`` whether the IR projector lit the IR frame
  (null when unknown); ``skew_ns`` colour minus IR timestamp.
- Markers are sorted by id. ``agreement_deg`` is the rotation between the two
  streams' poses (null unless both saw the marker). Each stream's ``weight``
  is its share of the published pose, 0..1 (1.0 for a stream seen alone).
- ``cov`` (the marker's and each stream's) is the pose's 6x6 covariance,
  row-major, order x y z rx ry rz, in the colour optical frame
  (``fuse.POSE_COVARIANCE``): m^2, m rad, rad^2; null when not estimated.
  ``consistent`` says whether the two streams agreed within their covariances
  (the fusion's chi-square gate); null unless both saw the marker with a covariance.
- ``track`` is the tracker stage's view of the marker, null without it:
  ``{"id", "state": "tentative" | "confirmed", "age_s", "updates", "measured":
  {"t", "q", "cov"}}``; ``t``, ``q`` and ``cov`` above are then the filtered
  pose, ``measured`` the pair's own.

With a camera ``mount`` the JSON outputs also write robot-frame lines: the
markers of one instant in the robot's output frame, fused across cameras
(``robot_to_dict`` at the end of this module). A robot line has ``frame`` and
no ``camera``; a pair line has ``camera``.

The contract is stable: it is only ever extended by adding fields. Numbers are
rounded (positions to 1 um, quaternions to 1e-6, pixels to 1e-3,
covariances to 4 significant digits) so
lines stay short without losing anything a detector can measure.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import orjson

from .fuse import MarkerPose, StreamPose, TrackInfo
from .geometry import FloatArray, Transform
from .result import PairResult
from .robot.result import RobotMarker, RobotResult

#: The contract's names of the streams: the code says ``color`` where the contract says ``rgb``.
SOURCE_NAMES = {"color": "rgb", "ir": "ir"}

#: Keys of one camera in a status snapshot (``<prefix>/<camera>/status`` and
#: ``cameras.<name>`` of ``<prefix>/status``). Their meanings and lifetimes are in
#: ``daemon/statistics.py``; like the pair contract, only ever extended.
STATUS_CAMERA_KEYS = (
    "camera",
    "backend",
    "state",
    "error",
    "device",
    "fps_in",
    "fps_out",
    "pairs_in",
    "timeouts",
    "unpaired",
    "dropped_frames",
    "device_errors",
    "reconnects",
    "dropped",
    "processed",
    "failed",
    "markers",
    "processing_error",
    "since_open",
    "latency_ms",
    "detect_rgb_ms",
    "detect_ir_ms",
    "stages",
    "emitter",
    "clock",
    "lost",
)
#: Keys of the whole daemon's status snapshot.
STATUS_KEYS = ("time", "uptime_s", "config", "cameras", "outputs", "output_errors", "robot")

#: Keys every output object has, in order.
PAIR_KEYS = (
    "camera",
    "stamp_ns",
    "host_stamp_ns",
    "stamp_source",
    "seq",
    "emitter",
    "skew_ns",
    "markers",
)
#: ``stamp_source`` of a pair whose host stamp was never mapped (its colour frame's arrival).
UNMAPPED_STAMP_SOURCE = "arrival"
MARKER_KEYS = (
    "id",
    "sources",
    "t",
    "q",
    "distance",
    "agreement_deg",
    "cov",
    "consistent",
    "rgb",
    "ir",
    "track",
)


# They round Python floats (``tolist``). ``+ 0.0`` turns a negative zero (a component
# of -1e-18 rounded) into 0.0: the contract never prints -0.0. Each refuses NaN and
# infinity with a ValueError, as the standard library's ``json`` did with
# ``allow_nan=False``: orjson (``dumps``) would quietly write them as ``null``.


def _finite(values: list[float]) -> list[float]:
    if not all(map(math.isfinite, values)):
        msg = f"the output contract has no number for {values}"
        raise ValueError(msg)
    return values


def _num(value: float, digits: int) -> float:
    """``value`` rounded to ``digits`` decimals, which must be a finite number."""
    out = round(float(value), digits)
    if not math.isfinite(out):
        msg = f"the output contract has no number for {value}"
        raise ValueError(msg)
    return out


def _pose(T: Transform) -> tuple[list[float], list[float]]:
    return (
        _finite([round(v, 6) + 0.0 for v in T.t.tolist()]),
        _finite([round(v, 6) + 0.0 for v in T.quat.tolist()]),
    )


#: Powers of ten that a double holds exactly (10**22 is the last).
_EXACT_POW10 = 10.0 ** np.arange(23)


def _rounded_4g(v: FloatArray) -> list[float]:
    """Each number of ``v`` to 4 significant digits: ``float(f"{x:.4g}")``, for all at once.

    A value ``x`` with ``10**e <= |x| < 10**(e + 1)`` is ``rint(x * 10**k) / 10**k``
    with ``k = 3 - e``. Both factors are exact for ``0 <= k <= 22`` (values from
    1e-19 to 1e3), and an integer divided by an exact power of ten is the double
    nearest the decimal, as parsing ``.4g``'s digits gives. The rest (zeros too),
    and the rare value within 1e-9 of a rounding tie, where the product's own
    rounding could tip it, take ``.4g`` itself. One call for all of a pair's
    covariances costs what one did alone (about 15 us; numpy's cost is per call).
    """
    if not np.isfinite(v).all():
        msg = "a covariance holds NaN or infinite values"
        raise ValueError(msg)
    with np.errstate(divide="ignore"):
        k = 3.0 - np.floor(np.log10(np.abs(v)))
    exact = (k >= 0.0) & (k <= 22.0)
    scale = _EXACT_POW10[np.where(exact, k, 0.0).astype(np.intp)]
    scaled = v * scale
    digits = np.rint(scaled)
    exact &= np.abs(np.abs(scaled - digits) - 0.5) > 1e-9
    out: list[float] = (digits / scale + 0.0).tolist()
    if not exact.all():
        for i in np.flatnonzero(~exact).tolist():
            out[i] = float(f"{v[i]:.4g}") + 0.0
            if not math.isfinite(out[i]):  # within 0.05 % of the largest double: rounds up
                msg = f"a covariance holds {v[i]}, which rounds to infinity"
                raise ValueError(msg)
    return out


class _Covariances:
    """The covariances of one output object, rounded in one go, then handed out by identity.

    Each is 36 numbers, row-major, to 4 significant digits (a covariance spans
    many decades). A covariance it was not given is rounded on its own.
    """

    def __init__(self, covs: list[FloatArray | None]) -> None:
        self._held = [c for c in covs if c is not None]
        self._rows: dict[int, list[float]] = {}
        if self._held:
            flat = _rounded_4g(
                np.concatenate([np.asarray(c, dtype=np.float64).reshape(36) for c in self._held])
            )
            for i, c in enumerate(self._held):
                self._rows[id(c)] = flat[36 * i : 36 * (i + 1)]

    def __call__(self, cov: FloatArray | None) -> list[float] | None:
        if cov is None:
            return None
        row = self._rows.get(id(cov))
        if row is None:
            return _rounded_4g(np.asarray(cov, dtype=np.float64).reshape(36))
        return list(row)  # one array can be two fields (a stream's and the marker's)


def _marker_covs(markers: list[MarkerPose]) -> _Covariances:
    covs: list[FloatArray | None] = []
    for m in markers:
        covs.append(m.cov)
        covs.extend(sp.cov for sp in (m.color, m.ir) if sp is not None)
        if m.track is not None:
            covs.append(m.track.cov_measured)
    return _Covariances(covs)


def _stream(sp: StreamPose | None, cov: _Covariances) -> dict[str, Any] | None:
    if sp is None:
        return None
    t, q = _pose(sp.T_color_marker)
    return {
        "t": t,
        "q": q,
        "reproj_px": _num(sp.reproj_px, 3),
        "side_px": _num(sp.side_px, 2),
        "weight": _num(sp.weight, 4),
        "ambiguous": sp.ambiguous,
        "cov": cov(sp.cov),
    }


def marker_to_dict(m: MarkerPose, cov: _Covariances | None = None) -> dict[str, Any]:
    """One entry of ``markers[]`` (``cov``: its covariances already rounded with others')."""
    if cov is None:
        cov = _marker_covs([m])
    t, q = _pose(m.T_color_marker)
    return {
        "id": int(m.id),
        "sources": [SOURCE_NAMES[s] for s in m.sources],
        "t": t,
        "q": q,
        "distance": _num(m.distance_m, 6),
        "agreement_deg": None if m.agreement_deg is None else _num(m.agreement_deg, 3),
        "cov": cov(m.cov),
        "consistent": m.consistent,
        "rgb": _stream(m.color, cov),
        "ir": _stream(m.ir, cov),
        "track": _track(m.track, cov),
    }


def _track(tr: TrackInfo | None, cov: _Covariances) -> dict[str, Any] | None:
    """The tracker's block: the track, and the pair's own measurement beside the filtered pose."""
    if tr is None:
        return None
    measured = None
    if tr.T_measured is not None:
        t, q = _pose(tr.T_measured)
        measured = {"t": t, "q": q, "cov": cov(tr.cov_measured)}
    return {
        "id": int(tr.id),
        "state": tr.state,
        "age_s": _num(tr.age_s, 6),
        "updates": int(tr.updates),
        "measured": measured,
    }


def pair_to_dict(
    camera: str,
    stamp_ns: int,
    seq: int,
    emitter: bool | None,
    skew_ns: int,
    markers: list[MarkerPose],
    *,
    host_stamp_ns: int,
    stamp_source: str,
) -> dict[str, Any]:
    """The output object of one frame pair (an empty ``stamp_source`` means ``"arrival"``)."""
    cov = _marker_covs(markers)
    return {
        "camera": camera,
        "stamp_ns": int(stamp_ns),
        "host_stamp_ns": int(host_stamp_ns),
        "stamp_source": stamp_source or UNMAPPED_STAMP_SOURCE,
        "seq": int(seq),
        "emitter": emitter,
        "skew_ns": int(skew_ns),
        "markers": [marker_to_dict(m, cov) for m in markers],
    }


def result_to_dict(result: PairResult) -> dict[str, Any]:
    """The output object of a pipeline result."""
    pair = result.pair
    return pair_to_dict(
        pair.camera_name,
        pair.stamp_ns,
        pair.seq,
        pair.emitter_on,
        pair.skew_ns,
        list(result.markers),
        host_stamp_ns=pair.host_stamp_ns,
        stamp_source=pair.stamp_source,
    )


def dumps(obj: dict[str, Any]) -> str:
    """One compact JSON line (no trailing newline).

    orjson writes the line a tenth as fast as the standard library's ``json``
    (14 against 290 us for a pair of two markers). Its numbers are the same
    shortest round-trip ones, spelled as orjson spells them (``0.00001`` and
    ``8.176e-9`` where ``json`` wrote ``1e-05`` and ``8.176e-09``). It would
    write NaN and infinity as ``null``, so every number of the contract is
    checked on its way into the dict (``_finite``, ``_num``, ``_rounded_4g``,
    ids and counts through ``int``). numpy's scalars are written as the numbers
    they hold, as ``json`` wrote numpy's floats. What orjson cannot write (an
    integer beyond 64 bits) is a ``ValueError``, as the other refusals are.
    """
    try:
        return orjson.dumps(obj, option=orjson.OPT_SERIALIZE_NUMPY).decode()
    except orjson.JSONEncodeError as exc:
        msg = f"the output contract cannot be written: {exc}"
        raise ValueError(msg) from None


def result_json(result: PairResult) -> str:
    """``dumps(result_to_dict(result))``, worked out once per result.

    Every output that carries the contract (stdout, jsonl, record, zenoh) is
    handed the same result object, so the first to ask serialises it and the
    others reuse the string. Outputs run on their own threads; two asking at
    once may both serialise, which costs time but gives the same string.
    """
    cached = result.__dict__.get("_contract_json")
    if cached is None:
        cached = dumps(result_to_dict(result))
        # PairResult is frozen for its fields; this memo is no field of it.
        object.__setattr__(result, "_contract_json", cached)
    return str(cached)


# -- robot-frame lines -----------------------------------------------------------------------
#
# With a camera ``mount`` the JSON outputs also write one line per robot-frame
# result (``robot/result.py``): the markers of one instant in the output frame,
# fused across the cameras that saw them::
#
#     {"frame": "base_link", "stamp_ns": 1765950000012345678,
#      "markers": [{"id": 7, "t": [x, y, z], "q": [qx, qy, qz, qw], "distance": 1.9,
#                   "size_m": 0.15, "cov": [36 numbers] | null,
#                   "consistent": true | false | null, "cameras_d2": 3.1 | null,
#                   "cameras": [{"camera": "front", "seq": 12,
#                                "stamp_ns": 1765950000012345678, "t": [...], "q": [...],
#                                "cov": [...] | null, "weight": 0.61}, ...]}]}
#
# - A robot line has ``frame`` and no ``camera``; a pair line has ``camera``.
#   That is how a reader tells them apart.
# - ``frame`` is the output frame (``robot.output_frame``, by default the
#   mounts' parent, ``base_link``). ``stamp_ns`` is on the host clock (ns since
#   the UNIX epoch): the latest contributing pair's ``host_stamp_ns``.
# - ``t``, ``q`` and ``cov`` are the marker's pose in ``frame``; ``cov`` is
#   row-major x y z rx ry rz, position along ``frame``'s axes and a small
#   rotation about its fixed axes, as ``geometry_msgs/PoseWithCovariance``
#   orders it. ``distance`` is from ``frame``'s origin.
# - ``cameras`` are each camera's own pose in ``frame`` with its share
#   ``weight`` (0..1) of the published pose. ``consistent`` false: the cameras
#   disagreed beyond their covariances (the chi-square gate), and the published
#   pose is the most certain camera's (weight 1), not an average.
# - Pair lines are unchanged: their poses stay in the colour optical frame.

#: Keys every robot-frame line has, in order.
ROBOT_KEYS = ("frame", "stamp_ns", "markers")


def robot_marker_to_dict(m: RobotMarker) -> dict[str, Any]:
    """One marker of a robot-frame line."""
    cov = _Covariances([m.cov, *(c.cov for c in m.contributions)])
    t, q = _pose(m.T_frame_marker)
    cameras = []
    for c in m.contributions:
        ct, cq = _pose(c.T_frame_marker)
        cameras.append(
            {
                "camera": c.camera,
                "seq": int(c.seq),
                "stamp_ns": int(c.stamp_ns),
                "t": ct,
                "q": cq,
                "cov": cov(c.cov),
                "weight": _num(float(c.weight), 6),
            }
        )
    return {
        "id": int(m.id),
        "t": t,
        "q": q,
        "distance": _num(m.distance_m, 6),
        "size_m": _num(float(m.size_m), 6),
        "cov": cov(m.cov),
        "consistent": m.consistent,
        "cameras_d2": None if m.cameras_d2 is None else _num(float(m.cameras_d2), 4),
        "cameras": cameras,
    }


def robot_to_dict(result: RobotResult) -> dict[str, Any]:
    """The JSON object of one robot-frame result (see the notes above ``ROBOT_KEYS``)."""
    return {
        "frame": result.frame_id,
        "stamp_ns": int(result.stamp_ns),
        "markers": [robot_marker_to_dict(m) for m in result.markers],
    }
