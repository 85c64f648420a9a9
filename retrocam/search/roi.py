"""Regions of interest: predicted markers to image rectangles, and OpenCV run in them.

A predicted pose (``predict.py``) is carried into the stream's optical frame
and its four corners are projected through the stream's camera model,
distortion included. Each corner's 2x2 pixel covariance comes from the pose
covariance through the projection's Jacobian (numerical, six perturbations
of the pose; compiled, ``corners/projection_kernels.py``); a region is the corners' bounding box grown by
``padding_sigmas`` times the largest corner standard deviation, plus a
margin that OpenCV's detector needs around a marker:

- the quiet zone its contour search and adaptive threshold see (the largest
  default threshold window is 23 px, so 12 px beyond the black border), and
- a quarter of the marker's side, so that the white surround of a marker is
  in the crop and its border never touches the crop's edge
  (``minDistanceToBorder``).

A prediction whose padding would exceed ``MAX_PAD_SIDES`` times the
marker's side, or whose centre falls outside the image (a marker leaving the
view, which OpenCV could not find cut off), gets no region: it is left to
discovery.

Overlapping regions are merged into their bounding box until none overlap,
so a marker lies wholly inside at most one crop and is found once.

``detect_in`` runs ``MarkerDetector.find_corners(crop=True)`` on each crop at full
resolution (OpenCV's relative size limits, ``minMarkerPerimeterRate`` and
``maxMarkerPerimeterRate``, then scale with the crop; a crop holds its
marker with a margin, so the lower limit only admits smaller contours, which
must still decode) and maps the corners back into the full image. OpenCV's
border distance is applied to the full image, not to the crop (see
``find_corners``): a crop's corners then agree with a full search's to
1e-4 px. The
``edges`` refinement then runs on the full image as for a full-frame search,
so a marker's corners and pose do not depend on how it was found.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ..camera_model import CameraModel
from ..corners.aot import projection_kernel
from ..corners.lens import Lens
from ..detect import MarkerDetector, marker_object_points
from ..geometry import FloatArray, Transform
from ..pose_solutions import beyond_kernels
from ..small_arrays import rows
from ..stages.se3_filter import so3_exp
from .predict import Prediction

#: Pixels kept around a marker beyond its padding (see the module docstring).
MARGIN_PX = 12
#: ... and this fraction of its side.
MARGIN_SIDE = 0.25
#: Perturbation of the pose for the projection's Jacobian (m, rad).
_STEP = (1e-4, 1e-4)
#: A prediction whose padding would exceed this many of the marker's sides gets no
#: region: a region that large costs more than the discovery scan that will find the
#: marker again (a marker that left the view, or unseen for long).
MAX_PAD_SIDES = 4.0
#: A quad with a corner this near an edge of its crop (inside the image) is not taken.
_CROP_EDGE_PX = 3
#: A corner predicted nearer than this to the camera plane is not projected.
_MIN_Z_M = 0.05
#: In a crop, OpenCV decodes only contours at least this fraction of the perimeter of the
#: smallest marker its region was made for (see ``crop_perimeter_rate``).
MIN_PERIMETER_FRACTION = 0.5
#: ... quantised down to this step of OpenCV's rate (each step is a detector of its own).
_RATE_STEP = 0.05


@dataclass(frozen=True)
class Region:
    """A rectangle of an image, ``[x0, x1) x [y0, y1)`` in whole pixels.

    ``min_side_px`` is the mean side (pixels) of the smallest marker the region was
    made for, 0 when unknown; it is not part of a region's identity."""

    x0: int
    y0: int
    x1: int
    y1: int
    min_side_px: float = field(default=0.0, compare=False)

    @property
    def area(self) -> int:
        """Pixels covered."""
        return max(0, self.x1 - self.x0) * max(0, self.y1 - self.y0)

    def overlaps(self, other: Region) -> bool:
        """True when the two rectangles share a pixel."""
        return (
            self.x0 < other.x1 and other.x0 < self.x1 and self.y0 < other.y1 and other.y0 < self.y1
        )

    def union(self, other: Region) -> Region:
        """The bounding box of both (made for the smaller of their markers)."""
        return Region(
            min(self.x0, other.x0),
            min(self.y0, other.y0),
            max(self.x1, other.x1),
            max(self.y1, other.y1),
            min(self.min_side_px, other.min_side_px),
        )


#: The six perturbed poses of the Jacobian: translations along x, y, z, then rotations
#: about them (fixed axes, as the covariance is written).
_ROT_STEPS = np.stack([so3_exp(np.eye(3)[k] * _STEP[1]) for k in range(3)])
_SHIFTS = np.eye(3) * _STEP[0]
_STEPS6 = np.array([_STEP[0]] * 3 + [_STEP[1]] * 3)
for _constant in (_ROT_STEPS, _STEPS6):
    _constant.setflags(write=False)  # as the compiled kernel takes its inputs


def projected_corners(
    preds: Sequence[Prediction],
    T_stream_color: Transform,
    camera: CameraModel,
    stream: str | None = None,
) -> list[tuple[FloatArray, FloatArray, FloatArray | None] | None]:
    """Each predicted marker's corners in a stream's image (4, 2), each corner's 2x2
    pixel covariance (4, 2, 2), and the same of its ``motion_cov`` (None where it has
    none); None for a marker with a corner behind the camera.

    The prediction and six perturbations of its pose give the projection's numerical
    Jacobian, for all markers in one compiled loop
    (``retrocam/corners/projection_kernels.py``), or in numpy for a lens with more
    than 8 coefficients. Each marker is placed where ``stream`` saw it
    (``Prediction.pose_in``)."""
    if not preds:
        return []
    n = len(preds)
    # Fresh arrays (np.array of a list: a third of np.stack's cost on arrays this small).
    obj = np.array([marker_object_points(p.size_m) for p in preds])  # (n, 4, 3)
    poses = [p.pose_in(stream) for p in preds]
    R = np.array([T.R for T in poses])
    t = np.array([T.t for T in poses])
    motion = [p.motion_cov is not None for p in preds]
    # (2n, 6, 6): the covariances, then the motion covariances (the first where none)
    cov = np.array(
        [p.cov for p in preds] + [p.cov if p.motion_cov is None else p.motion_cov for p in preds],
        dtype=np.float64,
    )
    if cov.shape != (2 * n, 6, 6):
        msg = f"a prediction's covariance must be 6x6, got {cov.shape[1:]}"
        raise ValueError(msg)
    if beyond_kernels(camera):
        px, cov_px, behind = _projected_numpy(obj, R, t, cov, T_stream_color, camera)
    else:
        lens = Lens.of(camera)
        px, cov_px = np.empty((n, 4, 2)), np.empty((2 * n, 4, 2, 2))
        flags = np.empty(n, dtype=np.int64)
        for a in (obj, R, t, cov):
            a.setflags(write=False)
        projection_kernel()(
            obj,
            R,
            t,
            T_stream_color.R,
            T_stream_color.t,
            _ROT_STEPS,
            _STEPS6,
            cov,
            lens.K,
            lens.D,
            lens.code,
            _MIN_Z_M,
            px,
            cov_px,
            flags,
        )
        behind = flags.astype(bool)
    return [
        None if behind[k] else (px[k], cov_px[k], cov_px[n + k] if motion[k] else None)
        for k in range(n)
    ]


def _projected_numpy(
    obj: FloatArray,
    R: FloatArray,
    t: FloatArray,
    cov: FloatArray,
    T_stream_color: Transform,
    camera: CameraModel,
) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """``projection_kernels.project_markers`` in numpy, through ``camera.project``: the
    corners (n, 4, 2), their covariances (2n, 4, 2, 2) and which markers are behind."""
    n = len(obj)
    local = obj @ R.transpose(0, 2, 1)  # the corners about the marker's centre, colour frame
    pts = np.empty((n, 7, 4, 3))
    pts[:, 0] = local
    pts[:, 1:4] = local[:, None] + _SHIFTS[None, :, None, :]
    pts[:, 4:7] = local[:, None] @ _ROT_STEPS.transpose(0, 2, 1)[None]
    pts += t[:, None, None, :]
    pts = pts @ T_stream_color.R.T + T_stream_color.t
    behind = np.any(pts[..., 2] < _MIN_Z_M, axis=(1, 2))
    px = camera.project(np.where(pts[..., 2:3] < _MIN_Z_M, 1.0, pts).reshape(-1, 3))
    px = px.reshape(n, 7, 4, 2)
    # J[n, corner, uv, k] = d pixel / d pose_k
    J = ((px[:, 1:] - px[:, :1]) / _STEPS6[None, :, None, None]).transpose(0, 2, 3, 1)
    JJ = np.concatenate([J, J])
    cov_px = JJ @ cov[:, None] @ JJ.transpose(0, 1, 3, 2)  # (2n, 4, 2, 2)
    return px[:, 0], cov_px, behind


def _mean_side(c: Sequence[Sequence[float]]) -> float:
    """The mean side of a quad given as four (x, y) corners, in plain floats."""
    total = 0.0
    for k in range(4):
        (x0, y0), (x1, y1) = c[k], c[k - 3]
        total += math.hypot(x1 - x0, y1 - y0)
    return total / 4.0


def region_around(
    corners_px: FloatArray, pad_px: float, image_size: tuple[int, int]
) -> Region | None:
    """The rectangle holding ``corners_px`` grown by ``pad_px`` and the detector's margin,
    clipped to the image (``(width, height)``); None when it lies wholly outside or the
    marker it would hold could not fit."""
    c = np.asarray(corners_px, dtype=np.float64).reshape(-1, 2).tolist()
    if len(c) != 4 or not all(math.isfinite(v) for xy in c for v in xy):
        return None
    side = _mean_side(c)
    grow = pad_px + MARGIN_PX + MARGIN_SIDE * side
    w, h = image_size
    xs, ys = [xy[0] for xy in c], [xy[1] for xy in c]
    x0 = max(0, math.floor(min(xs) - grow))
    y0 = max(0, math.floor(min(ys) - grow))
    x1 = min(w, math.ceil(max(xs) + grow) + 1)
    y1 = min(h, math.ceil(max(ys) + grow) + 1)
    if x1 - x0 < 2 * MARGIN_PX or y1 - y0 < 2 * MARGIN_PX:
        return None
    return Region(x0, y0, x1, y1, side)


def predicted_regions(
    preds: Iterable[Prediction],
    T_stream_color: Transform,
    camera: CameraModel,
    padding_sigmas: float,
) -> list[Region]:
    """One region per predicted marker that falls (partly) in the image."""
    projected = project_predictions(preds, T_stream_color, camera, padding_sigmas)
    return [p.region for p in projected if p.region is not None]


@dataclass(frozen=True, eq=False)
class Projected:
    """One predicted marker in a stream's image.

    Attributes:
        id: marker id.
        corners: its predicted corners (4, 2), distorted pixels, OpenCV's order.
        sigma_px: the largest standard deviation of a corner (pixels).
        motion_sigma_px: the same from the prediction's ``motion_cov`` (infinite when
            it has none).
        side_px: the predicted quad's mean side (pixels).
        region: the crop to search it in, None when it gets none (too uncertain, or
            leaving the view: see the module docstring).
    """

    id: int
    corners: FloatArray
    sigma_px: float
    side_px: float
    region: Region | None
    motion_sigma_px: float = math.inf


def project_predictions(
    preds: Iterable[Prediction],
    T_stream_color: Transform,
    camera: CameraModel,
    padding_sigmas: float,
    stream: str | None = None,
) -> list[Projected]:
    """Every predicted marker with its corners in front of the camera, projected (where
    ``stream`` saw it), with the region it would be searched in."""
    out = []
    preds = list(preds)
    w, h = camera.size
    got_all = projected_corners(preds, T_stream_color, camera, stream)
    for pred, got in zip(preds, got_all, strict=True):
        if got is None:
            continue
        corners, cov_px, motion_px = got
        sigma = _largest_sigma(cov_px)
        motion_sigma = math.inf if motion_px is None else _largest_sigma(motion_px)
        c = corners.tolist()
        side = _mean_side(c)
        region = None
        cx, cy = sum(xy[0] for xy in c) / 4.0, sum(xy[1] for xy in c) / 4.0
        if (
            math.isfinite(sigma)
            # too uncertain to be worth a region: left to discovery
            and padding_sigmas * sigma <= MAX_PAD_SIDES * max(side, 1.0)
            # leaving the view: OpenCV finds only whole markers
            and 0.0 <= cx < w
            and 0.0 <= cy < h
        ):
            region = region_around(corners, padding_sigmas * sigma, camera.size)
        out.append(Projected(pred.id, corners, sigma, side, region, motion_sigma))
    return out


def _largest_sigma(cov_px: FloatArray) -> float:
    """The square root of the largest eigenvalue of four corners' 2x2 covariances (4, 2, 2),
    in closed form; NaN when one is."""
    top = 0.0
    for (a, b), (_, d) in cov_px.tolist():
        eig = (a + d) / 2.0 + math.sqrt(((a - d) / 2.0) ** 2 + b * b)
        if math.isnan(eig):
            return math.nan
        top = max(top, eig)
    return math.sqrt(top)


def merge(regions: Sequence[Region]) -> list[Region]:
    """Regions merged until none overlap (each group replaced by its bounding box)."""
    out = list(regions)
    merged = True
    while merged:
        merged = False
        for i in range(len(out)):
            for j in range(i + 1, len(out)):
                if out[i].overlaps(out[j]):
                    out[i] = out[i].union(out.pop(j))
                    merged = True
                    break
            if merged:
                break
    return out


def crop_perimeter_rate(region: Region) -> float:
    """OpenCV's ``minMarkerPerimeterRate`` for a crop of ``region``: the contours it
    decodes are at least ``MIN_PERIMETER_FRACTION`` of the perimeter of the smallest
    marker the region was made for, over the crop's longer side, quantised down (0 when
    the region's markers are of unknown size).

    Most of what OpenCV spends in a crop goes to the small quads that the image's noise
    and the marker's own bits make; each is warped and read as a candidate. A marker
    predicted at 100 px does not shrink to 50 px from one pair to the next, so those are
    left out. Measured on the simulated moving-marker sequence (257 crops): 0.55 ->
    0.36 ms of CPU per crop, the same markers found with the same corners."""
    if region.min_side_px <= 0.0:
        return 0.0
    longer = max(region.x1 - region.x0, region.y1 - region.y0, 1)
    rate = MIN_PERIMETER_FRACTION * 4.0 * region.min_side_px / longer
    return math.floor(rate / _RATE_STEP) * _RATE_STEP


def detect_in(
    detector: MarkerDetector, gray: NDArray[np.uint8], regions: Sequence[Region]
) -> tuple[FloatArray, NDArray[np.int64]]:
    """OpenCV's corners (N, 4, 2) in full-image pixels and ids (N,) of the markers inside
    ``regions`` (which must not overlap), each crop searched at full resolution, for
    contours no smaller than ``crop_perimeter_rate`` allows."""
    quads: list[FloatArray] = []
    ids: list[NDArray[np.int64]] = []
    h, w = gray.shape[:2]
    border = detector.min_distance_to_border
    for r in regions:
        crop = np.ascontiguousarray(gray[r.y0 : r.y1, r.x0 : r.x1])
        c, i = detector.find_corners(crop, crop=True, min_perimeter_rate=crop_perimeter_rate(r))
        if not len(i):
            continue
        c = c + np.array([r.x0, r.y0], dtype=np.float64)
        # OpenCV's border distance, applied to the full image as a full search does; and a
        # quad against an edge of the crop inside the image is a marker cut off there.
        lo_x = border if r.x0 == 0 else r.x0 + _CROP_EDGE_PX
        lo_y = border if r.y0 == 0 else r.y0 + _CROP_EDGE_PX
        hi_x = w - 1 - border if r.x1 == w else r.x1 - 1 - _CROP_EDGE_PX
        hi_y = h - 1 - border if r.y1 == h else r.y1 - 1 - _CROP_EDGE_PX
        x, y = c[:, :, 0], c[:, :, 1]
        keep = np.all((x >= lo_x) & (x <= hi_x) & (y >= lo_y) & (y <= hi_y), axis=1)
        if np.any(keep):
            quads.append(rows(c, np.flatnonzero(keep).tolist()))
            ids.append(i[keep])
    if not quads:
        return np.empty((0, 4, 2)), np.empty(0, np.int64)
    return np.concatenate(quads), np.concatenate(ids)


def add_new(
    corners: FloatArray, ids: NDArray[np.int64], more: FloatArray, more_ids: NDArray[np.int64]
) -> tuple[FloatArray, NDArray[np.int64]]:
    """``corners``/``ids`` with those of ``more`` that are not already among them (the same
    id with every corner within 1 px)."""
    keep = [
        k
        for k in range(len(more_ids))
        if not any(
            ids[j] == more_ids[k] and np.abs(corners[j] - more[k]).max() < 1.0
            for j in range(len(ids))
        )
    ]
    if not keep:
        return corners, ids
    return np.concatenate([corners, rows(more, keep)]), np.concatenate([ids, more_ids[keep]])
