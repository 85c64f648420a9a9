"""Results as Foxglove's typed messages (``foxglove.messages``; protobuf on the wire).

Nothing here computes geometry of its own: image annotations come from
``view/overlay.py`` (as ``retrocam view`` and recordings draw them), marker
sets from ``ros2/messages.py`` and frame edges from ``robot/frames.py``, so
the live view, RViz and the recordings show the same things.

- **Image annotations**, in the sent image's pixels (``foxglove_pixels``, then
  the image's scale): per marker the detected corners as a closed polygon
  (``LINE_LOOP``; green when published, orange when detected but not
  published), the published pose's axes as three ``LINE_LIST`` segments (red
  x, green y, blue z, each half the side long), and the label (``id · 1.23 m``)
  at the marker's first corner, moved in where it would leave the image
  (``label_position``); the IR image's state line (lit, skipped, tone map)
  in its top-left corner. Every annotation and its image carry the image's
  header stamp: Foxglove's image panel pairs them by that stamp.
- **Scene updates**: per marker a flat cube of the marker's side
  (``ros2.markers.THICKNESS_M`` thick) at its pose and its id as a
  camera-facing label a quarter side in front of the face; coloured by the
  streams that saw it as in RViz's ``marker_visuals``. Each update first deletes
  every entity of its topic older than itself, so markers no longer seen vanish
  with the next update; each entity has a lifetime (``topics.Lifetime``: at least
  ``ros2.markers.LIFETIME_S``, longer for a slow camera) so the last ones vanish
  when updates stop.
- **Frame transforms**: static edges (the frame tree) and one per marker.
- **Status**: the daemon's snapshot as strict JSON (``status_json``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, Any

import numpy as np
from foxglove.messages import (
    CameraCalibration,
    Color,
    CompressedImage,
    CubePrimitive,
    Duration,
    FrameTransform,
    FrameTransforms,
    ImageAnnotations,
    Point2,
    PointsAnnotation,
    PointsAnnotationType,
    Pose,
    Quaternion,
    SceneEntity,
    SceneEntityDeletion,
    SceneEntityDeletionType,
    SceneUpdate,
    TextAnnotation,
    TextPrimitive,
    Timestamp,
    Vector3,
)

from ..ros2.markers import FALLBACK_SIZE_M, LIFETIME_S, THICKNESS_M
from ..view.overlay import AXIS_RGB, OUTLINE_RGB, UNPUBLISHED_RGB, ImageOverlay, foxglove_pixels

if TYPE_CHECKING:
    from ..camera_model import CameraModel
    from ..geometry import FloatArray, Transform
    from ..robot.frames import StaticEdge
    from ..ros2.messages import MarkerSet, MarkerView

#: Square colours by the streams that saw a marker (as RViz's ``marker_visuals``); fused: orange.
SOURCE_RGB: dict[tuple[str, ...], tuple[float, float, float]] = {
    ("color", "ir"): (0.1, 0.8, 0.2),
    ("color",): (0.2, 0.4, 1.0),
    ("ir",): (1.0, 0.2, 0.2),
    (): (1.0, 0.6, 0.0),
}
#: Line width of outlines and axes, and the label's height, in sent pixels per 1000 px of
#: the image's larger side (thin lines vanish in a scaled-down 1080p image, thick ones hide
#: the corners of a 512 px Kinect IR image).
LINE_PER_KPX = 2.5
FONT_PER_KPX = 16.0


def timestamp(stamp_ns: int) -> Timestamp:
    """A Foxglove timestamp of host-clock nanoseconds."""
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return Timestamp(sec, nsec)


def _color(rgb: tuple[float, float, float], a: float = 1.0) -> Color:
    return Color(r=rgb[0], g=rgb[1], b=rgb[2], a=a)


def compressed_image(jpeg: bytes, stamp_ns: int, frame_id: str) -> CompressedImage:
    """A JPEG image in ``frame_id`` (the stream's optical frame) at ``stamp_ns``."""
    return CompressedImage(
        timestamp=timestamp(stamp_ns), frame_id=frame_id, data=jpeg, format="jpeg"
    )


def camera_calibration(
    model: CameraModel,
    stamp_ns: int,
    frame_id: str,
    size: tuple[int, int],
    scale: tuple[float, float] = (1.0, 1.0),
) -> CameraCalibration:
    """The intrinsics of an image sent at ``size`` (width, height), scaled by ``scale``.

    Scaling maps pixel *corners* (``u_corner' = s u_corner``) and OpenCV's pixel
    coordinates sit half a pixel inside them, so ``f' = s f`` and ``c' = s (c + 0.5) - 0.5``.
    The distortion acts on normalised coordinates and stays as it is. ``P = [K | 0]``
    as for an unrectified monocular camera (``CameraModel.projection_matrix``).
    """
    sx, sy = scale
    K = np.array(model.K, dtype=np.float64)
    K[0, :] = [K[0, 0] * sx, K[0, 1] * sx, sx * (K[0, 2] + 0.5) - 0.5]
    K[1, 1:] = [K[1, 1] * sy, sy * (K[1, 2] + 0.5) - 0.5]
    P = np.zeros((3, 4))
    P[:, :3] = K
    return CameraCalibration(
        timestamp=timestamp(stamp_ns),
        frame_id=frame_id,
        width=int(size[0]),
        height=int(size[1]),
        distortion_model=model.distortion_model,
        D=[float(v) for v in model.D],
        K=[float(v) for v in K.reshape(-1)],
        R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        P=[float(v) for v in P.reshape(-1)],
    )


def _points(px: FloatArray, scale: tuple[float, float]) -> list[Point2]:
    p = foxglove_pixels(px) * np.asarray(scale, dtype=np.float64)
    return [Point2(x=float(x), y=float(y)) for x, y in p]


#: A label's width per character, as a share of its font size (Foxglove's sans-serif digits
#: and letters are narrower than this, so a label moved in by it is inside the image).
CHAR_WIDTH = 0.62


def label_position(
    anchor: tuple[float, float], text: str, font: float, size: tuple[float, float]
) -> tuple[float, float]:
    """Where a label at ``anchor`` goes so that all of it is on a ``size`` (w, h) image.

    Foxglove puts a text annotation's bottom-left corner at its position, so a label
    at a corner near the top edge would be drawn above the image, and one near the
    right edge would run off it. It is moved down and in by what it lacks, as far as
    the image's size allows; elsewhere it stays on its corner.
    """
    w, h = size
    width = CHAR_WIDTH * font * len(text)
    x = min(max(anchor[0], 0.0), max(0.0, w - width))
    y = min(max(anchor[1], font), max(font, h))
    return float(x), float(y)


def image_annotations(
    overlay: ImageOverlay, scale: tuple[float, float] = (1.0, 1.0), extra_state: str = ""
) -> ImageAnnotations:
    """``overlay`` drawn on its image as sent (``scale``: sent pixels per original pixel).

    ``extra_state`` is appended to the overlay's state line (how a skipped IR image was
    tone-mapped for showing).
    """
    ts = timestamp(overlay.stamp_ns)
    size = (overlay.width * scale[0], overlay.height * scale[1])
    big = max(size)
    line = max(1.0, LINE_PER_KPX * big / 1000.0)
    font = max(10.0, FONT_PER_KPX * big / 1000.0)
    points: list[PointsAnnotation] = []
    texts: list[TextAnnotation] = []
    for m in overlay.markers:
        if m.corners_px is not None:
            rgb = OUTLINE_RGB if m.published else UNPUBLISHED_RGB
            points.append(
                PointsAnnotation(
                    timestamp=ts,
                    type=PointsAnnotationType.LineLoop,
                    points=_points(m.corners_px, scale),
                    outline_color=_color(rgb),
                    thickness=line,
                )
            )
        if m.axes_px is not None:
            for axis in range(3):
                seg = m.axes_px[[0, axis + 1]]
                points.append(
                    PointsAnnotation(
                        timestamp=ts,
                        type=PointsAnnotationType.LineList,
                        points=_points(seg, scale),
                        outline_color=_color(AXIS_RGB[axis]),
                        thickness=line,
                    )
                )
        ax, ay = foxglove_pixels(m.anchor_px) * np.asarray(scale, dtype=np.float64)
        lx, ly = label_position((float(ax), float(ay)), m.label, font, size)
        texts.append(
            TextAnnotation(
                timestamp=ts,
                position=Point2(x=lx, y=ly),
                text=m.label,
                font_size=font,
                text_color=_color((1.0, 1.0, 1.0)),
                background_color=_color((0.0, 0.0, 0.0), 0.6),
            )
        )
    state = " · ".join(s for s in (overlay.state, extra_state) if s)
    if state:
        texts.append(
            TextAnnotation(
                timestamp=ts,
                position=Point2(x=4.0, y=4.0 + font),
                text=state,
                font_size=font,
                text_color=_color((1.0, 1.0, 0.3)),
                background_color=_color((0.0, 0.0, 0.0), 0.6),
            )
        )
    return ImageAnnotations(timestamp=ts, points=points, texts=texts)


def pose(T: Transform, quat: FloatArray) -> Pose:
    """A Foxglove pose of ``T`` (its rotation given as ``quat``, x y z w)."""
    t = T.t
    return Pose(
        position=Vector3(x=float(t[0]), y=float(t[1]), z=float(t[2])),
        orientation=Quaternion(
            x=float(quat[0]), y=float(quat[1]), z=float(quat[2]), w=float(quat[3])
        ),
    )


def _entity(
    markers: MarkerSet, ns: str, m: MarkerView, ts: Timestamp, life: Duration
) -> SceneEntity:
    size = m.size_m or FALLBACK_SIZE_M
    rgb = SOURCE_RGB.get(tuple(sorted(m.sources)), SOURCE_RGB[()])
    T = m.T_frame_marker
    label_at = T.t + 0.25 * size * T.R[:, 2]
    label_pose = Pose(
        position=Vector3(x=float(label_at[0]), y=float(label_at[1]), z=float(label_at[2])),
        orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
    )
    return SceneEntity(
        timestamp=ts,
        frame_id=markers.frame_id,
        id=f"{ns}/{m.id}",
        lifetime=life,
        cubes=[
            CubePrimitive(
                pose=pose(T, m.quat),
                size=Vector3(x=size, y=size, z=THICKNESS_M),
                color=_color(rgb, 0.6),
            )
        ],
        texts=[
            TextPrimitive(
                pose=label_pose,
                billboard=True,
                font_size=0.4 * size,
                scale_invariant=False,
                color=_color((1.0, 1.0, 1.0)),
                text=str(m.id),
            )
        ],
    )


def scene_update(markers: MarkerSet, ns: str, lifetime_s: float = LIFETIME_S) -> SceneUpdate:
    """The markers of one set as 3D entities ``<ns>/<id>`` (see the module docstring)."""
    ts = timestamp(markers.stamp_ns)
    sec, nsec = divmod(round(lifetime_s * 1e9), 1_000_000_000)
    life = Duration(int(sec), int(nsec))
    return SceneUpdate(
        deletions=[SceneEntityDeletion(timestamp=ts, type=SceneEntityDeletionType.All)],
        entities=[_entity(markers, ns, m, ts, life) for m in markers.markers],
    )


def _transform(
    parent: str, child: str, T: Transform, quat: FloatArray, ts: Timestamp
) -> FrameTransform:
    t = T.t
    return FrameTransform(
        timestamp=ts,
        parent_frame_id=parent,
        child_frame_id=child,
        translation=Vector3(x=float(t[0]), y=float(t[1]), z=float(t[2])),
        rotation=Quaternion(x=float(quat[0]), y=float(quat[1]), z=float(quat[2]), w=float(quat[3])),
    )


def static_transforms(edges: Iterable[StaticEdge], stamp_ns: int = 0) -> FrameTransforms:
    """The frame tree's edges, parent -> child, at ``stamp_ns``.

    The default stamp 0 makes them hold at every time, as tf2 treats ``/tf_static``:
    Foxglove looks a transform up at each message's stamp, and an edge stamped when it
    was published would be missing for images captured a moment before.
    """
    ts = timestamp(stamp_ns)
    return FrameTransforms(
        transforms=[_transform(e.parent, e.child, e.transform, e.transform.quat, ts) for e in edges]
    )


def marker_transforms(markers: MarkerSet, child: Callable[[int], str]) -> FrameTransforms:
    """``markers.frame_id -> child(id)`` per marker, at the set's stamp."""
    ts = timestamp(markers.stamp_ns)
    return FrameTransforms(
        transforms=[
            _transform(markers.frame_id, child(m.id), m.T_frame_marker, m.quat, ts)
            for m in markers.markers
        ]
    )


def _plain(value: Any) -> Any:
    """``value`` with numpy scalars and arrays as Python values, non-finite floats as None."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def status_json(snapshot: dict[str, Any]) -> bytes:
    """The daemon's status as strict JSON for ``/retrocam/status``.

    Foxglove parses JSON messages as a browser does (``JSON.parse``), which refuses
    Python's ``NaN`` and ``Infinity``: one such value (a latency with no samples, a
    device's unreadable laser power) would make the whole snapshot unreadable in the
    Raw Messages panel. Non-finite numbers are sent as null, numpy numbers as numbers,
    anything else JSON has no type for as its text.
    """
    return json.dumps(_plain(snapshot), default=str, allow_nan=False).encode()
