"""The paper's whole experiment in simulation: cameras x materials x lighting, and the tilt sweep.

``run_grid`` renders each configuration along the rail (``frames_per_bin``
frames at distances spread evenly over every bin from ``near_m`` to
``max_m``), detects and fuses, and bins the outcomes; report.py writes the
figures and the markdown report from them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

from ..detector_config import MarkersConfig
from ..sim.experiment import (
    CameraName,
    Setup,
    render_pair,
)
from .probability import bin_outcomes
from .run import evaluate_pairs

CAMERAS: tuple[CameraName, ...] = ("kinect2", "d435")
MATERIALS = ("paper", "retro1", "retro2")
LIGHTS = ("daylight", "room")
TILTS = (0.0, 15.0, 30.0)


@dataclass(frozen=True)
class GridSpec:
    """How much of the grid to run, and how densely."""

    cameras: tuple[CameraName, ...] = CAMERAS
    materials: tuple[str, ...] = MATERIALS
    lights: tuple[str, ...] = LIGHTS
    tilts: tuple[float, ...] = TILTS
    tilt_material: str = "retro1"
    tilt_light: str = "daylight"
    bin_m: float = 0.1
    near_m: float = 0.3
    max_m: float = 2.5
    frames_per_bin: int = 3
    seed: int = 0

    def distances(self) -> list[float]:
        """Rail positions: ``frames_per_bin`` per bin, centred in equal slices of it."""
        out = []
        first = math.floor(self.near_m / self.bin_m + 1e-9)
        last = math.ceil(self.max_m / self.bin_m - 1e-9)
        for b in range(first, last):
            lo = b * self.bin_m
            for k in range(self.frames_per_bin):
                d = lo + (k + 0.5) * self.bin_m / self.frames_per_bin
                if self.near_m <= d < self.max_m:
                    out.append(round(d, 6))
        return out

    def setups(self) -> list[Setup]:
        """Every configuration: the material/lighting grid at 30 degrees, then the tilt sweep."""
        grid = [
            Setup(c, m, light, tilt_deg=30.0, seed=self.seed)
            for c in self.cameras
            for m in self.materials
            for light in self.lights
        ]
        sweep = [
            Setup(c, self.tilt_material, self.tilt_light, tilt_deg=t, seed=self.seed)
            for c in self.cameras
            for t in self.tilts
            if t != 30.0
            or self.tilt_material not in self.materials
            or self.tilt_light not in self.lights
        ]
        return grid + sweep


@dataclass
class GridResult:
    """Binned results per configuration."""

    spec: GridSpec
    docs: dict[Setup, dict[str, Any]] = field(default_factory=dict)

    def doc(self, camera: str, mat: str, light: str, tilt: float = 30.0) -> dict[str, Any] | None:
        for s, d in self.docs.items():
            if (s.camera, s.material, s.light, s.tilt_deg) == (camera, mat, light, tilt):
                return d
        return None


def run_grid(spec: GridSpec, progress: Callable[[int, int, str], None] | None = None) -> GridResult:
    """Render and evaluate every configuration of ``spec``."""
    result = GridResult(spec)
    distances = spec.distances()
    setups = spec.setups()
    total = len(setups) * len(distances)
    done = 0
    for setup in setups:
        markers = MarkersConfig(dictionary=setup.dictionary, size_m=setup.size_m)
        pairs = (render_pair(setup, d, i) for i, d in enumerate(distances))

        def tick(i: int, label: str = setup.label(), offset: int = done) -> None:
            if progress is not None:
                progress(offset + i, total, label)

        outcomes = evaluate_pairs(pairs, markers, setup.marker_id, tick)
        done += len(distances)
        result.docs[setup] = bin_outcomes(outcomes, spec.bin_m, spec.max_m)
    return result


def to_json(result: GridResult) -> list[dict[str, Any]]:
    """The binned results, one entry per configuration (written next to the report)."""
    return [{"setup": asdict(s), "bins": d} for s, d in result.docs.items()]
