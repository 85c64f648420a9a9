"""The paper's experiment, rendered: a marker on a rail in front of a Kinect V2 or a D435.

Geometry (``Setup``): the marker's centre lies on the colour camera's optical
axis at ``distance`` (the rail runs along the view), facing the camera. The
camera is pitched ``pitch_deg`` (30, as in the paper) and the marker tilted
back by ``tilt_deg``, so light meets the marker at an entrance angle of
``pitch_deg - tilt_deg``: a 30 degree tilt faces the camera squarely, a 0
degree tilt is seen 30 degrees off its normal. A cluttered background sits
3 m away.

Every stream goes through the optics of ``imaging`` (``lens``, ``deliver_u8``,
``deliver_u16``), the same chain the synthetic camera renders with: the lens's
point-spread function widened by the pixel's area, then sensor noise in linear
light, then the stream's encoding. What this module adds is the scene's light
and the exposure: the signal each sensor collects, its auto exposure, and
noise that grows with the gain.

Per stream (see ``materials`` and ``lighting`` for the inputs):

- **Colour** (both cameras): ambient visible light (with the room's lamp),
  vignetting 30% at the corners, the material's visible reflectance. Auto
  exposure brings the delivered (gamma-encoded) image's median to 0.45, that
  is the linear median to 0.45 ** 2.2 = 0.17, with at most 16x gain. Then
  ``imaging.COLOR_OPTICS``: its lens (PSF sigma 0.4 px), noise in linear light
  of (1.5 + 2 sqrt(gain)) DN read noise plus 2 sqrt(gain) DN shot noise at
  full scale, gamma 2.2 and JPEG at quality 90.
- **Kinect V2 IR** (time of flight, 16 bit): lit only by its own emitter, 1.2
  cm from the lens, so blind to ambient light. Amplitude = 4000 x
  (diffuse reflectance x cos(entrance) + retroreflection) / z^2 (z in metres),
  so paper white reads 3200 at 1 m. Amplitude above 65535 saturates at 65535,
  and 30% of the excess blooms into neighbouring pixels (sigma 2 px), which is
  how saturated retroreflective bits swallow black bits at short range. Then
  the lens of ``imaging.KINECT_IR_OPTICS`` (PSF sigma 0.6 px) and noise
  sigma = 10 counts + 2% of the amplitude (time-of-flight amplitude is noisy),
  linear, uncompressed.
- **D435 IR** (8 bit): ambient IR times diffuse reflectance (vignetted), plus,
  with the projector on, its dot pattern (2.5 cm from the left imager) at 0.6
  x (diffuse x cos + retroreflection) / z^2 per dot. Auto exposure to a median
  of 0.3, gain between 0.1 and 8; over-exposure clips at full scale and 30% of
  the excess blooms. Then ``imaging.D435_IR_OPTICS``: its lens (PSF sigma
  0.5 px), 2 DN read noise plus 2 sqrt(gain) DN shot noise at full scale,
  linear, uncompressed.

Rendering is deterministic in the seed and the frame number.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from ..camera_model import CameraModel
from ..frame_ids import optical_frame
from ..frames import Frame, FramePair, MarkerTruth
from ..geometry import Transform
from .imaging import (
    COLOR_OPTICS,
    D435_IR_OPTICS,
    KINECT_IR_OPTICS,
    Optics,
    background,
    blur,
    caster,
    deliver_u8,
    deliver_u16,
    dot_pattern,
    lens,
    texels_per_module,
)
from .lighting import Lighting, auto_gain, lighting, vignetting, visible_field
from .materials import BLACK_IR, BLACK_VISIBLE, Material, material, spot_texture
from .render import composite, marker_texture
from .scene import facing
from .sensors import SensorPreset, preset

CameraName = Literal["d435", "kinect2"]

KINECT_EMITTER_OFFSET_M = 0.012
D435_PROJECTOR_OFFSET_M = 0.025
KINECT_SCALE = 4000.0
D435_PROJECTOR = 0.6
BACKGROUND_DEPTH_M = 3.0
BLOOM_FRACTION = 0.3
BLOOM_SIGMA_PX = 2.0
#: Auto exposure's target for the median of the delivered colour image (gamma-encoded).
COLOR_TARGET = 0.45
COLOR_MAX_GAIN = 16.0
#: Noise that the colour gain amplifies, DN (on top of ``COLOR_OPTICS.noise_dn``).
COLOR_GAIN_NOISE_DN = 2.0
KINECT_NOISE_COUNTS = 10.0
KINECT_NOISE_FRACTION = 0.02


@dataclass(frozen=True)
class Setup:
    """One configuration of the experiment."""

    camera: CameraName = "kinect2"
    material: str = "retro1"
    light: str = "daylight"
    tilt_deg: float = 30.0
    pitch_deg: float = 30.0
    emitter: bool = True  # the D435's projector, on as in the paper; ignored for the Kinect
    marker_id: int = 7
    size_m: float = 0.15
    dictionary: str = "DICT_4X4_50"
    seed: int = 0

    @property
    def entrance_deg(self) -> float:
        """Angle between the marker's normal and the line of sight."""
        return self.pitch_deg - self.tilt_deg

    def label(self) -> str:
        """``kinect2 retro1 daylight tilt 30``."""
        return f"{self.camera} {self.material} {self.light} tilt {self.tilt_deg:g}"


def marker_truth(setup: Setup, distance_m: float) -> MarkerTruth:
    """Where the marker is at ``distance_m`` along the rail (colour optical frame)."""
    pose = facing((0.0, 0.0, distance_m), pitch_deg=setup.entrance_deg)
    return MarkerTruth(setup.marker_id, pose, setup.size_m)


def at_gain(optics: Optics, gain: float, gain_noise_dn: float = 0.0) -> Optics:
    """``optics`` behind an exposure gain: shot noise (and ``gain_noise_dn``) grow as sqrt(gain)."""
    root = math.sqrt(gain)
    return replace(
        optics, noise_dn=optics.noise_dn + gain_noise_dn * root, shot_dn=optics.shot_dn * root
    )


def _marker_maps(
    cam_model: CameraModel, T_cam_color: Transform, truth: MarkerTruth, setup: Setup, mat: Material
) -> (
    tuple[
        tuple[int, int, int, int],
        NDArray[np.float32],
        NDArray[np.float32],
        NDArray[np.float32],
        NDArray[np.float32],
    ]
    | None
):
    """Box, white-bit coverage, coverage mask, depth and retro-working map of the marker."""
    T = T_cam_color @ truth.T_color_marker
    texture = marker_texture(
        setup.dictionary, truth.id, truth.size_m, texels_per_module(cam_model, T, truth)
    )
    ray = caster(cam_model)
    hit = ray.marker_coverage(T, texture)
    if hit is None:
        return None
    box, bits, mask, depth = hit
    if mat.spot_fraction > 0:
        spots = spot_texture(
            marker_texture(setup.dictionary, truth.id, truth.size_m, 12),
            mat.spot_fraction,
            setup.seed,
        )
        spot_hit = ray.marker_coverage(T, spots)
        works = spot_hit[1] if spot_hit is not None else np.ones_like(bits)
    else:
        works = np.ones_like(bits)
    return box, bits, mask, depth, works


def _bloom(signal: NDArray[np.float32], full: float) -> NDArray[np.float32]:
    excess = np.maximum(signal - full, 0.0)
    if not np.any(excess):
        return signal
    return np.minimum(signal + BLOOM_FRACTION * blur(excess, BLOOM_SIGMA_PX), full * 4).astype(
        np.float32
    )


def _coaxial_reflectance(
    setup: Setup,
    mat: Material,
    bits: NDArray[np.float32],
    works: NDArray[np.float32],
    depth: NDArray[np.float32],
    source_offset_m: float,
) -> NDArray[np.float32]:
    """Reflectance towards a source ``source_offset_m`` from the lens (the camera's own emitter).

    White bits: diffuse IR x cos(entrance) plus retroreflection where it works; black
    bits: diffuse black x cos(entrance). The observation angle is taken at the
    marker's mean depth: it varies by far less than the retroreflective cone across a
    15 cm marker.
    """
    cos_e = math.cos(math.radians(setup.entrance_deg))
    obs_deg = math.degrees(math.atan(source_offset_m / float(np.mean(depth))))
    white = mat.ir_diffuse * cos_e + mat.retro(setup.entrance_deg, obs_deg) * works
    black = BLACK_IR * cos_e
    return np.asarray(black + (white - black) * bits, dtype=np.float32)


def render_color(
    setup: Setup,
    sensor: SensorPreset,
    light: Lighting,
    truth: MarkerTruth,
    mat: Material,
    rng: np.random.Generator,
) -> NDArray[np.uint8]:
    """The colour image (BGR) of the marker under ``light``."""
    cam = sensor.color
    refl = background(cam.width, cam.height, 3, setup.seed).copy()
    maps = _marker_maps(cam, Transform(), truth, setup, mat)
    if maps is not None:
        box, bits, mask, _, _ = maps
        value = BLACK_VISIBLE + (mat.visible - BLACK_VISIBLE) * bits
        composite(refl, box, value.astype(np.float32), mask)
    illum = visible_field(light, cam.width, cam.height) * vignetting(cam.width, cam.height, 0.3)
    scene = refl * illum[..., None]
    optics = COLOR_OPTICS
    gain = auto_gain(scene, COLOR_TARGET**optics.gamma, COLOR_MAX_GAIN)
    exposed = lens(scene * np.float32(gain), optics)
    return deliver_u8(exposed, at_gain(optics, gain, COLOR_GAIN_NOISE_DN), rng)


def render_kinect_ir(
    setup: Setup, sensor: SensorPreset, truth: MarkerTruth, mat: Material, rng: np.random.Generator
) -> NDArray[np.uint16]:
    """The Kinect V2's 16-bit IR amplitude image (ambient light plays no part)."""
    cam = sensor.ir
    bg = background(cam.width, cam.height, 1, setup.seed)
    amp = (KINECT_SCALE * (0.25 + 0.5 * bg) / BACKGROUND_DEPTH_M**2).astype(np.float32)
    maps = _marker_maps(cam, sensor.T_color_ir.inverse(), truth, setup, mat)
    if maps is not None:
        box, bits, mask, depth, works = maps
        z = np.maximum(depth, 0.05)
        refl = _coaxial_reflectance(setup, mat, bits, works, z, KINECT_EMITTER_OFFSET_M)
        value = KINECT_SCALE * refl / z**2
        composite(amp, box, value.astype(np.float32), mask)
    amp = lens(_bloom(amp, 65535.0), KINECT_IR_OPTICS)
    return deliver_u16(amp, rng, KINECT_NOISE_COUNTS, KINECT_NOISE_FRACTION)


def render_d435_ir(
    setup: Setup,
    sensor: SensorPreset,
    light: Lighting,
    truth: MarkerTruth,
    mat: Material,
    rng: np.random.Generator,
) -> NDArray[np.uint8]:
    """The D435's 8-bit IR image: ambient IR, plus the projector's dots when it is on."""
    cam = sensor.ir
    refl = (0.25 + 0.5 * background(cam.width, cam.height, 1, setup.seed)).astype(np.float32)
    ambient = refl * np.float32(light.ir)
    dots = dot_pattern(cam.width, cam.height, setup.seed) if setup.emitter else None
    projected = (
        (dots * np.float32(D435_PROJECTOR * 0.45 / BACKGROUND_DEPTH_M**2))
        if dots is not None
        else 0.0
    )
    signal = (ambient + projected) * vignetting(cam.width, cam.height, 0.25)
    maps = _marker_maps(cam, sensor.T_color_ir.inverse(), truth, setup, mat)
    if maps is not None:
        box, bits, mask, depth, works = maps
        z = np.maximum(depth, 0.05)
        cos_e = math.cos(math.radians(setup.entrance_deg))
        white_amb = mat.ir_diffuse * light.ir * cos_e
        black_amb = BLACK_IR * light.ir * cos_e
        value = black_amb + (white_amb - black_amb) * bits
        if dots is not None:
            x0, y0, x1, y1 = box
            refl_p = _coaxial_reflectance(setup, mat, bits, works, z, D435_PROJECTOR_OFFSET_M)
            value = value + dots[y0:y1, x0:x1] * D435_PROJECTOR * refl_p / z**2
        composite(signal, box, value.astype(np.float32), mask)
    gain = float(np.clip(auto_gain(signal, 0.3, 8.0), 0.1, 8.0))
    img = lens(_bloom(signal * np.float32(gain), 1.0), D435_IR_OPTICS)
    return deliver_u8(img, at_gain(D435_IR_OPTICS, gain), rng)


def render_pair(
    setup: Setup, distance_m: float, frame_number: int = 0, fps: float = 30.0
) -> FramePair:
    """The pair the camera of ``setup`` captures with the marker at ``distance_m``."""
    sensor = preset(setup.camera)
    light = lighting(setup.light)
    mat = material(setup.material)
    truth = marker_truth(setup, distance_m)
    rng = np.random.default_rng([setup.seed, frame_number, int(distance_m * 1000)])
    color_img = render_color(setup, sensor, light, truth, mat, rng)
    if setup.camera == "kinect2":
        ir_img: NDArray[np.uint8] | NDArray[np.uint16] = render_kinect_ir(
            setup, sensor, truth, mat, rng
        )
        ir_meta: dict[str, object] = {"frame_number": frame_number}
    else:
        ir_img = render_d435_ir(setup, sensor, light, truth, mat, rng)
        ir_meta = {
            "frame_number": frame_number,
            "emitter_on": setup.emitter,
            "emitter_source": "model",
            "emitter_mode": "on" if setup.emitter else "off",
        }
    stamp = 1_700_000_000_000_000_000 + round(frame_number * 1e9 / fps)
    color = Frame(
        color_img,
        stamp,
        stamp,
        frame_number,
        sensor.color,
        optical_frame("sim", "color"),
        {"frame_number": frame_number},
    )
    ir = Frame(
        ir_img,
        stamp + sensor.skew_ns,
        stamp,
        frame_number,
        sensor.ir,
        optical_frame("sim", "ir"),
        ir_meta,
    )
    return FramePair(color, ir, sensor.T_color_ir, "sim", frame_number, (truth,))
