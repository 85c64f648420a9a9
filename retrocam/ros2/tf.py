"""The transforms retrocam publishes: ``/tf_static`` (the frame tree) and ``/tf`` (the markers).

**/tf_static** holds every static edge of the robot frame tree
(``robot/frames.py``): each mounted camera's mount, and inside every camera
``<prefix>link -> <prefix>color_frame -> <prefix>color_optical_frame`` and
``<prefix>link -> <prefix>ir_frame -> <prefix>ir_optical_frame``, the IR
frames placed from the pair's ``T_color_ir``. Like tf2's static broadcaster,
one message holds *all* of them: the topic is transient local with depth 1,
so a late subscriber receives only the last message, and a message with one
camera's edges would hide the others'. ``StaticTf.update`` tells when a
camera's extrinsics first become known or change (by more than
``EXTRINSICS_TOLERANCE_*``); only then is the whole set published again.

**/tf** carries one edge per marker and message:

- per pair, ``<colour optical frame> -> <prefix>marker_<id>`` (``front_marker_7``);
- per robot result in the output frame, ``<output frame> -> marker_<id>``
  (``fused_marker_frame``), aruco_opencv's name for a marker in its output
  frame. A robot result of a camera without a mount is in that camera's
  optical frame and gets no fused edges: two such cameras would give one
  ``marker_<id>`` two parents, and the per-camera edges show those markers.

A camera's markers always carry its frame prefix (``front_`` by default), so
the two kinds never name the same frame, unless a camera's ``frame_prefix``
is empty; ``StaticTf.collides`` finds that, and the zenoh output then leaves
that camera's marker edges out (a frame with two parents breaks tf2).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

from ..frame_ids import CameraFrames
from ..geometry import Transform
from ..recording.messages import header, msg_class, tf_message, transform_stamped
from ..robot.frames import FrameTree, StaticEdge, camera_edges
from .messages import MarkerSet

#: A change of a camera's extrinsics below these is not a new calibration.
EXTRINSICS_TOLERANCE_M = 1e-6
EXTRINSICS_TOLERANCE_RAD = 1e-6


def fused_marker_frame(marker_id: int) -> str:
    """``marker_<id>``: a fused marker's TF frame, child of the output frame."""
    return f"marker_{int(marker_id)}"


def marker_transforms(markers: MarkerSet, child: Callable[[int], str]) -> Any:
    """``TFMessage`` with ``markers.frame_id -> child(id)`` per marker, at the set's stamp."""
    Vector3 = msg_class("geometry_msgs/msg/Vector3")
    Quaternion = msg_class("geometry_msgs/msg/Quaternion")
    Tr = msg_class("geometry_msgs/msg/Transform")
    Stamped = msg_class("geometry_msgs/msg/TransformStamped")
    hdr = header(markers.stamp_ns, markers.frame_id)
    out = []
    for m in markers.markers:
        t, q = m.T_frame_marker.t, m.quat
        tr = Tr(
            translation=Vector3(x=float(t[0]), y=float(t[1]), z=float(t[2])),
            rotation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
        )
        out.append(Stamped(header=hdr, child_frame_id=child(m.id), transform=tr))
    return tf_message(out)


def static_message(edges: Iterable[StaticEdge], stamp_ns: int) -> Any:
    """``TFMessage`` of static edges, all at ``stamp_ns``."""
    return tf_message([transform_stamped(e.transform, e.parent, e.child, stamp_ns) for e in edges])


class StaticTf:
    """What ``/tf_static`` holds: the frame tree with each camera's latest extrinsics.

    Without a ``FrameTree`` (a daemon that attached none), each camera gets
    its four inner edges under the default frame prefix and no mount.
    """

    def __init__(self, tree: FrameTree | None = None) -> None:
        self.tree = tree
        self._extrinsics: dict[str, Transform] = {}

    def attach(self, tree: FrameTree) -> None:
        """Use ``tree`` from now on (the cameras' extrinsics are kept)."""
        self.tree = tree

    def frames(self, camera: str) -> CameraFrames:
        """The frame ids of ``camera``."""
        if self.tree is not None and camera in self.tree.cameras:
            return self.tree.frames(camera)
        return CameraFrames.of(camera)

    def optical_frame(self, camera: str) -> str | None:
        """The tree's name of ``camera``'s colour optical frame; None when no tree knows it."""
        if self.tree is not None and camera in self.tree.cameras:
            return self.tree.frames(camera).color_optical
        return None

    def update(self, camera: str, T_color_ir: Transform) -> bool:
        """Record ``camera``'s extrinsics; True when they are new or changed (publish again)."""
        old = self._extrinsics.get(camera)
        if old is T_color_ir:  # a camera hands every pair the one object it holds
            return False
        if old is not None and old.almost_equal(
            T_color_ir, atol_m=EXTRINSICS_TOLERANCE_M, atol_rad=EXTRINSICS_TOLERANCE_RAD
        ):
            return False
        self._extrinsics[camera] = T_color_ir
        return True

    def edges(self) -> list[StaticEdge]:
        """Every static edge known now."""
        if self.tree is not None:
            edges = list(self.tree.all_edges(self._extrinsics))
            known = set(self.tree.cameras)
        else:
            edges, known = [], set()
        for camera, T_color_ir in self._extrinsics.items():
            if camera not in known:
                edges.extend(camera_edges(CameraFrames.of(camera), T_color_ir))
        return edges

    def message(self, stamp_ns: int) -> Any:
        """The ``/tf_static`` message of every edge known now."""
        return static_message(self.edges(), stamp_ns)

    def collides(self, camera: str) -> bool:
        """True when ``camera``'s marker frames are named like the fused ones (empty prefix)."""
        return self.frames(camera).marker(0) == fused_marker_frame(0)
