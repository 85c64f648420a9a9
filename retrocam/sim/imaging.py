"""Turn a scene into sensor images: background, marker shading, blur, noise, projector dots.

Shading is deliberately simple (fixed reflectances, no material physics):

- colour: white bits 0.82, black bits 0.06 of full scale, over a static
  cluttered background; Gaussian blur sigma 0.6 px; noise sigma 2 DN.
- IR 8-bit (D435): ambient-lit background 0.35, white bits 0.85, black 0.08;
  with the projector on, a fixed pattern of 1-2 px dots (one per 40 px^2, each
  peaking at +0.35) lies on top; noise 3 DN.
- IR 16-bit (Kinect V2): amplitude falls with distance squared: white bits
  20000 * (1 m / z)^2 (so they saturate at 65535 closer than 0.55 m), black bits
  100 + 300 * (1 m / z)^2, background about 600; noise sigma 3 counts + 1% of the value.
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np
from numpy.typing import NDArray

from ..camera_model import CameraModel
from ..frames import MarkerTruth
from ..geometry import Transform
from .render import RayCaster, composite, marker_texture
from .sensors import SensorPreset


@lru_cache(maxsize=8)
def _raycaster(key: str, camera: CameraModel) -> RayCaster:
    return RayCaster(camera)


def caster(camera: CameraModel) -> RayCaster:
    key = f"{camera!r}{camera.D.tobytes().hex()}"
    return _raycaster(key, camera)


def blur(image: NDArray[np.float32], sigma: float) -> NDArray[np.float32]:
    return np.asarray(cv2.GaussianBlur(image, (0, 0), sigma), dtype=np.float32)


@lru_cache(maxsize=8)
def background(width: int, height: int, channels: int, seed: int) -> NDArray[np.float32]:
    rng = np.random.default_rng(seed)
    rows = np.linspace(0.55, 0.3, height, dtype=np.float32)[:, None]
    base = np.repeat(rows, width, axis=1)
    img = np.repeat(base[..., None], channels, axis=2) if channels > 1 else base[..., None].copy()
    for _ in range(14):
        w, h = (
            int(rng.integers(width // 20, width // 5)),
            int(rng.integers(height // 20, height // 4)),
        )
        x, y = int(rng.integers(0, width - w)), int(rng.integers(0, height - h))
        colour = rng.uniform(0.15, 0.75, size=channels).astype(np.float32)
        img[y : y + h, x : x + w] = colour
    img = blur(img, 1.5)
    return img.reshape(height, width, channels) if channels > 1 else img.reshape(height, width)


@lru_cache(maxsize=4)
def dot_pattern(width: int, height: int, seed: int) -> NDArray[np.float32]:
    rng = np.random.default_rng(seed + 1000)
    dots = np.zeros((height, width), np.float32)
    n = width * height // 40
    xs, ys = rng.integers(0, width, n), rng.integers(0, height, n)
    dots[ys, xs] = 1.0
    # A blurred delta peaks at 1 / (2 pi sigma^2); scale so a lone dot peaks at 1.
    sigma = 0.7
    dots = blur(dots, sigma) * np.float32(2 * np.pi * sigma**2)
    return np.minimum(dots, 1.0)


def texels_per_module(camera: CameraModel, T_cam_marker: Transform, m: MarkerTruth) -> int:
    """Texture resolution for a marker: never more texels than image pixels per module.

    Bilinear sampling is exact for edges when the texture is magnified; when it is
    minified it point-samples and aliases (0.1 px centroid errors were measured),
    so the texture is chosen as coarse as the marker is small in the image.
    """
    z = max(float(T_cam_marker.t[2]), 0.05)
    module_px = camera.fx * m.size_m / z / 6.0  # 4x4 bits + border: the smallest common layout
    return int(np.clip(np.floor(module_px), 1, 16))


def _markers_in(
    canvas: NDArray[np.float32],
    camera: CameraModel,
    T_cam_color: Transform,
    truth: tuple[MarkerTruth, ...],
    dictionary: str,
    shade: str,
) -> None:
    ray_caster = caster(camera)
    placed = [(T_cam_color @ m.T_color_marker, m) for m in truth]
    for T_cam_marker, m in sorted(placed, key=lambda p: -float(p[0].t[2])):
        texture = marker_texture(
            dictionary, m.id, m.size_m, texels_per_module(camera, T_cam_marker, m)
        )
        hit = ray_caster.marker_coverage(T_cam_marker, texture)
        if hit is None:
            continue
        box, bits, mask, depth = hit
        if shade == "color":
            value = 0.06 + (0.82 - 0.06) * bits
        elif shade == "ir8":
            value = 0.08 + (0.85 - 0.08) * bits
        else:  # ir16 amplitude, distance-squared fall-off
            inv2 = 1.0 / np.maximum(depth, 0.05) ** 2
            value = (100.0 + 300.0 * inv2) * (1 - bits) + (20000.0 * inv2) * bits
        composite(canvas, box, value.astype(np.float32), mask)


def render_color(
    preset: SensorPreset,
    truth: tuple[MarkerTruth, ...],
    dictionary: str,
    rng: np.random.Generator,
    seed: int = 0,
) -> NDArray[np.uint8]:
    """The colour image (BGR uint8) of the markers in ``truth``."""
    cam = preset.color
    canvas = background(cam.width, cam.height, 3, seed).copy()
    _markers_in(canvas, cam, Transform(), truth, dictionary, "color")
    canvas = blur(canvas, 0.6)
    noise = rng.normal(0.0, 2.0 / 255.0, size=canvas.shape).astype(np.float32)
    return np.clip((canvas + noise) * 255.0 + 0.5, 0, 255).astype(np.uint8)


def render_ir(
    preset: SensorPreset,
    truth: tuple[MarkerTruth, ...],
    dictionary: str,
    rng: np.random.Generator,
    emitter_on: bool = False,
    seed: int = 0,
) -> NDArray[np.uint8] | NDArray[np.uint16]:
    """The IR image (uint8 for an ambient-lit sensor, uint16 for time of flight)."""
    cam = preset.ir
    T_ir_color = preset.T_color_ir.inverse()
    if preset.ir_dtype == np.uint16:
        canvas = np.full((cam.height, cam.width), 600.0, np.float32)
        canvas *= background(cam.width, cam.height, 1, seed) * 1.6 + 0.2
        _markers_in(canvas, cam, T_ir_color, truth, dictionary, "ir16")
        canvas = blur(canvas, 0.5)
        noise = rng.normal(0.0, 1.0, size=canvas.shape).astype(np.float32) * (3.0 + 0.01 * canvas)
        return np.clip(canvas + noise, 0, 65535).astype(np.uint16)
    canvas = background(cam.width, cam.height, 1, seed) * 0.2 + 0.25
    _markers_in(canvas, cam, T_ir_color, truth, dictionary, "ir8")
    if emitter_on:
        canvas = canvas + 0.35 * dot_pattern(cam.width, cam.height, seed)
    canvas = blur(canvas, 0.5)
    noise = rng.normal(0.0, 3.0 / 255.0, size=canvas.shape).astype(np.float32)
    return np.clip((canvas + noise) * 255.0 + 0.5, 0, 255).astype(np.uint8)
