"""The ``kinect2`` backend: Microsoft Kinect V2 through OpenNI2 and libfreenect2's OpenNI2 driver.

Needs the optional ``openni`` package (``pip install 'retrocam[kinect2]'``), the
OpenNI2 runtime (Debian/Ubuntu: ``libopenni2-0``) and, for a real Kinect,
libfreenect2 built with its OpenNI2 driver. The package and its ``options``
import without them; ``Kinect2Camera`` (``camera``) is imported on first use.

Modules: ``options``, ``runtime`` (finding and starting OpenNI2),
``calibration`` (iai_kinect2 files and typical values), ``streams`` (reading
threads), ``camera`` (the ``Camera``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from .options import Kinect2Options

if TYPE_CHECKING:
    from .camera import Kinect2Camera


def __getattr__(name: str) -> Any:
    # The camera imports the SDK: only on first use, so that ``.options`` (what a
    # configuration check needs) imports without it.
    if name == "Kinect2Camera":
        from .camera import Kinect2Camera

        return Kinect2Camera
    msg = f"module {__name__!r} has no attribute {name!r}"
    raise AttributeError(msg)


__all__ = ["Kinect2Camera", "Kinect2Options"]
