"""The ``zenoh`` output: results and status published on Zenoh, and the control endpoint.

Published keys (``<p>`` is ``prefix``, ``retrocam`` by default):

==============================  =============================================================
``<p>/<camera>/markers``        the output contract, one JSON sample per frame pair
``<p>/<camera>/status``         that camera's status, once per status period
``<p>/status``                  the whole daemon's status, once per status period
``<p>/<camera>/marker_poses``   with ``ros2: bridge``: CDR geometry_msgs/PoseArray
``<p>/<camera>/marker_ids``     with ``ros2: bridge``: CDR std_msgs/Int32MultiArray
==============================  =============================================================

The same session answers the control queryables (``transport/zenoh_control.py``)
once the daemon hands its ``Control`` to ``serve``.
"""

from __future__ import annotations

import json
import logging
from typing import Any, ClassVar

from ..contract import dumps, result_to_dict
from ..control import Control
from ..result import PairResult
from ..transport import ros2
from ..transport.zenoh_config import ZenohOptions
from ..transport.zenoh_control import ZenohControlServer
from ..transport.zenoh_session import open_session
from .base import Output

log = logging.getLogger(__name__)


class ZenohOutput(Output):
    """Publishes on one Zenoh session; see the module docstring."""

    takes_status: ClassVar[bool] = True

    def __init__(self, options: ZenohOptions | None = None) -> None:
        cfg = options or ZenohOptions()
        self.cfg = cfg
        self.name = f"zenoh:{cfg.listen[0]}" if cfg.listen else f"zenoh:{cfg.prefix}"
        self.prefix = cfg.prefix.strip("/")
        self.session = open_session(cfg)
        self._publishers: dict[str, Any] = {}
        self._server: ZenohControlServer | None = None
        log.info(
            "zenoh: %s session, listening on %s%s",
            cfg.mode,
            ", ".join(cfg.listen) or "nothing",
            f", connected to {', '.join(cfg.connect)}" if cfg.connect else "",
        )

    def _put(self, key: str, payload: bytes | str) -> None:
        pub = self._publishers.get(key)
        if pub is None:
            pub = self._publishers[key] = self.session.declare_publisher(key)
        pub.put(payload)

    def serve(self, control: Control) -> None:
        """Answer the control queryables from ``control``."""
        if self._server is None:
            self._server = ZenohControlServer(self.session, self.prefix, control)

    def write(self, result: PairResult) -> None:
        """Publish one result (and its ROS 2 messages when enabled)."""
        cam = result.pair.camera_name
        self._put(f"{self.prefix}/{cam}/markers", dumps(result_to_dict(result)))
        if self.cfg.ros2_mode == "bridge":
            self._put(
                f"{self.prefix}/{cam}/marker_poses",
                ros2.encode(ros2.pose_array(result), ros2.POSES_TYPE),
            )
            self._put(
                f"{self.prefix}/{cam}/marker_ids",
                ros2.encode(ros2.marker_ids(result), ros2.IDS_TYPE),
            )

    def write_status(self, snapshot: dict[str, Any]) -> None:
        """Publish the daemon's status and each camera's."""
        for name, cam in snapshot["cameras"].items():
            self._put(f"{self.prefix}/{name}/status", json.dumps(cam))
        self._put(f"{self.prefix}/status", json.dumps(snapshot))

    def close(self) -> None:
        """Undeclare everything and close the session."""
        if self._server is not None:
            self._server.close()
            self._server = None
        for pub in self._publishers.values():
            try:
                pub.undeclare()
            except Exception:
                log.debug("zenoh: undeclare failed", exc_info=True)
        self._publishers.clear()
        try:
            self.session.close()
        except Exception:
            log.debug("zenoh: closing the session failed", exc_info=True)
