"""The ``foxglove_msgs`` image annotation types, for a typestore that writes recordings.

rosbags' typestores hold the standard ROS 2 messages only; Foxglove's image
panel draws ``foxglove_msgs/msg/ImageAnnotations``. The definitions below are
those of the ``foxglove_msgs`` ROS 2 package (the field lists Foxglove
publishes for its schemas ``Point2``, ``Color``, ``CircleAnnotation``,
``PointsAnnotation``, ``TextAnnotation`` and ``ImageAnnotations``), written as
``.msg`` text so that rosbags embeds the full definition in every MCAP schema
record it writes: a reader needs no foxglove_msgs package to decode them.

Newer Foxglove SDKs add optional fields to ``ImageAnnotations`` (a common
``timestamp`` and ``metadata``). The ROS 2 package's three-field form is used
here; Foxglove decodes a ROS 2 recording by the schema it embeds, so either
form draws.

``writing_store()`` is a typestore of its own: registering these types in the
store shared with readers (``messages.typestore``) would make a reader take
them for the definitions of a foreign bag that carries another version.
"""

from __future__ import annotations

from functools import cache
from typing import Any

from rosbags.typesys import get_types_from_msg, get_typestore

POINT2 = "foxglove_msgs/msg/Point2"
COLOR = "foxglove_msgs/msg/Color"
CIRCLE_ANNOTATION = "foxglove_msgs/msg/CircleAnnotation"
POINTS_ANNOTATION = "foxglove_msgs/msg/PointsAnnotation"
TEXT_ANNOTATION = "foxglove_msgs/msg/TextAnnotation"
IMAGE_ANNOTATIONS = "foxglove_msgs/msg/ImageAnnotations"

#: ``PointsAnnotation.type`` values.
POINTS, LINE_LOOP, LINE_STRIP, LINE_LIST = 1, 2, 3, 4

#: Type name -> ``.msg`` text (comments left out; the fields are in Foxglove's order).
DEFINITIONS: dict[str, str] = {
    POINT2: "float64 x\nfloat64 y\n",
    COLOR: "float64 r\nfloat64 g\nfloat64 b\nfloat64 a\n",
    CIRCLE_ANNOTATION: (
        "builtin_interfaces/Time timestamp\n"
        "foxglove_msgs/Point2 position\n"
        "float64 diameter\n"
        "float64 thickness\n"
        "foxglove_msgs/Color fill_color\n"
        "foxglove_msgs/Color outline_color\n"
    ),
    POINTS_ANNOTATION: (
        "uint8 UNKNOWN=0\n"
        "uint8 POINTS=1\n"
        "uint8 LINE_LOOP=2\n"
        "uint8 LINE_STRIP=3\n"
        "uint8 LINE_LIST=4\n"
        "builtin_interfaces/Time timestamp\n"
        "uint8 type\n"
        "foxglove_msgs/Point2[] points\n"
        "foxglove_msgs/Color outline_color\n"
        "foxglove_msgs/Color[] outline_colors\n"
        "foxglove_msgs/Color fill_color\n"
        "float64 thickness\n"
    ),
    TEXT_ANNOTATION: (
        "builtin_interfaces/Time timestamp\n"
        "foxglove_msgs/Point2 position\n"
        "string text\n"
        "float64 font_size\n"
        "foxglove_msgs/Color text_color\n"
        "foxglove_msgs/Color background_color\n"
    ),
    IMAGE_ANNOTATIONS: (
        "foxglove_msgs/CircleAnnotation[] circles\n"
        "foxglove_msgs/PointsAnnotation[] points\n"
        "foxglove_msgs/TextAnnotation[] texts\n"
    ),
}


def register(store: Any) -> None:
    """Add the foxglove_msgs types to ``store`` (a rosbags ``Typestore``)."""
    types: dict[str, Any] = {}
    for name, text in DEFINITIONS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)


@cache
def writing_store() -> Any:
    """The ROS 2 typestore recordings are written with, plus the foxglove_msgs types."""
    from .messages import WRITE_STORE

    store = get_typestore(WRITE_STORE)
    register(store)
    return store
