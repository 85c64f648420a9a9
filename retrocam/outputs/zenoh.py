"""The ``zenoh`` output: results and status on Zenoh, ROS 2 topics, and the control endpoint.

**Zenoh JSON**, in every ``ros2`` mode (``<p>`` is ``prefix``, ``retrocam`` by default):

==============================  =============================================================
``<p>/<camera>/markers``        the output contract, one JSON sample per frame pair
``<p>/markers``                 with a mounted camera: one robot-frame result per instant
                                (``contract.robot_to_dict``), in the output frame
``<p>/<camera>/status``         that camera's status, once per status period
``<p>/status``                  the whole daemon's status, once per status period
==============================  =============================================================

**ROS 2** (``ros2: rmw_zenoh``, the default, or ``bridge``): one node
(``node_name`` in ``ros_namespace``) publishes the poses, TF and diagnostics
that ``ros2/topics.py`` lists, with the table of topics, types, frames and QoS;
why each message is in ``docs/ros2.md``.

In ``bridge`` mode the keys are zenoh-bridge-ros2dds's, ``<p>/<topic>``
(``ros2/bridge.py``): ``<p>/<camera>/marker_poses`` and ``.../marker_ids`` are
the keys earlier versions published with ``ros2: true``. Set the bridge's
``namespace`` to ``<p>`` to get the topic names of ``ros2/topics.py`` in ROS 2.

The same session answers the control queryables (``transport/zenoh_control.py``)
once the daemon hands its ``Control`` to ``serve``.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, ClassVar

from ..contract import dumps, result_json, robot_to_dict
from ..control import Control
from ..result import PairResult
from ..ros2.topics import Ros2Topics
from ..transport.zenoh_config import ZenohOptions
from ..transport.zenoh_control import ZenohControlServer
from ..transport.zenoh_matching import Matching
from ..transport.zenoh_session import open_session
from .base import Output

if TYPE_CHECKING:
    from ..robot.frames import FrameTree
    from ..robot.result import RobotResult

log = logging.getLogger(__name__)


class ZenohOutput(Output):
    """Publishes on one Zenoh session; see the module docstring."""

    takes_status: ClassVar[bool] = True
    takes_robot: ClassVar[bool] = True
    takes_color: ClassVar[bool] = False

    def __init__(self, options: ZenohOptions | None = None) -> None:
        cfg = options or ZenohOptions()
        self.cfg = cfg
        self.name = f"zenoh:{cfg.listen[0]}" if cfg.listen else f"zenoh:{cfg.prefix}"
        self.prefix = cfg.prefix.strip("/")
        self.session = open_session(cfg)
        self._publishers: dict[str, Any] = {}
        self._matching: dict[str, Matching] = {}  # of the keys _put_if_read puts on
        self._server: ZenohControlServer | None = None
        self.ros2: Ros2Topics | None = None
        self._output_frame: str | None = None
        self._frames_attached = False
        mode = cfg.ros2_mode
        if mode != "none":
            from ..ros2.node import open_node

            try:
                node = open_node(
                    self.session,
                    mode,
                    domain_id=cfg.domain_id,
                    namespace=cfg.ros_namespace,
                    name=cfg.node_name,
                    bridge_prefix=self.prefix,
                )
            except Exception:
                self.session.close()
                raise
            self.ros2 = Ros2Topics(node, cfg)
        log.info(
            "zenoh: %s session, listening on %s%s; ROS 2: %s",
            cfg.mode,
            ", ".join(cfg.listen) or "nothing",
            f", connected to {', '.join(cfg.connect)}" if cfg.connect else "",
            mode,
        )

    def _publisher(self, key: str) -> Any:
        pub = self._publishers.get(key)
        if pub is None:
            pub = self._publishers[key] = self.session.declare_publisher(key)
        return pub

    def _put(self, key: str, payload: bytes | str) -> None:
        self._publisher(key).put(payload)

    def _put_if_read(self, key: str, payload: Callable[[], str]) -> None:
        """Put ``payload()`` on ``key`` when a subscriber matches it (Zenoh's matching status,
        which counts subscribers of this session, of peers and behind a router; read from a
        matching listener, ``transport/zenoh_matching.py``).

        A result nobody reads is not serialised: the contract's JSON costs about 1 ms a
        pair, where a robot that only listens to the ROS 2 topics reads none of it. A
        subscriber that appears gets the next result. Status, once a period, always goes.

        The first put on a key always goes: behind a router, a publisher just declared
        reads "not matching" for about a millisecond although the router knows the
        subscriber, and the first result would be lost.
        """
        matching = self._matching.get(key)
        if matching is None:
            pub = self._publisher(key)
            self._matching[key] = Matching(pub)
            pub.put(payload())
        elif matching.matching:
            matching.publisher.put(payload())

    def serve(self, control: Control) -> None:
        """Answer the control queryables from ``control``."""
        if self._server is None:
            self._server = ZenohControlServer(self.session, self.prefix, control)

    def attach_frames(self, frames: FrameTree) -> None:
        """Publish ``/tf_static`` from this tree (mounts and camera frames)."""
        self._output_frame = frames.output_frame
        self._frames_attached = True
        if self.ros2 is not None:
            self.ros2.attach(frames)

    def robot_wanted(self) -> bool:
        """Robot-frame results are wanted when a camera is mounted (the tree has an output frame).

        Before a tree is attached (an output driven without the daemon) every result is taken.
        """
        return not self._frames_attached or self._output_frame is not None

    def write(self, result: PairResult) -> None:
        """Publish one result: the JSON, and the ROS 2 topics that have subscribers."""
        cam = result.pair.camera_name
        self._put_if_read(f"{self.prefix}/{cam}/markers", lambda: result_json(result))
        if self.ros2 is not None:
            self.ros2.write(result)

    def write_robot(self, result: RobotResult) -> None:
        """Publish one robot-frame result in the output frame: JSON and the fused ROS 2 topics."""
        if self._frames_attached and result.frame_id != self._output_frame:
            return  # an unmounted camera's poses: already under its own keys and topics
        self._put_if_read(f"{self.prefix}/markers", lambda: dumps(robot_to_dict(result)))
        if self.ros2 is not None:
            self.ros2.write_robot(result)

    def write_status(self, snapshot: dict[str, Any]) -> None:
        """Publish the daemon's status and each camera's, and ``/diagnostics`` when due."""
        for name, cam in snapshot["cameras"].items():
            self._put(f"{self.prefix}/{name}/status", json.dumps(cam))
        self._put(f"{self.prefix}/status", json.dumps(snapshot))
        if self.ros2 is not None:
            self.ros2.write_status(snapshot)

    def close(self) -> None:
        """Undeclare everything and close the session."""
        if self._server is not None:
            self._server.close()
            self._server = None
        if self.ros2 is not None:
            try:
                self.ros2.close()
            except Exception:
                log.debug("zenoh: closing the ROS 2 node failed", exc_info=True)
            self.ros2 = None
        for matching in self._matching.values():
            matching.close()
        self._matching.clear()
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
