"""Marker materials: how the white bits answer diffuse light and coaxial (retroreflected) light.

The paper's markers share diffuse black bits and differ in what the white bits
are made of. A material has:

- ``visible``: diffuse reflectance in visible light (what a colour camera sees
  under ambient light);
- ``ir_diffuse``: diffuse reflectance in near IR (what ambient IR shows);
- ``retro_gain``: retroreflection towards a source next to the camera,
  relative to a white diffuse (Lambertian) surface, at normal incidence and
  zero observation angle;
- ``divergence_deg``: the observation angle (source - marker - camera) at
  which the retroreflected light falls to 1/e: microprisms return a narrow
  cone, glass beads a wider one;
- ``acceptance_deg``: the entrance angle at which retroreflection fades to
  zero (microprisms lose it beyond their prism geometry; beads keep it wide);
- ``spot_fraction``: share of the white area where retroreflection fails
  (glass beads with dark spots where the beads fail, as seen on Retro 2).

Values are representative, not measured: paper white 0.85 visible / 0.80 IR;
Retro 1 (microprismatic foil, homogeneous) 0.62 / 0.20, gain 8, 2.5 deg cone,
acceptance 45 deg; Retro 2 (encapsulated beads) 0.55 / 0.25, gain 5, 4 deg
cone, acceptance 70 deg, with 30% dark spots. The gains are what a camera's
own emitter a centimetre or two from the lens sees, chosen so that Retro 1
saturates a Kinect V2 below about 1 m, as libfreenect2 users report, rather
than the thousandfold of a retroreflector measured on its axis. Black bits
are diffuse black: 0.05 visible, 0.06 IR.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
from numpy.typing import NDArray

from .render import MarkerTexture


@dataclass(frozen=True)
class Material:
    """See the module docstring."""

    name: str
    visible: float
    ir_diffuse: float
    retro_gain: float = 0.0
    divergence_deg: float = 1.0
    acceptance_deg: float = 90.0
    spot_fraction: float = 0.0

    def retro(self, entrance_deg: float, observation_deg: float) -> float:
        """Retroreflection factor at these angles (0 for a diffuse material)."""
        if self.retro_gain <= 0:
            return 0.0
        ratio = min(abs(entrance_deg) / self.acceptance_deg, 1.0)
        entrance = math.cos(math.radians(entrance_deg)) * (1.0 - ratio**2)
        observation = math.exp(-((observation_deg / self.divergence_deg) ** 2))
        return self.retro_gain * max(entrance, 0.0) * observation


BLACK_VISIBLE = 0.05
BLACK_IR = 0.06

MATERIALS: dict[str, Material] = {
    "paper": Material("paper", 0.85, 0.80),
    "retro1": Material("retro1", 0.62, 0.20, 8.0, 2.5, 45.0, 0.0),
    "retro2": Material("retro2", 0.55, 0.25, 5.0, 4.0, 70.0, 0.30),
}


def material(name: str) -> Material:
    """The material called ``name`` (``paper``, ``retro1``, ``retro2``)."""
    try:
        return MATERIALS[name]
    except KeyError:
        msg = f"unknown material {name!r}; known: {', '.join(MATERIALS)}"
        raise ValueError(msg) from None


@lru_cache(maxsize=16)
def spot_texture(texture: MarkerTexture, fraction: float, seed: int = 0) -> MarkerTexture:
    """Where retroreflection works (1) and fails (0) on a marker: blotches covering ``fraction``.

    Blotches are about a third of a module across, fixed on the marker surface
    (they move with it), from smoothed noise thresholded at the ``fraction`` quantile.
    """
    n = texture.bits.shape[0]
    rng = np.random.default_rng(seed + 77)
    field = rng.standard_normal((n, n)).astype(np.float32)
    modules = 8  # 4x4 bits, border and quiet zone: the texture spans about 8 modules
    sigma = max(n / modules / 6.0, 0.8)
    field = np.asarray(cv2.GaussianBlur(field, (0, 0), sigma), dtype=np.float32)
    threshold = float(np.quantile(field, fraction)) if fraction > 0 else -np.inf
    ok: NDArray[np.float32] = (field > threshold).astype(np.float32)
    return MarkerTexture(ok, texture.size_m, texture.total_m)
