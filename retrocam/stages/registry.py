"""Stage kinds by name, and the ``stages:`` list of the configuration.

::

    stages:
      - filter: {ids: [7, 23], max_distance_m: 3.0}

Stages run in the order written, per camera. Adding a stage is one module
with the class (``__init__(self, options, camera)`` and the ``Stage`` methods)
and its options dataclass, plus one line in ``STAGE_KINDS``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..plugins import Kind, parse_entries
from .base import Stage
from .filter import FilterOptions
from .tracker import TrackerOptions

STAGE_KINDS: dict[str, Kind] = {
    "filter": Kind(FilterOptions, "retrocam.stages.filter:FilterStage", doc="drop markers"),
    "tracker": Kind(TrackerOptions, "retrocam.stages.tracker:TrackerStage", doc="track poses"),
}


@dataclass(frozen=True)
class StageConfig:
    """One configured stage: its kind and validated options."""

    kind: str
    options: Any


def stage_kinds() -> dict[str, Kind]:
    """Every stage kind by name."""
    return dict(STAGE_KINDS)


def parse_stages(
    data: Any, path: str = "stages", base_dir: Path | None = None
) -> tuple[StageConfig, ...]:
    """Validate the ``stages`` list."""
    entries = parse_entries(data, path, STAGE_KINDS, base_dir, noun="stage")
    return tuple(StageConfig(e.kind, e.options) for e in entries)


def build_stages(configs: tuple[StageConfig, ...], camera: str) -> list[Stage]:
    """One camera's stage chain, in configuration order."""
    return [STAGE_KINDS[c.kind].load()(c.options, camera) for c in configs]
