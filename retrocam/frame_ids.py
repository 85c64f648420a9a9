"""The names of a camera's coordinate frames (ROS ``header.frame_id`` and TF), in one place.

The rule follows realsense-ros, with the camera's name where realsense-ros has
its ``camera_name`` (default ``camera``):

- ``<camera>_link``: the camera body, what a robot's TF attaches the camera to;
- ``<camera>_<stream>_frame``: a stream's sensor, in the body's axes (x forward, z up);
- ``<camera>_<stream>_optical_frame``: the same sensor in the optical convention
  (x right, y down, z forward); images, camera info and marker poses are stamped
  with this one.

Inside retrocam the streams are called ``color`` and ``ir`` (``STREAMS``), for
every backend, so a camera named ``front`` stamps its images
``front_color_optical_frame`` and ``front_ir_optical_frame``. Recordings and
subscribers depend on these names: change them only here, and only on purpose.
(realsense-ros calls its first infrared stream ``infra1``; retrocam keeps ``ir``
for both camera kinds.)

There is no separate frame prefix: a camera's name is its prefix, so a
configurable prefix per camera comes from naming the camera.
"""

from __future__ import annotations

from typing import Literal

#: The stream names retrocam uses in frame ids.
Stream = Literal["color", "ir"]
STREAMS: tuple[Stream, ...] = ("color", "ir")


def _stream(stream: str) -> str:
    if stream not in STREAMS:
        msg = f"unknown stream {stream!r}: frame ids are made for {' and '.join(STREAMS)}"
        raise ValueError(msg)
    return stream


def optical_frame(camera: str, stream: str) -> str:
    """``<camera>_<stream>_optical_frame``: the frame a stream's images and poses are stamped in."""
    return f"{camera}_{_stream(stream)}_optical_frame"


def body_frame(camera: str, stream: str) -> str:
    """``<camera>_<stream>_frame``: a stream's sensor frame in the camera body's axes."""
    return f"{camera}_{_stream(stream)}_frame"


def link_frame(camera: str) -> str:
    """``<camera>_link``: the camera body's frame."""
    return f"{camera}_link"
