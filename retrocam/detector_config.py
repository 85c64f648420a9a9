"""How a stream's markers are found: which markers exist, and the detector's parameters.

``MarkersConfig`` says which markers the robot uses (dictionary, sizes, the
ids to accept); ``StreamDetectorConfig`` how one stream (colour or IR) finds
them: the corner refinement, the IR tone map, dot removal and OpenCV's own
``DetectorParameters`` (``aruco``), which ``build_detector_parameters``
checks against OpenCV at load, so that a bad key fails with its path rather
than on every pair.
"""

from __future__ import annotations

import difflib
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import cv2
import numpy as np

from .errors import ConfigError
from .ir_preprocess import ToneMapConfig
from .schema import check, positive

Refinement = Literal["edges", "none", "subpix", "contour", "apriltag"]

#: OpenCV's refinement under each choice; ``edges`` starts from SUBPIX corners
#: (see corners/refine.py).
_REFINEMENT = {
    "edges": cv2.aruco.CORNER_REFINE_SUBPIX,
    "none": cv2.aruco.CORNER_REFINE_NONE,
    "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
    "contour": cv2.aruco.CORNER_REFINE_CONTOUR,
    "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG,
}


#: The largest marker side taken (metres): a side typed in millimetres (150 for 15 cm)
#: is refused, where it would validate and give every pose 1000 times too far.
MAX_MARKER_SIDE_M = 5.0


def marker_side(value: Any) -> str | None:
    """Check: value > 0, at most 5 (metres; ``MAX_MARKER_SIDE_M``)."""
    if value is None:
        return None
    if not value > 0:
        return "must be greater than 0"
    if value > MAX_MARKER_SIDE_M:
        return f"must be at most {MAX_MARKER_SIDE_M:g}: sides are in metres (0.15 for 15 cm)"
    return None


@dataclass(frozen=True)
class MarkersConfig:
    """Which markers exist: the dictionary, their sizes, optionally the ids to accept."""

    dictionary: str = field(default="DICT_4X4_50", metadata={"doc": "predefined name or YAML file"})
    size_m: float = field(
        default=0.15, metadata={**check(marker_side), "doc": "black-square side (metres)"}
    )
    sizes_m: dict[int, float] = field(default_factory=dict, metadata={"doc": "per-id side lengths"})
    ids: list[int] | None = field(default=None, metadata={"doc": "accept only these ids"})

    def __post_init__(self) -> None:
        for marker_id, size in self.sizes_m.items():
            if (problem := marker_side(size)) is not None:
                msg = f"sizes_m.{marker_id}: {problem}, got {size}"
                raise ValueError(msg)

    def size_for(self, marker_id: int) -> float:
        """Side length in metres of marker ``marker_id``."""
        return self.sizes_m.get(marker_id, self.size_m)

    def with_scene(self, scene: Mapping[str, Any] | None) -> MarkersConfig:
        """These markers updated with what a recording says of its own (dictionary, sizes)."""
        out = self
        scene = scene or {}
        if scene.get("dictionary"):
            out = replace(out, dictionary=str(scene["dictionary"]))
        sizes = {int(k): float(v) for k, v in (scene.get("sizes_m") or {}).items()}
        if sizes:
            out = replace(out, sizes_m=sizes)
        return out


@dataclass(frozen=True)
class StreamDetectorConfig:
    """Detection parameters of one stream."""

    refinement: Refinement = field(
        default="edges",
        metadata={
            "doc": "corner refinement: edges (line fits to the black square's edges, unbiased "
            "under blur), or OpenCV's alone (cv2.aruco CORNER_REFINE_*)"
        },
    )
    measure_edge_shift: bool = field(
        default=True,
        metadata={
            "doc": "edges: measure on the boundaries between each image's marker bits how far "
            "the camera's processing and the print move edges towards black, and undo it"
        },
    )
    edge_offset_px: float = field(
        default=0.0,
        metadata={
            "doc": "edges: also move every fitted edge outwards by this many pixels, for a "
            "shift the bits do not show (measure it: python -m bench.corner_accuracy)"
        },
    )
    inverted: bool = field(default=False, metadata={"doc": "also find white-on-black markers"})
    tone_map: ToneMapConfig = field(default_factory=ToneMapConfig)
    suppress_dots: bool = field(default=False, metadata={"doc": "remove projector dots first"})
    dot_kernel_px: int = field(
        default=3,
        metadata={**check(positive), "doc": "dots smaller than this are removed (grey opening)"},
    )
    aruco: dict[str, Any] = field(
        default_factory=dict, metadata={"doc": "cv2.aruco.DetectorParameters attributes to set"}
    )


def build_detector_parameters(
    cfg: StreamDetectorConfig, path: str = ""
) -> cv2.aruco.DetectorParameters:
    """``DetectorParameters`` from a stream config; unknown or ill-typed ``aruco`` keys raise ``ConfigError``."""
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = _REFINEMENT[cfg.refinement]
    params.detectInvertedMarker = cfg.inverted
    known = [n for n in dir(params) if not n.startswith("_") and not callable(getattr(params, n))]
    for key, value in cfg.aruco.items():
        where = f"{path}.aruco.{key}" if path else f"aruco.{key}"
        if key not in known:
            near = difflib.get_close_matches(key, known, n=1)
            hint = f"; did you mean {near[0]!r}?" if near else ""
            msg = f"{where}: not a cv2.aruco.DetectorParameters attribute{hint}"
            raise ConfigError(msg)
        current = getattr(params, key)
        if isinstance(current, bool) and not isinstance(value, bool):
            msg = f"{where}: expected true or false, got {value!r}"
            raise ConfigError(msg)
        if (
            isinstance(current, int)
            and not isinstance(current, bool)
            and (not isinstance(value, int) or isinstance(value, bool))
        ):
            msg = f"{where}: expected an integer, got {value!r}"
            raise ConfigError(msg)
        if isinstance(current, float) and (
            not isinstance(value, int | float) or isinstance(value, bool)
        ):
            msg = f"{where}: expected a number, got {value!r}"
            raise ConfigError(msg)
        if isinstance(current, int) and not isinstance(current, bool):
            if not -(2**31) <= value < 2**31:
                msg = f"{where}: {value} does not fit OpenCV's 32-bit integer"
                raise ConfigError(msg)
        elif isinstance(current, float) and not math.isfinite(value):
            msg = f"{where}: expected a finite number, got {value!r}"
            raise ConfigError(msg)
        setattr(params, key, type(current)(value))
    _check_with_opencv(params, cfg, path)
    return params


def _check_with_opencv(
    params: cv2.aruco.DetectorParameters, cfg: StreamDetectorConfig, path: str
) -> None:
    """Run the parameters once on a small image, so that OpenCV's own checks (window
    sizes, steps, rates) fail here, at load, with the key path, and not on every pair."""
    if not cfg.aruco:
        return
    probe = np.full((64, 64), 255, np.uint8)
    probe[16:48, 16:48] = 0
    try:
        cv2.aruco.ArucoDetector(
            cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), params
        ).detectMarkers(probe)
    except cv2.error as exc:
        where = f"{path}.aruco" if path else "aruco"
        text = str(exc).strip().splitlines()[-1]
        found = re.search(r"failed\) (.*?) in function", text)
        reason = (found[1] if found else text).replace("params.", "")
        msg = f"{where}: OpenCV refuses these parameters: {reason}"
        raise ConfigError(msg) from None
