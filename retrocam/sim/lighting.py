"""Lighting of the paper's two conditions, and the cameras' exposure response.

- ``daylight``: diffuse daylight: ambient visible light 1.0 (relative), and
  ambient near IR 0.9 (daylight is rich in IR), uniform over the scene.
- ``room``: the underexposed room of the paper: ambient visible 0.06 with a
  small light source (a lamp) adding a soft pool of light, 0.25 at its centre
  falling off over a third of the image; ambient IR 0.02 (indoor lamps emit
  little near IR).

Cameras meet light with auto exposure: they scale the scene so its median
reaches ``target`` of full scale, up to ``max_gain``. A dark scene that needs
more stays dark, and sensor noise grows with the gain applied.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class Lighting:
    """See the module docstring."""

    name: str
    visible: float
    ir: float
    lamp: float = 0.0
    lamp_xy: tuple[float, float] = (0.7, 0.3)  # lamp pool centre, as image fractions
    lamp_radius: float = 0.33


LIGHTS: dict[str, Lighting] = {
    "daylight": Lighting("daylight", 1.0, 0.9),
    "room": Lighting("room", 0.06, 0.02, lamp=0.25),
}


def lighting(name: str) -> Lighting:
    """The lighting called ``name`` (``daylight``, ``room``)."""
    try:
        return LIGHTS[name]
    except KeyError:
        msg = f"unknown lighting {name!r}; known: {', '.join(LIGHTS)}"
        raise ValueError(msg) from None


@lru_cache(maxsize=16)
def visible_field(light: Lighting, width: int, height: int) -> NDArray[np.float32]:
    """Visible illumination over the image: ambient plus the lamp's pool."""
    field = np.full((height, width), light.visible, np.float32)
    if light.lamp > 0:
        yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
        cx, cy = light.lamp_xy[0] * width, light.lamp_xy[1] * height
        r2 = ((xx - cx) ** 2 + (yy - cy) ** 2) / (light.lamp_radius * width) ** 2
        field += light.lamp * np.exp(-r2)
    return field


@lru_cache(maxsize=16)
def vignetting(width: int, height: int, strength: float) -> NDArray[np.float32]:
    """Relative illumination: 1 at the centre, ``1 - strength`` at the corners (cos^4-like)."""
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    r2 = ((xx - width / 2) ** 2 + (yy - height / 2) ** 2) / ((width / 2) ** 2 + (height / 2) ** 2)
    return (1.0 - strength * r2).astype(np.float32)


def auto_gain(scene: NDArray[np.float32], target: float, max_gain: float) -> float:
    """The exposure gain that brings the scene's median to ``target``, capped at ``max_gain``."""
    med = float(np.median(scene[::8, ::8]))
    return float(min(max_gain, target / max(med, 1e-6)))
