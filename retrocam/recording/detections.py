"""A pair's detections as typed ROS 2 messages in a recording, beside its JSON.

The ``record`` output writes, per pair of camera ``front`` and at the pair's
log time (its host stamp, as every message of the pair):

- ``/tf`` (``tf2_msgs/TFMessage``): one transform per published marker, from
  the colour optical frame the recording's images are stamped with
  (``front_color_optical_frame``) to the marker's frame named as the live ROS 2
  output names it, ``<prefix>marker_<id>`` (``front_marker_7``; the prefix of a
  camera with its own ``frame_prefix`` when the daemon attached its frame
  tree). Written only for pairs with markers, as the live ``/tf``;
- ``/front/marker_poses`` (``geometry_msgs/PoseArray``) and
  ``/front/marker_visuals`` (``visualization_msgs/MarkerArray``), built by the
  ROS 2 output's own builders (``ros2/messages.py``, ``ros2/markers.py``), so a
  recording and a live subscriber see the same messages. Written for every
  pair, also without markers: an empty PoseArray says "none seen", and the
  MarkerArray's ``DELETEALL`` clears the last drawing;
- ``/front/color/annotations`` and ``/front/ir/annotations``
  (``foxglove_msgs/ImageAnnotations``, ``annotations.py``), stamped with their
  image's header stamp. Written for every pair (an empty one clears the panel).

Ground truth keeps its own topic and names (``/front/ground_truth``, children
``front/marker_<id>``): it is what the source knew, not a detection, and
replay reads it back by those names.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from ..ros2 import messages as ros2_messages
from ..ros2.markers import marker_array
from ..ros2.tf import marker_transforms
from ..view.overlay import pair_overlays
from .annotations import image_annotations
from .foxglove_msgs import IMAGE_ANNOTATIONS

if TYPE_CHECKING:
    from ..result import PairResult
    from .writer import RecordingWriter

TF_TOPIC = "/tf"


@dataclass(frozen=True)
class TypedDetections:
    """Which typed messages to write (all by default)."""

    tf: bool = True
    marker_topics: bool = True
    annotations: bool = True

    @property
    def any(self) -> bool:
        """True when any is wanted."""
        return self.tf or self.marker_topics or self.annotations


def write_detections(
    writer: RecordingWriter,
    result: PairResult,
    marker_frame: Callable[[int], str],
    what: TypedDetections = TypedDetections(),
) -> None:
    """Append ``result``'s typed messages (module docstring) to ``writer``.

    ``marker_frame(id)`` names a marker's TF frame. Markers with a NaN or
    infinite pose are left out of the pose messages, as the ROS 2 output leaves
    them out (``MarkerSet.dropped``); the annotations still show their corners.
    """
    pair = result.pair
    cam = pair.camera_name
    log_ns = pair.host_stamp_ns
    if what.tf or what.marker_topics:
        color_frame, _ = writer.frame_ids(cam)
        ms = ros2_messages.pair_markers(result, color_frame)
        if what.tf and ms.markers:
            writer.write_message(
                TF_TOPIC, ros2_messages.TF_MESSAGE, log_ns, marker_transforms(ms, marker_frame)
            )
        if what.marker_topics:
            writer.write_message(
                f"/{cam}/marker_poses",
                ros2_messages.POSE_ARRAY,
                log_ns,
                ros2_messages.pose_array(ms),
            )
            writer.write_message(
                f"/{cam}/marker_visuals",
                ros2_messages.MARKER_ARRAY,
                log_ns,
                marker_array(ms, cam),
            )
    if what.annotations:
        for overlay in pair_overlays(result):
            writer.write_message(
                f"/{cam}/{overlay.stream}/annotations",
                IMAGE_ANNOTATIONS,
                log_ns,
                image_annotations(overlay),
            )
