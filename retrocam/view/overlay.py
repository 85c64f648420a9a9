"""What to draw on a pair's two images: one description shared by every viewer.

``pair_overlays(result)`` turns a ``PairResult`` into an ``ImageOverlay`` per
stream, in that image's own pixel frame:

- the corners each stream's detector found (a polygon, top-left first,
  clockwise), with the marker's id;
- the published (fused) pose's axes projected into the image through the
  stream's own intrinsics (the IR image through ``T_color_ir``): red x, green
  y, blue z, each half the marker's side long, so a viewer sees where the pose
  lands even in the stream that did not detect the marker;
- a line of state: whether the IR projector lit the IR frame, whether the IR
  detection was skipped for it, and how the IR image shown was made from the
  raw one (``PairResult.ir_seen_as``).

The live Foxglove view turns overlays into ``ImageAnnotations``, recordings
into ``foxglove_msgs/ImageAnnotations``, and ``retrocam view`` draws them with
OpenCV. None of them computes geometry of its own, so what they show agrees.

Pixel convention: OpenCV's, as the detector reports corners: the centre of
the top-left pixel is (0, 0). Foxglove's image annotations put the origin at
the top-left corner of the top-left pixel (its ``PointsAnnotation`` schema),
so ``foxglove_pixels`` adds half a pixel.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

from ..geometry import FloatArray, Transform
from ..small_arrays import norm

if TYPE_CHECKING:
    from ..camera_model import CameraModel
    from ..detect import Detection
    from ..fuse import MarkerPose
    from ..result import PairResult

Stream = Literal["color", "ir"]

#: Colours (RGB, 0..1) viewers use: the detected outline, and the axes x, y, z.
OUTLINE_RGB = (0.0, 1.0, 0.0)
AXIS_RGB = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.3, 1.0))
#: The outline of a marker that was detected but not published (filtered out, no pose).
UNPUBLISHED_RGB = (1.0, 0.6, 0.0)


@dataclass(frozen=True, eq=False)
class MarkerOverlay:
    """One marker in one image.

    Attributes:
        id: marker id.
        corners_px: (4, 2) the corners this stream's detector found, or None when
            this stream did not detect it (the axes may still be drawn).
        axes_px: (4, 2) the projected origin and the ends of the x, y and z axes of
            the published pose, or None (no pose, or behind the camera).
        published: the marker is among the pair's fused poses.
        sources: the streams the published pose came from (``color``, ``ir``).
        distance_m: the published pose's distance from the colour camera.
    """

    id: int
    corners_px: FloatArray | None
    axes_px: FloatArray | None
    published: bool
    sources: tuple[str, ...] = ()
    distance_m: float | None = None

    @property
    def label(self) -> str:
        """The id, and the distance when the pose is known: ``7 · 1.23 m``."""
        if self.distance_m is None:
            return str(self.id)
        return f"{self.id} · {self.distance_m:.2f} m"

    @property
    def anchor_px(self) -> FloatArray:
        """Where the label goes: the detected top-left corner, else the projected origin."""
        if self.corners_px is not None:
            return self.corners_px[0]
        assert self.axes_px is not None
        return self.axes_px[0]


@dataclass(frozen=True, eq=False)
class ImageOverlay:
    """Everything drawn on one image of a pair.

    Attributes:
        stream: ``color`` or ``ir``.
        width, height: the image's size in pixels.
        markers: one entry per marker detected in this image or published for the pair.
        state: a short line on the image's state (``emitter on · IR detection skipped ·
            percentile 1-99.99 %``), empty when there is nothing to say.
        stamp_ns: the image's capture time on the host clock (its header stamp).
    """

    stream: Stream
    width: int
    height: int
    markers: tuple[MarkerOverlay, ...]
    state: str
    stamp_ns: int


def axis_points(size_m: float) -> FloatArray:
    """The marker-frame origin and the ends of its x, y, z axes, each half the side long."""
    half = 0.5 * float(size_m)
    return np.array([[0.0, 0.0, 0.0], [half, 0.0, 0.0], [0.0, half, 0.0], [0.0, 0.0, half]])


#: How far past the image's corners (as a factor of their angle's tangent) a projected
#: point may lie. A lens model is fitted inside the image only: beyond it the distortion
#: polynomial folds back (a Kinect V2 colour model maps a point 71 degrees right of the
#: axis to the far left of the image), and a line to it would cross the image.
VIEW_MARGIN = 1.25


def view_radius(model: CameraModel) -> float:
    """The largest undistorted normalised radius (``hypot(x, y) / z``) of the image's
    corners: how far off the optical axis the model's image reaches."""
    w, h = model.width - 1, model.height - 1
    corners = np.array([[0.0, 0.0], [w, 0.0], [0.0, h], [w, h]])
    return float(np.max(np.hypot(*model.normalize(corners).T)))


def project_axes(T_cam_marker: Transform, size_m: float, model: CameraModel) -> FloatArray | None:
    """Pixels of ``axis_points`` under the pose; None when a point lies behind the camera
    or more than ``VIEW_MARGIN`` past the image's corners (projecting it would draw a
    line across the image), or the result is not finite."""
    pts = np.asarray(T_cam_marker @ axis_points(size_m), dtype=np.float64)
    if not np.all(np.isfinite(pts)) or np.any(pts[:, 2] <= 1e-6):
        return None
    if np.any(np.hypot(pts[:, 0], pts[:, 1]) / pts[:, 2] > VIEW_MARGIN * view_radius(model)):
        return None
    px = model.project(pts)
    return px if np.all(np.isfinite(px)) else None


def _size_of(marker: MarkerPose) -> float | None:
    for sp in (marker.color, marker.ir):
        if sp is not None and sp.detection.size_m is not None:
            return float(sp.detection.size_m)
    return None


def _state(result: PairResult, stream: Stream) -> str:
    if stream == "color":
        return ""
    parts = []
    lit = result.pair.emitter_on
    if lit is not None:
        parts.append("emitter on" if lit else "emitter off")
    if result.ir_skipped:
        parts.append("IR detection skipped")
    if result.ir_seen_as:
        parts.append(result.ir_seen_as)
    return " · ".join(parts)


def image_overlay(result: PairResult, stream: Stream) -> ImageOverlay:
    """The overlay of one image of ``result``; see the module docstring."""
    pair = result.pair
    frame = pair.color if stream == "color" else pair.ir
    model = frame.model
    T_stream_color = Transform() if stream == "color" else pair.T_color_ir.inverse()
    detections: dict[int, Detection] = {
        d.id: d for d in (result.color if stream == "color" else result.ir)
    }
    out: list[MarkerOverlay] = []
    published = {m.id: m for m in result.markers}
    for mid in sorted(set(detections) | set(published)):
        det = detections.get(mid)
        corners = None if det is None else np.asarray(det.corners_px, dtype=np.float64)
        marker = published.get(mid)
        axes = None
        distance = None
        sources: tuple[str, ...] = ()
        if marker is not None:
            sources = tuple(marker.sources)
            T = marker.T_color_marker
            if np.all(np.isfinite(T.t)):
                distance = norm(T.t)
            size = _size_of(marker)
            if size is not None and model is not None:
                axes = project_axes(T_stream_color @ T, size, model)
        if corners is None and axes is None:
            continue
        out.append(MarkerOverlay(mid, corners, axes, marker is not None, sources, distance))
    height, width = frame.image.shape[:2]
    header_ns = pair.host_stamp_ns + (frame.stamp_ns - pair.color.stamp_ns)
    return ImageOverlay(
        stream, int(width), int(height), tuple(out), _state(result, stream), header_ns
    )


def pair_overlays(result: PairResult) -> tuple[ImageOverlay, ImageOverlay]:
    """The colour and the IR overlay of ``result``."""
    return image_overlay(result, "color"), image_overlay(result, "ir")


def foxglove_pixels(px: FloatArray) -> FloatArray:
    """OpenCV pixel coordinates (centre of the top-left pixel at 0, 0) as Foxglove's image
    annotations place them (the top-left pixel's top-left corner at 0, 0)."""
    return np.asarray(px, dtype=np.float64) + 0.5
