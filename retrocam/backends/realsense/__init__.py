"""The ``realsense`` backend: Intel RealSense D4xx cameras and their SDK recordings.

Needs the optional ``pyrealsense2`` SDK (``pip install 'retrocam[realsense]'``);
importing this package without it raises ``ImportError``, which the registry
turns into an install hint.

Modules: ``options`` (what a configuration may say), ``profiles`` (stream
modes), ``calibration`` (intrinsics and extrinsics), ``emitter`` (the IR
projector), ``device`` (finding, resetting and watching devices), ``camera``
(the ``Camera`` itself).
"""

from .camera import RealSenseCamera
from .options import RealSenseOptions, StreamMode

__all__ = ["RealSenseCamera", "RealSenseOptions", "StreamMode"]
