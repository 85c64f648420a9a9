"""Predicted markers' corners in a stream's image, with their pixel covariances, compiled.

The search in regions of interest (``retrocam/search/roi.py``) places every
predicted marker in each stream's image before it looks: its four corners, and
how uncertain each is in pixels, from the prediction's 6x6 covariance (and the
covariance of the motion the marker has shown) through the Jacobian of the
projection. The Jacobian is numerical: each corner projected at the pose and at
six perturbed poses (a step along each axis, a turn about each), through the
lens as OpenCV's ``projectPoints`` maps it (``from_normalised``).

``projected_corners_numpy`` in ``roi.py`` is the same in numpy, kept for lenses
with more than 8 coefficients; ``tests/test_projection_kernel.py`` holds the two
to each other. Why compiled: a pair's two or three markers are arrays of a few
dozen numbers, on which numpy's 25 calls cost 140 us a stream; this loop takes
a few.
"""

from __future__ import annotations

import numpy as np

from .imaging_kernels import from_normalised
from .jit import jit


@jit
def project_markers(  # type: ignore[no-untyped-def]
    obj,
    R,
    t,
    R_sc,
    t_sc,
    rot_steps,
    steps,
    cov,
    K,
    D,
    lens,
    min_z,
    px,
    cov_px,
    behind,
):
    """Fill ``px`` (n, 4, 2), ``cov_px`` (2n, 4, 2, 2) and ``behind`` (n,) for n markers.

    ``obj`` (n, 4, 3): each marker's corners in its own frame; ``R`` (n, 3, 3) and
    ``t`` (n, 3): its pose in the colour frame; ``R_sc``, ``t_sc``: the stream's pose
    of the colour frame; ``rot_steps`` (3, 3, 3) the three perturbing turns and
    ``steps`` (6,) the six steps' sizes; ``cov`` (2n, 6, 6): the markers' covariances,
    then their motion covariances. ``behind[m]`` is 1 when a corner of marker ``m``, at
    its pose or a perturbed one, lies nearer than ``min_z`` to the camera plane: its
    ``px`` and ``cov_px`` are then left as they were.
    """
    n = obj.shape[0]
    local = np.empty((4, 3))
    moved = np.empty(3)
    uv = np.empty((7, 4, 2))
    J = np.empty((4, 2, 6))
    for m in range(n):
        for c in range(4):
            for i in range(3):
                local[c, i] = R[m, i, 0] * obj[m, c, 0] + R[m, i, 1] * obj[m, c, 1]
                local[c, i] += R[m, i, 2] * obj[m, c, 2]
        front = True
        for k in range(7):
            for c in range(4):
                if k == 0 or k > 3:
                    for i in range(3):
                        if k == 0:
                            moved[i] = local[c, i]
                        else:
                            S = rot_steps[k - 4]
                            moved[i] = S[i, 0] * local[c, 0] + S[i, 1] * local[c, 1]
                            moved[i] += S[i, 2] * local[c, 2]
                else:
                    for i in range(3):
                        moved[i] = local[c, i]
                    moved[k - 1] += steps[k - 1]
                px0 = moved[0] + t[m, 0]
                py0 = moved[1] + t[m, 1]
                pz0 = moved[2] + t[m, 2]
                x = R_sc[0, 0] * px0 + R_sc[0, 1] * py0 + R_sc[0, 2] * pz0 + t_sc[0]
                y = R_sc[1, 0] * px0 + R_sc[1, 1] * py0 + R_sc[1, 2] * pz0 + t_sc[1]
                z = R_sc[2, 0] * px0 + R_sc[2, 1] * py0 + R_sc[2, 2] * pz0 + t_sc[2]
                if z < min_z:
                    front = False
                    break
                u, v = from_normalised(x / z, y / z, K, D, lens)
                uv[k, c, 0] = u
                uv[k, c, 1] = v
            if not front:
                break
        behind[m] = 0 if front else 1
        if not front:
            continue
        for c in range(4):
            px[m, c, 0] = uv[0, c, 0]
            px[m, c, 1] = uv[0, c, 1]
            for i in range(2):
                for k in range(6):
                    J[c, i, k] = (uv[k + 1, c, i] - uv[0, c, i]) / steps[k]
        for which in (m, n + m):
            C = cov[which]
            for c in range(4):
                for i in range(2):
                    for j in range(i, 2):
                        total = 0.0
                        for a in range(6):
                            row = 0.0
                            for b in range(6):
                                row += C[a, b] * J[c, j, b]
                            total += J[c, i, a] * row
                        cov_px[which, c, i, j] = total
                        cov_px[which, c, j, i] = total
