"""The daemon's status as ``diagnostic_msgs/DiagnosticArray``, for ``/diagnostics``.

Built from the status snapshots the daemon hands outputs that set
``takes_status`` (keys: ``contract.STATUS_CAMERA_KEYS``, meanings:
``daemon/statistics.py``), in the shape diagnostic_updater gives its users
(realsense-ros among them), so ``rqt_robot_monitor`` and diagnostic_aggregator
read it like any driver's:

- one ``DiagnosticStatus`` per camera, named ``<node name>: <camera>``, with
  the device's serial as ``hardware_id`` (realsense-ros's choice), else its
  model, else the camera's name;
- one ``<node name>: outputs`` for the outputs' queues;
- with a mounted camera, one ``<node name>: robot frame`` for the fuser
  (WARN when cameras disagreed on a marker: a mount is off);
- from the zenoh output, one ``<node name>: ros2`` (WARN when markers with
  NaN or infinite values were left out, or ids found no pose topic);
- every value a ``KeyValue`` string: state, rates, counters, latency
  percentiles, projector state.

Levels, per camera (counters compared with the previous report):

=================================================  =====  ====================================
condition                                          level  why
=================================================  =====  ====================================
``failed``, or ``reconnecting`` (device lost)      ERROR  no pairs, and a reason in ``error``
``streaming`` but no new pair since last report    ERROR  a stalled camera; diagnostic_updater's
                                                          frequency check says ERROR for no events
every pair of the period failed processing         ERROR  nothing usable is published
some pairs failed, pairs dropped (detection behind WARN   degraded, still publishing
or the device lost frames), projector unreadable
``opening``                                        WARN   not streaming yet
``ended`` (a replay's end), ``stopped``            STALE  no more data will come
``streaming`` otherwise                            OK
=================================================  =====  ====================================

The first report of a camera has nothing to compare with, so only its state
decides. ``Diagnostics.due`` spaces the messages by ``period_s``; the daemon's
``status_period_s`` is the shortest period possible.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from ..recording.messages import header, msg_class

OK, WARN, ERROR, STALE = 0, 1, 2, 3
LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR", STALE: "STALE"}

_STATE_LEVELS = {
    "failed": ERROR,
    "reconnecting": ERROR,
    "opening": WARN,
    "ended": STALE,
    "stopped": STALE,
}


def _delta(cam: Mapping[str, Any], prev: Mapping[str, Any] | None, key: str) -> int:
    if prev is None:
        return 0
    return int(cam.get(key) or 0) - int(prev.get(key) or 0)


def camera_level(cam: Mapping[str, Any], prev: Mapping[str, Any] | None) -> tuple[int, str]:
    """The level and one-line message of one camera's status (see the module docstring)."""
    state = str(cam.get("state", ""))
    error = str(cam.get("error") or "")
    if state in _STATE_LEVELS:
        level = _STATE_LEVELS[state]
        text = {"ended": "source ended", "stopped": "stopped"}.get(state, state)
        return level, f"{text}: {error}" if error and level == ERROR else text
    if state != "streaming":
        return WARN, f"unknown state {state!r}"
    if prev is not None and prev.get("state") == "streaming":
        if _delta(cam, prev, "pairs_in") <= 0:
            return ERROR, "streaming, but no frame pair since the last report"
        failed, processed = _delta(cam, prev, "failed"), _delta(cam, prev, "processed")
        if failed > 0 and processed <= 0:
            return ERROR, f"every pair failed: {cam.get('processing_error') or 'see the log'}"
    problems = []
    failed = _delta(cam, prev, "failed")
    if failed > 0:
        problems.append(f"{failed} pairs failed ({cam.get('processing_error') or 'see the log'})")
    dropped = _delta(cam, prev, "dropped")
    if dropped > 0:
        problems.append(f"{dropped} pairs dropped (detection behind)")
    lost = _delta(cam, prev, "dropped_frames")
    if lost > 0:
        problems.append(f"{lost} frames lost by the device")
    emitter = cam.get("emitter")
    if isinstance(emitter, Mapping) and emitter.get("error"):
        problems.append(f"projector state unreadable: {emitter['error']}")
    if problems:
        return WARN, "; ".join(problems)
    return OK, f"streaming at {float(cam.get('fps_out') or 0.0):.1f} pairs/s"


def _flat(prefix: str, value: Any, out: list[tuple[str, str]]) -> None:
    if isinstance(value, Mapping):
        for k, v in value.items():
            _flat(f"{prefix}.{k}" if prefix else str(k), v, out)
    elif value is None:
        out.append((prefix, ""))
    else:
        out.append((prefix, str(value)))


_VALUE_KEYS = (
    "state",
    "backend",
    "error",
    "fps_in",
    "fps_out",
    "pairs_in",
    "processed",
    "markers",
    "dropped",
    "dropped_frames",
    "unpaired",
    "timeouts",
    "device_errors",
    "reconnects",
    "failed",
    "lost",
    "processing_error",
    "latency_ms",
    "detect_rgb_ms",
    "detect_ir_ms",
    "emitter",
    "device",
)


def _key_values(pairs: list[tuple[str, str]]) -> list[Any]:
    KeyValue = msg_class("diagnostic_msgs/msg/KeyValue")
    return [KeyValue(key=k, value=v) for k, v in pairs]


def camera_status(
    node: str, name: str, cam: Mapping[str, Any], prev: Mapping[str, Any] | None
) -> Any:
    """The ``DiagnosticStatus`` of one camera."""
    level, text = camera_level(cam, prev)
    device = cam.get("device") or {}
    hardware_id = str(device.get("serial") or device.get("model") or name)
    values: list[tuple[str, str]] = []
    for key in _VALUE_KEYS:
        if key in cam:
            _flat(key, cam[key], values)
    return msg_class("diagnostic_msgs/msg/DiagnosticStatus")(
        level=level,
        name=f"{node}: {name}",
        message=text,
        hardware_id=hardware_id,
        values=_key_values(values),
    )


def outputs_status(node: str, snapshot: Mapping[str, Any], prev: Mapping[str, Any] | None) -> Any:
    """The ``DiagnosticStatus`` of the outputs: WARN when one dropped or failed since the last."""
    outputs: Mapping[str, Any] = snapshot.get("outputs") or {}
    before: Mapping[str, Any] = (prev or {}).get("outputs") or {}
    values: list[tuple[str, str]] = []
    problems = []
    for name, stats in outputs.items():
        for key in ("written", "dropped", "failed", "queued", "high_water"):
            values.append((f"{name}.{key}", str(stats.get(key, ""))))
        if prev is None:
            continue
        old = before.get(name) or {}
        for key in ("dropped", "failed"):
            d = int(stats.get(key) or 0) - int(old.get(key) or 0)
            if d > 0:
                problems.append(f"{name}: {d} {key}")
    return msg_class("diagnostic_msgs/msg/DiagnosticStatus")(
        level=WARN if problems else OK,
        name=f"{node}: outputs",
        message="; ".join(problems) if problems else f"{len(outputs)} outputs",
        hardware_id="none",
        values=_key_values(values),
    )


def robot_status(node: str, robot: Mapping[str, Any], prev: Mapping[str, Any] | None) -> Any:
    """The ``DiagnosticStatus`` of the robot-frame fuser (status key ``robot``).

    WARN when, since the last report, cameras disagreed on a marker beyond
    their covariances (``inconsistent``: a mount or calibration is off), or
    results were dropped or failed in the fuser.
    """
    values: list[tuple[str, str]] = []
    _flat("", robot, values)
    problems = []
    if prev is not None:
        for key, text in (
            ("inconsistent", "markers on which the cameras disagreed (check the mounts)"),
            ("dropped", "camera results dropped"),
            ("errors", "errors"),
        ):
            d = _delta(robot, prev, key)
            if d > 0:
                problems.append(f"{d} {text}")
    text = "; ".join(problems) if problems else f"in {robot.get('frame')}"
    return msg_class("diagnostic_msgs/msg/DiagnosticStatus")(
        level=WARN if problems else OK,
        name=f"{node}: robot frame",
        message=text,
        hardware_id="none",
        values=_key_values(values),
    )


def ros2_status(node: str, ros2: Mapping[str, Any], prev: Mapping[str, Any] | None) -> Any:
    """The ``DiagnosticStatus`` of the ROS 2 side (status key ``ros2``, ``Ros2Topics.counters``).

    WARN when markers were left out for non-finite values, or ids found no
    ``marker_<id>/pose`` topic, since the last report (since start for the first).
    """
    problems = []
    for key, text in (
        ("markers_not_finite", "markers with NaN/inf poses or covariances left out"),
        ("marker_topics_refused", "marker ids without a pose topic (max_marker_topics)"),
    ):
        d = int(ros2.get(key) or 0) - int((prev or {}).get(key) or 0)
        if d > 0:
            problems.append(f"{d} {text}")
    return msg_class("diagnostic_msgs/msg/DiagnosticStatus")(
        level=WARN if problems else OK,
        name=f"{node}: ros2",
        message="; ".join(problems)
        if problems
        else f"{ros2.get('marker_topics', 0)} marker topics",
        hardware_id="none",
        values=_key_values([(k, str(v)) for k, v in ros2.items()]),
    )


class Diagnostics:
    """Turns status snapshots into ``DiagnosticArray`` messages, one every ``period_s``."""

    def __init__(self, node: str = "retrocam", period_s: float = 1.0) -> None:
        self.node = node
        self.period_s = float(period_s)
        self._last_ns: int | None = None
        self._prev: Mapping[str, Any] | None = None

    def due(self, now_ns: int) -> bool:
        """True when a message is due at ``now_ns`` (the first always is).

        ``now_ns`` is the host clock, which can step back (NTP correcting a
        clock that ran ahead): a time before the last report makes one due at
        once, rather than none until the clock has caught up again.
        """
        if self._last_ns is None or now_ns < self._last_ns:
            return True
        return now_ns - self._last_ns >= self.period_s * 1e9 * 0.999

    def remember(self, snapshot: Mapping[str, Any], stamp_ns: int) -> None:
        """Take ``snapshot`` as the previous report without building a message."""
        self._prev, self._last_ns = snapshot, stamp_ns

    def message(self, snapshot: Mapping[str, Any], stamp_ns: int) -> Any:
        """The ``DiagnosticArray`` of ``snapshot``; remembers it for the next comparison."""
        prev = self._prev
        prev_cams: Mapping[str, Any] = (prev or {}).get("cameras") or {}
        status = [
            camera_status(self.node, name, cam, prev_cams.get(name))
            for name, cam in snapshot["cameras"].items()
        ]
        status.append(outputs_status(self.node, snapshot, prev))
        if snapshot.get("robot"):
            status.append(robot_status(self.node, snapshot["robot"], (prev or {}).get("robot")))
        if snapshot.get("ros2"):
            status.append(ros2_status(self.node, snapshot["ros2"], (prev or {}).get("ros2")))
        self._prev, self._last_ns = snapshot, stamp_ns
        return msg_class("diagnostic_msgs/msg/DiagnosticArray")(
            header=header(stamp_ns, ""), status=status
        )
