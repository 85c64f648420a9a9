"""The ``kinect2`` backend: Microsoft Kinect V2 through OpenNI2 and libfreenect2's OpenNI2 driver.

Needs the optional ``openni`` package (``pip install 'retrocam[kinect2]'``), the
OpenNI2 runtime (Debian/Ubuntu: ``libopenni2-0``) and, for a real Kinect,
libfreenect2 built with its OpenNI2 driver.

Modules: ``options``, ``runtime`` (finding and starting OpenNI2),
``calibration`` (iai_kinect2 files and typical values), ``streams`` (reading
threads), ``camera`` (the ``Camera``).
"""

from .camera import Kinect2Camera
from .options import Kinect2Options

__all__ = ["Kinect2Camera", "Kinect2Options"]
