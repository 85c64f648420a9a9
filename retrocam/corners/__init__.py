"""Marker corners without the inward bias of a blurred image: the ``edges`` refinement.

- ``refine.py``: ``refine_edges``, the four edges of each marker's black square
  fitted to their halfway crossings, in undistorted pixels.
- ``edge_shift.py``: how far the camera and the print move edges towards black,
  measured on the markers' own bit boundaries, and undone.
- ``edge_kernels.py``, ``shift_kernels.py``, ``imaging_kernels.py``: their inner
  loops, compiled with numba (``jit.py``: the compiler and its cache;
  ``warm_up.py``: loading the kernel before the first pair).
- ``lens.py``: the camera model as the kernels take it; uint8 to linear light.
- ``pose_kernels.py``: not the refinement but what follows it per detection, in
  the same compiled module: the IPPE solutions' reprojection, the corner-noise
  prior and the covariances (``retrocam/pose_solutions.py`` calls it;
  ``pose_layout.py``: its parameters and flags, importable without numba).

Measured on real photos and renders in docs/performance-and-accuracy.md.
"""

from .edge_shift import measure_black_shrink_px
from .lens import Lens, linear_lut
from .refine import COLOR_GAMMA, PROFILES_PER_EDGE, refine_edges

__all__ = [
    "COLOR_GAMMA",
    "PROFILES_PER_EDGE",
    "Lens",
    "linear_lut",
    "measure_black_shrink_px",
    "refine_edges",
]
