"""The daemon on Zenoh: results and status published, emitter and status answered.

Keys (``<p>`` is ``zenoh.prefix``, ``retrocam`` by default):

==============================  =============================================================
``<p>/<camera>/markers``        the output contract, one JSON sample per frame pair
``<p>/<camera>/status``         that camera's health, once a second; also a queryable
``<p>/status``                  the whole daemon's health, once a second; also a queryable
``<p>/<camera>/emitter``        queryable: get, or set with ``?mode=on;laser_power_mw=150``
                                (or a JSON payload ``{"mode": "on", "laser_power_mw": 150}``)
``<p>/<camera>/marker_poses``   with ``ros2: true``: CDR geometry_msgs/PoseArray
``<p>/<camera>/marker_ids``     with ``ros2: true``: CDR std_msgs/Int32MultiArray
==============================  =============================================================

Replies are JSON. A request that cannot be carried out (an unknown camera, a
camera without a projector, a mode the device refuses) gets an error reply
``{"error": "..."}`` with the reason.
"""

from __future__ import annotations

import json
import logging
import threading
from typing import TYPE_CHECKING, Any

import zenoh

from ..contract import dumps, result_to_dict
from ..errors import RetrocamError
from ..result import PairResult
from . import ros2
from .zenoh_config import ZenohConfig

if TYPE_CHECKING:
    from ..daemon import Daemon

log = logging.getLogger(__name__)


def session_config(cfg: ZenohConfig) -> zenoh.Config:
    """A Zenoh configuration from the ``zenoh:`` section."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(cfg.mode))
    conf.insert_json5("listen/endpoints", json.dumps(list(cfg.listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast_scouting))
    return conf


def open_session(cfg: ZenohConfig) -> zenoh.Session:
    """Open a session, turning Zenoh's errors into one readable line."""
    try:
        return zenoh.open(session_config(cfg))
    except Exception as exc:  # zenoh raises ZError for bad endpoints, ports in use, ...
        msg = f"zenoh: cannot open a session (listen {list(cfg.listen)}, connect {list(cfg.connect)}): {exc}"
        raise RetrocamError(msg) from None


def _parameters(query: Any) -> dict[str, Any]:
    params: dict[str, Any] = {}
    text = str(query.parameters or "")
    for part in text.replace("&", ";").split(";"):
        if "=" in part:
            k, v = part.split("=", 1)
            params[k] = v
    if query.payload is not None:
        raw = query.payload.to_bytes()
        if raw.strip():
            try:
                body = json.loads(raw)
            except ValueError:
                body = None
            if not isinstance(body, dict):
                msg = 'the payload must be a JSON object such as {"mode": "on"}'
                raise RetrocamError(msg)
            params.update(body)
    return params


class ZenohLink:
    """An output that publishes on Zenoh, plus the daemon's control queryables."""

    name = "zenoh"

    def __init__(self, cfg: ZenohConfig, daemon: Daemon) -> None:
        self.cfg = cfg
        self.daemon = daemon
        self.prefix = cfg.prefix.strip("/")
        self.session = open_session(cfg)
        self._publishers: dict[str, Any] = {}
        self._lock = threading.Lock()
        p = self.prefix
        self._queryables = [
            self.session.declare_queryable(f"{p}/*/emitter", self._on_emitter),
            self.session.declare_queryable(f"{p}/*/status", self._on_camera_status),
            self.session.declare_queryable(f"{p}/status", self._on_status),
        ]
        log.info(
            "zenoh: %s session, listening on %s%s",
            cfg.mode,
            ", ".join(cfg.listen) or "nothing",
            f", connected to {', '.join(cfg.connect)}" if cfg.connect else "",
        )

    def _publisher(self, key: str) -> Any:
        with self._lock:
            pub = self._publishers.get(key)
            if pub is None:
                pub = self._publishers[key] = self.session.declare_publisher(key)
            return pub

    # -- output -------------------------------------------------------------------------------

    def write(self, result: PairResult) -> None:
        """Publish one result (and its ROS 2 messages when enabled)."""
        cam = result.pair.camera_name
        self._publisher(f"{self.prefix}/{cam}/markers").put(dumps(result_to_dict(result)))
        if self.cfg.ros2:
            self._publisher(f"{self.prefix}/{cam}/marker_poses").put(
                ros2.encode(ros2.pose_array(result), ros2.POSES_TYPE)
            )
            self._publisher(f"{self.prefix}/{cam}/marker_ids").put(
                ros2.encode(ros2.marker_ids(result), ros2.IDS_TYPE)
            )

    def publish_status(self, snapshot: dict[str, Any]) -> None:
        """Publish the daemon's status and each camera's."""
        for name, cam in snapshot["cameras"].items():
            self._publisher(f"{self.prefix}/{name}/status").put(json.dumps(cam))
        self._publisher(f"{self.prefix}/status").put(json.dumps(snapshot))

    def flush(self) -> None:
        """Nothing is buffered."""

    def close(self) -> None:
        """Undeclare everything and close the session."""
        for q in self._queryables:
            try:
                q.undeclare()
            except Exception:
                log.debug("zenoh: undeclare failed", exc_info=True)
        self._queryables = []
        try:
            self.session.close()
        except Exception:
            log.debug("zenoh: closing the session failed", exc_info=True)

    # -- queryables ---------------------------------------------------------------------------

    def _camera_of(self, query: Any) -> str:
        return str(query.key_expr).removeprefix(self.prefix + "/").split("/", 1)[0]

    def _reply(self, query: Any, fn: Any) -> None:
        try:
            body = fn()
        except RetrocamError as exc:
            query.reply_err(json.dumps({"error": str(exc)}))
            return
        except Exception as exc:
            log.exception("zenoh: query %s failed", query.selector)
            query.reply_err(json.dumps({"error": f"internal error: {exc}"}))
            return
        query.reply(query.key_expr, json.dumps(body))

    def _on_emitter(self, query: Any) -> None:
        def answer() -> dict[str, Any]:
            camera = self._camera_of(query)
            params = _parameters(query)
            mode = params.get("mode")
            if mode is None:
                return self.daemon.get_emitter(camera)
            power = params.get("laser_power_mw")
            try:
                power_mw = None if power is None else float(power)
            except ValueError:
                msg = f"laser_power_mw: expected a number, got {power!r}"
                raise RetrocamError(msg) from None
            return self.daemon.set_emitter(camera, str(mode), power_mw)  # type: ignore[arg-type]

        self._reply(query, answer)

    def _on_camera_status(self, query: Any) -> None:
        def answer() -> dict[str, Any]:
            camera = self._camera_of(query)
            if camera not in self.daemon.runners:
                msg = f"no camera {camera!r}"
                raise RetrocamError(msg)
            return self.daemon.camera_status(camera)

        self._reply(query, answer)

    def _on_status(self, query: Any) -> None:
        self._reply(query, self.daemon.status)
