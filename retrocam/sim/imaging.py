"""Turn a scene into sensor images: background, marker shading, lens, noise, encoding, projector dots.

Shading is deliberately simple (fixed reflectances, no material physics):

- colour: white bits 0.82, black bits 0.06 of full scale (linear light),
  over a static cluttered background.
- IR 8-bit (D435): ambient-lit background 0.35, white bits 0.85, black 0.08;
  with the projector on, a fixed pattern of 1-2 px dots (one per 40 px^2, each
  peaking at +0.35) lies on top.
- IR 16-bit (Kinect V2): amplitude falls with distance squared: white bits
  20000 * (1 m / z)^2 (so they saturate at 65535 closer than 0.55 m), black bits
  100 + 300 * (1 m / z)^2, background about 600; noise sigma 3 counts + 1% of the value.

The optics (``Optics``, one per stream kind) are what moves corners: a lens
blurs every edge, and corner refinements that assume a sharp image place
corners inside the square. Each image is rendered at pixel centres, then:

1. the lens: a Gaussian point-spread function of ``psf_sigma_px``, widened by
   the pixel's own area (a 1 px box, variance 1/12 px^2);
2. sensor noise, in linear light (``noise_dn`` grey levels, plus shot noise of
   ``shot_dn`` grey levels at full scale);
3. the encoding: colour cameras deliver gamma-encoded (sRGB-like, ``gamma``
   2.2) JPEG images (``jpeg_quality``); IR arrives linear and uncompressed.

The colour PSF is set so that OpenCV's SUBPIX refinement shows the same
inward bias on renders of the size of the real ChArUco photos in
tests/data/charuco_real (a 32 px marker) as it shows on the photos
(bench/corner_accuracy.py prints both). IR PSFs are of the same order: a
fixed-focus lens on a 3 um (D435) or 10 um (Kinect) pixel.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
from numpy.typing import NDArray

from ..camera_model import CameraModel
from ..frames import MarkerTruth
from ..geometry import Transform
from .render import RayCaster, composite, marker_texture
from .sensors import SensorPreset

_CASTERS: dict[tuple[object, ...], RayCaster] = {}
_CASTERS_KEPT = 8


def caster(camera: CameraModel) -> RayCaster:
    """The ray caster of ``camera``, built once per distinct model.

    Keyed on the model's values, not its identity: sensor presets build new (equal)
    models on every call, and building a caster undistorts every pixel of the image.
    """
    key = (
        camera.width,
        camera.height,
        camera.distortion_model,
        camera.K.tobytes(),
        camera.D.tobytes(),
    )
    found = _CASTERS.get(key)
    if found is None:
        if len(_CASTERS) >= _CASTERS_KEPT:
            del _CASTERS[next(iter(_CASTERS))]
        found = _CASTERS[key] = RayCaster(camera)
    return found


@dataclass(frozen=True)
class Optics:
    """Lens, sensor and encoding of one stream kind (see the module docstring).

    Attributes:
        psf_sigma_px: standard deviation of the lens's point-spread function, px.
        noise_dn: read noise, grey levels of the 8-bit output (counts for 16-bit).
        shot_dn: shot noise at full scale, in the same units; it grows as the
            square root of the signal.
        gamma: the output encoding ``v ** (1 / gamma)``; 1 is linear.
        jpeg_quality: JPEG quality of the delivered image, 0 for none.
    """

    psf_sigma_px: float
    noise_dn: float
    shot_dn: float = 0.0
    gamma: float = 1.0
    jpeg_quality: int = 0


#: Colour: a phone-grade lens, sRGB-like encoding, JPEG.
COLOR_OPTICS = Optics(psf_sigma_px=0.4, noise_dn=1.5, shot_dn=2.0, gamma=2.2, jpeg_quality=90)
#: D435 IR: global-shutter imager behind a fixed-focus lens; linear 8-bit.
D435_IR_OPTICS = Optics(psf_sigma_px=0.5, noise_dn=2.0, shot_dn=2.0)
#: Kinect V2 IR: time-of-flight amplitude, 10 um pixels; linear 16-bit (noise set in render_ir).
KINECT_IR_OPTICS = Optics(psf_sigma_px=0.6, noise_dn=0.0)


def blur(image: NDArray[np.float32], sigma: float) -> NDArray[np.float32]:
    return np.asarray(cv2.GaussianBlur(image, (0, 0), sigma), dtype=np.float32)


def lens(image: NDArray[np.float32], optics: Optics) -> NDArray[np.float32]:
    """``image`` seen through the lens and integrated over each pixel's area."""
    return blur(image, float(np.sqrt(optics.psf_sigma_px**2 + 1.0 / 12.0)))


def deliver_u8(
    unit: NDArray[np.float32], optics: Optics, rng: np.random.Generator
) -> NDArray[np.uint8]:
    """Noise, encoding and compression of a linear image in 0..1: what the camera delivers."""
    # In float32 and in place: a 1920x1080 colour frame is 6.2 million values, and each
    # temporary costs about as much as the arithmetic. The gamma encoding is OpenCV's pow,
    # a tenth of numpy's time; it differs from numpy's in the last bit of about one value in
    # five, which moves about one pixel in 600 000 by one step. The noise is drawn as
    # doubles, as it always was: drawing float32 directly would be a third faster but
    # would change every simulated image a seed gives.
    sigma = np.clip(unit, 0.0, 1.0)
    np.sqrt(sigma, out=sigma)
    sigma *= np.float32(optics.shot_dn / 255.0)
    sigma += np.float32(optics.noise_dn / 255.0)
    noisy = rng.normal(0.0, 1.0, size=unit.shape).astype(np.float32)
    noisy *= sigma
    noisy += unit
    np.clip(noisy, 0.0, 1.0, out=noisy)
    if optics.gamma != 1.0:
        noisy = np.asarray(cv2.pow(noisy, 1.0 / optics.gamma), dtype=np.float32)
    noisy *= np.float32(255.0)
    noisy += np.float32(0.5)
    out = noisy.astype(np.uint8)
    if optics.jpeg_quality:
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, optics.jpeg_quality])
        if ok:
            out = np.asarray(cv2.imdecode(buf, cv2.IMREAD_UNCHANGED), dtype=np.uint8)
    return out


def deliver_u16(
    amplitude: NDArray[np.float32],
    rng: np.random.Generator,
    read_counts: float = 3.0,
    fraction: float = 0.01,
) -> NDArray[np.uint16]:
    """Noise and quantisation of a time-of-flight amplitude image: 16-bit counts, linear.

    Amplitude noise grows with the signal: sigma = ``read_counts`` + ``fraction`` of it.
    """
    noise = rng.normal(0.0, 1.0, size=amplitude.shape).astype(np.float32)
    noise *= read_counts + fraction * amplitude
    return np.clip(amplitude + noise, 0, 65535).astype(np.uint16)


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
    optics: Optics = COLOR_OPTICS,
) -> NDArray[np.uint8]:
    """The colour image (BGR uint8) of the markers in ``truth``."""
    cam = preset.color
    canvas = background(cam.width, cam.height, 3, seed).copy()
    _markers_in(canvas, cam, Transform(), truth, dictionary, "color")
    return deliver_u8(lens(canvas, optics), optics, rng)


def render_ir(
    preset: SensorPreset,
    truth: tuple[MarkerTruth, ...],
    dictionary: str,
    rng: np.random.Generator,
    emitter_on: bool = False,
    seed: int = 0,
    optics: Optics | None = None,
) -> NDArray[np.uint8] | NDArray[np.uint16]:
    """The IR image (uint8 for an ambient-lit sensor, uint16 for time of flight)."""
    cam = preset.ir
    T_ir_color = preset.T_color_ir.inverse()
    if preset.ir_dtype == np.uint16:
        canvas = np.full((cam.height, cam.width), 600.0, np.float32)
        canvas *= background(cam.width, cam.height, 1, seed) * 1.6 + 0.2
        _markers_in(canvas, cam, T_ir_color, truth, dictionary, "ir16")
        return deliver_u16(lens(canvas, optics or KINECT_IR_OPTICS), rng)
    canvas = background(cam.width, cam.height, 1, seed) * 0.2 + 0.25
    _markers_in(canvas, cam, T_ir_color, truth, dictionary, "ir8")
    if emitter_on:
        canvas = canvas + 0.35 * dot_pattern(cam.width, cam.height, seed)
    optics = optics or D435_IR_OPTICS
    return deliver_u8(lens(canvas, optics), optics, rng)
