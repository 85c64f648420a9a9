"""Render planar markers into camera images by ray casting.

For every output pixel the renderer intersects that pixel's viewing ray with
the marker plane and samples the marker texture there. Rays come from the
camera model's own undistortion, so the result is exact for every distortion
model, and only the marker's bounding box is computed.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
from numpy.typing import NDArray

from ..camera_model import CameraModel
from ..geometry import Transform

#: Quiet zone around the black square, in modules (ArUco needs at least one).
QUIET_MODULES = 1


@dataclass(frozen=True, eq=False)
class MarkerTexture:
    """A marker image with a white quiet zone; texels are 0 (black bits) or 1 (white bits).

    Attributes:
        bits: float32 (N, N) texture.
        size_m: side of the black square in metres.
        total_m: side of the whole texture (square plus quiet zone) in metres.
    """

    bits: NDArray[np.float32]
    size_m: float
    total_m: float


@lru_cache(maxsize=64)
def marker_texture(
    dictionary_name: str, marker_id: int, size_m: float, texels_per_module: int = 8
) -> MarkerTexture:
    """The texture of marker ``marker_id`` of a predefined dictionary."""
    from ..dictionary import load_dictionary

    dictionary = load_dictionary(dictionary_name)
    modules = dictionary.markerSize + 2
    img = cv2.aruco.generateImageMarker(
        dictionary, marker_id, modules * texels_per_module, borderBits=1
    )
    pad = QUIET_MODULES * texels_per_module
    img = cv2.copyMakeBorder(img, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=255)
    bits = img.astype(np.float32) / 255.0
    total = size_m * (modules + 2 * QUIET_MODULES) / modules
    return MarkerTexture(bits, size_m, total)


class RayCaster:
    """Precomputed viewing rays of one camera model."""

    def __init__(self, camera: CameraModel) -> None:
        self.camera = camera
        u, v = np.meshgrid(
            np.arange(camera.width, dtype=np.float64), np.arange(camera.height, dtype=np.float64)
        )
        xy = camera.normalize(np.stack([u.ravel(), v.ravel()], axis=1))
        self.rays = np.concatenate([xy, np.ones((len(xy), 1))], axis=1).reshape(
            camera.height, camera.width, 3
        )

    def bbox(self, T_cam_marker: Transform, half_m: float) -> tuple[int, int, int, int] | None:
        """Pixel box ``(x0, y0, x1, y1)`` that holds the marker, or None when it is not visible."""
        corners = np.array(
            [[-half_m, half_m, 0], [half_m, half_m, 0], [half_m, -half_m, 0], [-half_m, -half_m, 0]]
        )
        # Sample the outline densely: under distortion straight edges bend outwards.
        edge = np.concatenate([np.linspace(corners[i], corners[(i + 1) % 4], 9) for i in range(4)])
        pts = T_cam_marker @ edge
        if np.any(pts[:, 2] <= 0.01):
            return None
        px = self.camera.project(pts)
        x0, y0 = np.floor(px.min(axis=0)).astype(int) - 2
        x1, y1 = np.ceil(px.max(axis=0)).astype(int) + 3
        x0, y0 = max(x0, 0), max(y0, 0)
        x1, y1 = min(x1, self.camera.width), min(y1, self.camera.height)
        if x0 >= x1 or y0 >= y1:
            return None
        return int(x0), int(y0), int(x1), int(y1)

    def marker_coverage(
        self, T_cam_marker: Transform, texture: MarkerTexture
    ) -> (
        tuple[
            tuple[int, int, int, int], NDArray[np.float32], NDArray[np.float32], NDArray[np.float32]
        ]
        | None
    ):
        """Where the marker lands: its box, texel values, coverage mask and depth inside the box.

        Returns None when the marker is outside the image or seen from behind.
        """
        half = texture.total_m / 2.0
        box = self.bbox(T_cam_marker, half)
        if box is None:
            return None
        x0, y0, x1, y1 = box
        rays = self.rays[y0:y1, x0:x1]
        n = T_cam_marker.R[:, 2]
        t = T_cam_marker.t
        if float(n @ t) >= 0:  # the printed face points away from the camera
            return None
        denom = rays @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = float(n @ t) / denom
        pts = rays * lam[..., None] - t
        local = pts @ T_cam_marker.R  # R^T (p - t), row-wise
        n_tex = texture.bits.shape[0]
        scale = n_tex / texture.total_m
        map_u = ((local[..., 0] + half) * scale - 0.5).astype(np.float32)
        map_v = ((half - local[..., 1]) * scale - 0.5).astype(np.float32)
        valid = (lam > 0) & np.isfinite(lam)
        map_u[~valid] = -10
        summed = _remap(texture.bits, map_u, map_v)
        mask = _remap(np.ones_like(texture.bits), map_u, map_v)
        # Both remaps use the same interpolation weights, so dividing by the coverage gives
        # the texel value without the texture's outer edge fading towards the border value.
        sampled = np.where(mask > 1e-6, summed / np.maximum(mask, 1e-6), 0.0).astype(np.float32)
        depth = (lam * rays[..., 2]).astype(np.float32)
        return box, sampled, mask.astype(np.float32), depth


def _remap(
    src: NDArray[np.float32], map_u: NDArray[np.float32], map_v: NDArray[np.float32]
) -> NDArray[np.float32]:
    out = cv2.remap(
        src, map_u, map_v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0
    )
    return np.asarray(out, dtype=np.float32)


def composite(
    canvas: NDArray[np.float32],
    box: tuple[int, int, int, int],
    value: NDArray[np.float32],
    mask: NDArray[np.float32],
) -> None:
    """Blend ``value`` over ``canvas`` inside ``box`` with coverage ``mask`` (in place)."""
    x0, y0, x1, y1 = box
    region = canvas[y0:y1, x0:x1]
    if region.ndim == 3:
        region[:] = region * (1 - mask[..., None]) + value[..., None] * mask[..., None]
    else:
        region[:] = region * (1 - mask) + value * mask
