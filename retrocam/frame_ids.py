"""The names of a camera's coordinate frames (ROS ``header.frame_id`` and TF), in one place.

The rule follows realsense-ros, with a per-camera *frame prefix* where
realsense-ros has its ``camera_name`` (default ``camera``). The prefix is the
camera's configured ``frame_prefix``, by default ``<camera name>_``:

- ``<prefix>link``: the camera body, what a robot's TF attaches the camera to
  (its ``mount``); in retrocam it sits at the colour sensor (see ``robot/frames.py``);
- ``<prefix><stream>_frame``: a stream's sensor, in the body's axes (x forward, z up);
- ``<prefix><stream>_optical_frame``: the same sensor in the optical convention
  (x right, y down, z forward); images, camera info and marker poses are stamped
  with this one;
- ``<prefix>marker_<id>``: a marker seen by that camera, as a TF child frame.

Inside retrocam the streams are called ``color`` and ``ir`` (``STREAMS``), for
every backend, so a camera named ``front`` stamps its images
``front_color_optical_frame`` and ``front_ir_optical_frame``. Recordings and
subscribers depend on these names: change them only here, and only on purpose.
(realsense-ros calls its first infrared stream ``infra1``; retrocam keeps ``ir``
for both camera kinds.)

The functions take the camera's name and an optional ``prefix``; without one
the default prefix applies, so ``optical_frame("front", "color")`` is the name
every backend stamps its images with.

A frame id must be valid for ROS's tf2: ``frame_id_problem`` tells why one is
not (a leading slash, white space, an empty name).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

#: The stream names retrocam uses in frame ids.
Stream = Literal["color", "ir"]
STREAMS: tuple[Stream, ...] = ("color", "ir")

#: What tf2 accepts without a warning and what every ROS tool prints unquoted:
#: letters, digits, ``_``, ``-``, ``.`` and inner ``/``, starting with a letter or ``_``.
_FRAME_ID = re.compile(r"[A-Za-z_][A-Za-z0-9_./-]*")


def _stream(stream: str) -> str:
    if stream not in STREAMS:
        msg = f"unknown stream {stream!r}: frame ids are made for {' and '.join(STREAMS)}"
        raise ValueError(msg)
    return stream


def default_prefix(camera: str) -> str:
    """``<camera>_``: the frame prefix of a camera that sets none."""
    return f"{camera}_"


def _prefix(camera: str, prefix: str | None) -> str:
    return default_prefix(camera) if prefix is None else prefix


def optical_frame(camera: str, stream: str, prefix: str | None = None) -> str:
    """``<prefix><stream>_optical_frame``: the frame a stream's images and poses are stamped in."""
    return f"{_prefix(camera, prefix)}{_stream(stream)}_optical_frame"


def body_frame(camera: str, stream: str, prefix: str | None = None) -> str:
    """``<prefix><stream>_frame``: a stream's sensor frame in the camera body's axes."""
    return f"{_prefix(camera, prefix)}{_stream(stream)}_frame"


def link_frame(camera: str, prefix: str | None = None) -> str:
    """``<prefix>link``: the camera body's frame."""
    return f"{_prefix(camera, prefix)}link"


def marker_frame(camera: str, marker_id: int, prefix: str | None = None) -> str:
    """``<prefix>marker_<id>``: a marker as this camera sees it (a TF child frame)."""
    return f"{_prefix(camera, prefix)}marker_{int(marker_id)}"


def frame_id_problem(frame_id: object) -> str | None:
    """Why ``frame_id`` is not a valid ROS frame id, or None when it is."""
    if not isinstance(frame_id, str) or not frame_id:
        return "a frame id is a non-empty string"
    if frame_id.startswith("/"):
        return f"{frame_id!r}: a frame id has no leading slash (tf2 rejects it)"
    if any(c.isspace() for c in frame_id):
        return f"{frame_id!r}: a frame id has no spaces"
    if not _FRAME_ID.fullmatch(frame_id):
        return (
            f"{frame_id!r}: a frame id has letters, digits, '_', '-', '.' and '/' and starts "
            "with a letter or '_'"
        )
    return None


@dataclass(frozen=True)
class CameraFrames:
    """Every frame id of one camera (see the module docstring)."""

    camera: str
    prefix: str

    @classmethod
    def of(cls, camera: str, prefix: str | None = None) -> CameraFrames:
        """The frames of ``camera`` with ``prefix`` (None: the default ``<camera>_``)."""
        return cls(camera, _prefix(camera, prefix))

    @property
    def link(self) -> str:
        """``<prefix>link``."""
        return link_frame(self.camera, self.prefix)

    @property
    def color_frame(self) -> str:
        """``<prefix>color_frame``."""
        return body_frame(self.camera, "color", self.prefix)

    @property
    def color_optical(self) -> str:
        """``<prefix>color_optical_frame``."""
        return optical_frame(self.camera, "color", self.prefix)

    @property
    def ir_frame(self) -> str:
        """``<prefix>ir_frame``."""
        return body_frame(self.camera, "ir", self.prefix)

    @property
    def ir_optical(self) -> str:
        """``<prefix>ir_optical_frame``."""
        return optical_frame(self.camera, "ir", self.prefix)

    def marker(self, marker_id: int) -> str:
        """``<prefix>marker_<id>``."""
        return marker_frame(self.camera, marker_id, self.prefix)

    def fixed(self) -> tuple[str, ...]:
        """The camera's five fixed frames (link, and each stream's body and optical frame)."""
        return (self.link, self.color_frame, self.color_optical, self.ir_frame, self.ir_optical)
