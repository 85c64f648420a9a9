"""The markers drawn for RViz and Foxglove: ``visualization_msgs/MarkerArray``.

Each marker becomes two drawings in the set's frame at the set's stamp:

- a flat ``CUBE`` at the marker's pose, ``size x size`` and ``THICKNESS_M``
  thick. Its sides lie along the marker frame's x and y axes (OpenCV's marker
  frame: z out of the face), so its corners are the black square's corners
  (``detect.marker_object_points``);
- a ``TEXT_VIEW_FACING`` label with the id, just in front of the face.

Namespaces: ``<ns>`` for the squares and ``<ns>/ids`` for the labels, where
``<ns>`` is the camera's name or ``fused``; ``Marker.id`` is the marker's id,
so RViz can hide one camera's or one kind of drawing.

Stale drawings vanish two ways: every array starts with a ``DELETEALL`` (a
marker not seen in this pair disappears at once), and every drawing has a
``lifetime`` (``LIFETIME_S``), so the last ones go also when messages stop,
as when a camera stalls or the daemon ends.

Colours tell the streams apart: green for a marker both streams saw, blue for
colour only, red for IR only, orange for a fused (robot-frame) marker.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..geometry import Transform
from ..recording.messages import header, msg_class
from .messages import MarkerSet, MarkerView, pose

#: How long a drawing stays without a newer array (seconds): a few frames at 15-30 fps.
LIFETIME_S = 0.5
#: Thickness of a square (metres): thin enough to read as flat, thick enough to render.
THICKNESS_M = 0.002
#: Side drawn for a marker whose size is unknown.
FALLBACK_SIZE_M = 0.1

_CUBE, _TEXT, _ADD, _DELETEALL = 1, 9, 0, 3
_NO_BYTES = np.zeros(0, dtype=np.uint8)
_IDENTITY_QUAT = np.array([0.0, 0.0, 0.0, 1.0])
_COLOURS = {
    ("color", "ir"): (0.1, 0.8, 0.2),
    ("color",): (0.2, 0.4, 1.0),
    ("ir",): (1.0, 0.2, 0.2),
    (): (1.0, 0.6, 0.0),
}


def _rgba(rgb: tuple[float, float, float], a: float) -> Any:
    return msg_class("std_msgs/msg/ColorRGBA")(r=rgb[0], g=rgb[1], b=rgb[2], a=a)


def _duration(seconds: float) -> Any:
    sec, nanosec = divmod(round(seconds * 1e9), 1_000_000_000)
    return msg_class("builtin_interfaces/msg/Duration")(sec=int(sec), nanosec=int(nanosec))


def _marker(hdr: Any, ns: str, ident: int, kind: int, action: int, **kw: Any) -> Any:
    """A ``Marker`` with every field set: ``kw`` over do-nothing defaults."""
    fields: dict[str, Any] = {
        "header": hdr,
        "ns": ns,
        "id": ident,
        "type": kind,
        "action": action,
        "lifetime": None,
        "frame_locked": False,
        "points": [],
        "colors": [],
        "texture_resource": "",
        "texture": None,
        "uv_coordinates": [],
        "text": "",
        "mesh_resource": "",
        "mesh_file": None,
        "mesh_use_embedded_materials": False,
    }
    fields.update(kw)
    if fields["texture"] is None:
        fields["texture"] = msg_class("sensor_msgs/msg/CompressedImage")(
            header=hdr, format="", data=_NO_BYTES
        )
    if fields["mesh_file"] is None:
        fields["mesh_file"] = msg_class("visualization_msgs/msg/MeshFile")(
            filename="", data=_NO_BYTES
        )
    if fields["lifetime"] is None:
        fields["lifetime"] = _duration(0.0)
    return msg_class("visualization_msgs/msg/Marker")(**fields)


def _drawings(hdr: Any, ns: str, m: MarkerView, lifetime: Any) -> list[Any]:
    Vector3 = msg_class("geometry_msgs/msg/Vector3")
    size = m.size_m or FALLBACK_SIZE_M
    rgb = _COLOURS.get(tuple(sorted(m.sources)), _COLOURS[()])
    at = pose(m.T_frame_marker, m.quat)
    square = _marker(
        hdr,
        ns,
        m.id,
        _CUBE,
        _ADD,
        pose=at,
        scale=Vector3(x=size, y=size, z=THICKNESS_M),
        color=_rgba(rgb, 0.6),
        lifetime=lifetime,
    )
    # The label floats a quarter side in front of the face (along the marker's +z).
    T = m.T_frame_marker
    x, y, z = (float(v) for v in T.t + 0.25 * size * T.R[:, 2])
    label_at = msg_class("geometry_msgs/msg/Pose")(
        position=msg_class("geometry_msgs/msg/Point")(x=x, y=y, z=z), orientation=at.orientation
    )
    label = _marker(
        hdr,
        f"{ns}/ids",
        m.id,
        _TEXT,
        _ADD,
        pose=label_at,
        scale=Vector3(x=0.0, y=0.0, z=0.4 * size),  # TEXT uses z: the height of a capital
        color=_rgba((1.0, 1.0, 1.0), 1.0),
        lifetime=lifetime,
        text=str(m.id),
    )
    return [square, label]


def marker_array(markers: MarkerSet, ns: str, lifetime_s: float = LIFETIME_S) -> Any:
    """The drawings of one set under namespace ``ns`` (see the module docstring)."""
    hdr = header(markers.stamp_ns, markers.frame_id)
    lifetime = _duration(lifetime_s)
    Vector3 = msg_class("geometry_msgs/msg/Vector3")
    clear = _marker(
        hdr,
        "",
        0,
        _CUBE,
        _DELETEALL,
        pose=pose(Transform.identity(), _IDENTITY_QUAT),
        scale=Vector3(x=1.0, y=1.0, z=1.0),
        color=_rgba((1.0, 1.0, 1.0), 1.0),
    )
    out = [clear]
    for m in markers.markers:
        out.extend(_drawings(hdr, ns, m, lifetime))
    return msg_class("visualization_msgs/msg/MarkerArray")(markers=out)
