"""Which topics of a bag hold the colour and IR streams.

Presets name the topics other tools publish:

- ``retrocam``: ``/<camera>/color/image_raw`` and ``/<camera>/ir/image_raw``
  (this project's recordings);
- ``realsense``: realsense-ros, ``/camera/camera/color/image_raw`` and
  ``/camera/camera/infra1/image_rect_raw`` (ROS 2 wrapper 4.x; the older
  ``/camera/color/...`` namespace too);
- ``kinect2``: kinect2_bridge, ``/kinect2/hd/image_color`` and
  ``/kinect2/sd/image_ir`` (also ``_rect`` variants).

Each image topic may be raw or ``<topic>/compressed`` (image_transport). The
camera_info topic is the image topic's namespace plus ``/camera_info``.
With ``auto``, the first preset whose topics are all in the bag is used.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from ..errors import RecordingError

IMAGE_TYPES = {"sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"}


@dataclass(frozen=True)
class StreamTopics:
    """The image topic and camera_info topic of one stream."""

    image: str
    info: str | None


@dataclass(frozen=True)
class TopicSet:
    """The topics of one camera in a bag."""

    preset: str
    color: StreamTopics
    ir: StreamTopics


#: Candidate image topics per preset, most common first.
PRESETS: dict[str, tuple[tuple[str, str], ...]] = {
    "realsense": (
        ("/camera/camera/color/image_raw", "/camera/camera/infra1/image_rect_raw"),
        ("/camera/color/image_raw", "/camera/infra1/image_rect_raw"),
        ("/camera/camera/color/image_rect_raw", "/camera/camera/infra1/image_rect_raw"),
    ),
    "kinect2": (
        ("/kinect2/hd/image_color", "/kinect2/sd/image_ir"),
        ("/kinect2/hd/image_color_rect", "/kinect2/sd/image_ir_rect"),
        ("/kinect2/hd/image_color", "/kinect2/sd/image_ir_rect"),
    ),
}


def info_topic_for(image_topic: str) -> str:
    """``/ns/image_raw`` (or ``/ns/image_raw/compressed``) -> ``/ns/camera_info``."""
    topic = image_topic.removesuffix("/compressed").removesuffix("/compressedDepth")
    return topic.rsplit("/", 1)[0] + "/camera_info"


def _pick(topic: str, available: Mapping[str, str | None]) -> str | None:
    """``topic`` if the bag has it as an image, else its compressed variant, else None."""
    for candidate in (topic, f"{topic}/compressed", f"{topic}/compressedDepth"):
        if available.get(candidate) in IMAGE_TYPES:
            return candidate
    return None


def _stream(
    image: str, available: Mapping[str, str | None], info: str | None = None
) -> StreamTopics:
    info = info or info_topic_for(image)
    return StreamTopics(image, info if info in available else None)


def retrocam_cameras(available: Iterable[str]) -> list[str]:
    """Camera names recorded in a retrocam recording."""
    names = set()
    for topic in available:
        parts = topic.strip("/").split("/")
        if len(parts) >= 3 and parts[1] == "color" and parts[2] == "image_raw":
            names.add(parts[0])
    return sorted(names)


def resolve_topics(
    available: Mapping[str, str | None],
    preset: str = "auto",
    camera: str | None = None,
    color_topic: str | None = None,
    ir_topic: str | None = None,
    color_info_topic: str | None = None,
    ir_info_topic: str | None = None,
) -> TopicSet:
    """Find the colour and IR topics of one camera in a bag.

    Args:
        available: the bag's topics and their message types.
        preset: ``auto``, ``retrocam``, ``realsense`` or ``kinect2``.
        camera: which camera of a multi-camera retrocam recording.
        color_topic / ir_topic: explicit image topics (override the preset).
        color_info_topic / ir_info_topic: explicit camera_info topics.

    Raises:
        RecordingError: no topics fit, with the image topics the bag does have.
    """
    images = sorted(t for t, typ in available.items() if typ in IMAGE_TYPES)

    def missing(what: str) -> RecordingError:
        have = ", ".join(images) if images else "none"
        return RecordingError(f"{what}; image topics in this bag: {have}")

    if color_topic or ir_topic:
        if not (color_topic and ir_topic):
            raise missing("give both color_topic and ir_topic, or neither")
        for t in (color_topic, ir_topic):
            if available.get(t) not in IMAGE_TYPES:
                raise missing(f"topic {t!r} is not an image topic of this bag")
        return TopicSet(
            "explicit",
            _stream(color_topic, available, color_info_topic),
            _stream(ir_topic, available, ir_info_topic),
        )

    order = ["retrocam", *PRESETS] if preset == "auto" else [preset]
    for name in order:
        if name == "retrocam":
            found = _retrocam(available, camera)
            if found is not None:
                return found
            continue
        if name not in PRESETS:
            raise missing(f"unknown topic preset {name!r} (auto, retrocam, {', '.join(PRESETS)})")
        for color, ir in PRESETS[name]:
            c, i = _pick(color, available), _pick(ir, available)
            if c and i:
                return TopicSet(
                    name,
                    _stream(c, available, color_info_topic),
                    _stream(i, available, ir_info_topic),
                )
    raise missing(f"no colour + IR topics of preset {preset!r} found")


def _retrocam(available: Mapping[str, str | None], camera: str | None) -> TopicSet | None:
    cameras = [c for c in retrocam_cameras(available) if _pick(f"/{c}/ir/image_raw", available)]
    if not cameras:
        return None
    if camera is None:
        if len(cameras) > 1:
            msg = f"this recording holds cameras {', '.join(cameras)}; choose one with the camera option"
            raise RecordingError(msg)
        camera = cameras[0]
    if camera not in cameras:
        msg = f"camera {camera!r} is not in this recording (it holds {', '.join(cameras)})"
        raise RecordingError(msg)
    c = _pick(f"/{camera}/color/image_raw", available)
    i = _pick(f"/{camera}/ir/image_raw", available)
    assert c and i
    return TopicSet("retrocam", _stream(c, available), _stream(i, available))
