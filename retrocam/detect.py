"""ArUco detection and marker poses for one image stream.

One ``MarkerDetector`` serves one stream (colour or IR) with its own
parameters; the pipeline runs the two of a pair concurrently (OpenCV releases
the GIL while it works).

Poses come from ``cv2.solvePnPGeneric(..., SOLVEPNP_IPPE_SQUARE)`` on the
undistorted corners. Both IPPE solutions are kept, sorted by reprojection error
in pixels, because a planar marker seen nearly head-on has two poses that fit
almost equally well; fusion picks between them using the other stream.

The marker frame is OpenCV's: origin at the marker centre, x to the right,
y up, z out of the printed face towards the viewer. Corners are ordered
top-left, top-right, bottom-right, bottom-left.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, replace
from functools import cached_property, lru_cache
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from .camera_model import CameraModel
from .corners import COLOR_GAMMA, refine_edges
from .corners.warm_up import warm_up
from .detector_config import MarkersConfig, StreamDetectorConfig, build_detector_parameters
from .frames import Frame, Stream
from .geometry import FloatArray, Transform
from .ir_preprocess import describe_tone_map, suppress_dots, tone_map
from .pose_covariance import clipped_near, model_for, with_covariances
from .pose_solutions import beyond_kernels
from .pose_solutions import solve as solve_poses

#: The camera matrix the numpy form's IPPE (``estimate_poses``) is given: the corners
#: are undistorted to normalised coordinates first, so every lens model is solved the
#: same way (the compiled pose step does the same in ``pose_kernels.solve_detection``).
NORMALISED_K = np.eye(3)
NORMALISED_K.setflags(write=False)


@dataclass(frozen=True, eq=False)
class PoseCandidate:
    """One pose solution for a detected marker.

    Attributes:
        T_cam_marker: marker pose in the stream's optical frame.
        reproj_px: RMS distance in pixels between the detected corners and the
            corners this pose projects to.
        cov: 6x6 covariance of the pose in the stream's optical frame, order
            x y z rx ry rz (see ``POSE_COVARIANCE`` in ``fuse.py``); None when
            not estimated.
    """

    T_cam_marker: Transform
    reproj_px: float
    cov: FloatArray | None = None


@dataclass(frozen=True, eq=False)
class Detection:
    """One marker found in one image.

    Attributes:
        id: marker id.
        stream: ``color`` or ``ir``.
        corners_px: (4, 2) corner pixels, top-left first, clockwise.
        size_m: side length used for the pose, None when no pose was computed.
        candidates: pose solutions, best (lowest reprojection error) first;
            empty without intrinsics or size.
    """

    id: int
    stream: Stream
    corners_px: FloatArray
    size_m: float | None = None
    candidates: tuple[PoseCandidate, ...] = ()

    @cached_property
    def side_px(self) -> float:
        """Mean side length of the marker in the image, in pixels."""
        # In plain floats, in numpy's order of operations (each side's sqrt(dx^2 + dy^2),
        # summed first to last, over 4): for the float64 (4, 2) corners detections hold,
        # the value of ``mean(norm(c - roll(c, -1), axis=1))`` to the last bit, at a
        # twentieth of the time.
        c = np.asarray(self.corners_px, dtype=np.float64).reshape(-1, 2).tolist()
        total = 0.0
        for k in range(len(c)):
            (x0, y0), (x1, y1) = c[k], c[(k + 1) % len(c)]
            dx, dy = x0 - x1, y0 - y1
            total += math.sqrt(dx * dx + dy * dy)
        return total / len(c)

    @property
    def best(self) -> PoseCandidate | None:
        """The lowest-error pose, or None."""
        return self.candidates[0] if self.candidates else None

    @property
    def ambiguity(self) -> float:
        """Best over second-best reprojection error (1.0 = indistinguishable, 0.0 = unique)."""
        if len(self.candidates) < 2:
            return 0.0
        a, b = self.candidates[0].reproj_px, self.candidates[1].reproj_px
        return float(a / b) if b > 0 else 1.0


def _ms_since(t0: float) -> float:
    return (time.perf_counter() - t0) * 1000.0


def marker_object_points(size_m: float) -> FloatArray:
    """The four corners of a marker in its own frame, in detection order."""
    return _object_points(float(size_m)).copy()


@lru_cache(maxsize=256)
def _object_points(size_m: float) -> FloatArray:
    """``marker_object_points``, read-only and made once per size (a pose per marker and
    stream in every pair needs them)."""
    h = size_m / 2.0
    out = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
    out.setflags(write=False)
    return out


def estimate_poses(
    corners_px: FloatArray, size_m: float, camera: CameraModel
) -> tuple[PoseCandidate, ...]:
    """Both IPPE solutions for a square marker, best first.

    The corners are undistorted to normalised coordinates first, so every
    distortion model (including fisheye) is handled the same way. Both solutions
    are projected back in one call (the reprojection errors).
    """
    obj = _object_points(float(size_m))
    norm = camera.normalize(corners_px).reshape(-1, 1, 2)
    try:
        count, rvecs, tvecs, _ = cv2.solvePnPGeneric(
            obj.reshape(-1, 1, 3), norm, NORMALISED_K, None, flags=cv2.SOLVEPNP_IPPE_SQUARE
        )
    except cv2.error:
        return ()
    poses = []
    for rvec, tvec in zip(rvecs[:count], tvecs[:count], strict=True):
        rot, _ = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))
        R: FloatArray = np.asarray(rot, dtype=np.float64)
        t: FloatArray = np.asarray(tvec, dtype=np.float64).reshape(3)
        x, y, z = t.tolist()
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            msg = "array holds NaN or infinite values"
            raise ValueError(msg)
        if z <= 0:
            continue
        poses.append(Transform._trusted(R, t))
    if not poses:
        return ()
    # p = R X + t for every solution, as Transform.__matmul__ maps points.
    pts = np.concatenate([obj @ T.R.T + T.t for T in poses])
    proj = camera.project(pts).reshape(len(poses), 4, 2)
    errs = np.sqrt(np.mean(np.sum((proj - corners_px) ** 2, axis=2), axis=1)).tolist()
    out = [PoseCandidate(T, e) for T, e in zip(poses, errs, strict=True) if math.isfinite(e)]
    return tuple(sorted(out, key=lambda c: c.reproj_px))


class MarkerDetector:
    """Detects markers in the images of one stream and computes their poses.

    Thread-safe: ``detect`` may be called from several threads at once.
    """

    def __init__(
        self,
        dictionary: cv2.aruco.Dictionary,
        markers: MarkersConfig,
        cfg: StreamDetectorConfig | None = None,
        stream: Stream = "color",
        path: str = "",
    ) -> None:
        self.cfg = cfg or StreamDetectorConfig()
        self.markers = markers
        self.stream: Stream = stream
        self._params = build_detector_parameters(self.cfg, path)
        self._dictionary = dictionary
        self._ids = None if markers.ids is None else frozenset(markers.ids)
        self._local = threading.local()
        self._noise_model = model_for(self.cfg.refinement)
        # Marker id to its cells; filled as ids are seen (a dict item write is atomic).
        self._cells: dict[int, NDArray[np.bool_]] = {}
        warm_up(refinement=self.cfg.refinement == "edges")

    def _detector(self) -> cv2.aruco.ArucoDetector:
        # One ArucoDetector per thread: detect() is then safe to call concurrently without
        # relying on OpenCV's internals being reentrant.
        det = getattr(self._local, "detector", None)
        if det is None:
            det = cv2.aruco.ArucoDetector(self._dictionary, self._params)
            self._local.detector = det
        return det

    @contextmanager
    def timing(self) -> Iterator[dict[str, float]]:
        """A dict that the detections made on this thread inside the ``with`` fill with
        their steps' wall milliseconds (see ``detect_image``)."""
        times: dict[str, float] = {}
        self._local.times = times
        try:
            yield times
        finally:
            self._local.times = None

    def _variant(
        self, name: str, cfg: Callable[[], StreamDetectorConfig]
    ) -> cv2.aruco.ArucoDetector:
        """A per-thread detector of other parameters (``find_corners``), made once from
        ``cfg()`` (called only then: a pair searches dozens of crops)."""
        det = getattr(self._local, name, None)
        if det is None:
            det = cv2.aruco.ArucoDetector(self._dictionary, build_detector_parameters(cfg()))
            setattr(self._local, name, det)
        return det

    def _bits(self, marker_id: int) -> NDArray[np.bool_]:
        """Marker ``marker_id``'s cells, border included, True where white (cached per id)."""
        cells = self._cells.get(marker_id)
        if cells is None:
            n = self._dictionary.markerSize + 2
            image = cv2.aruco.generateImageMarker(self._dictionary, marker_id, n, borderBits=1)
            cells = np.asarray(image) > 127
            cells.setflags(write=False)  # shared by every caller, and as the kernels read it
            self._cells[marker_id] = cells
        return cells

    def prepare(self, image: NDArray[Any], emitter_on: bool | None = None) -> NDArray[np.uint8]:
        """The 8-bit grey image detection runs on: grey conversion, tone map, dot suppression.

        Raises:
            ValueError: an image that is neither 8-bit BGR nor 8- or 16-bit grey.
        """
        if not (
            (image.ndim == 3 and image.shape[2] == 3 and image.dtype == np.uint8)
            or (image.ndim == 2 and image.dtype in (np.uint8, np.uint16))
        ):
            msg = (
                f"{self.stream} image must be 8-bit BGR or 8/16-bit grey, "
                f"got {image.dtype} {image.shape}"
            )
            raise ValueError(msg)
        if image.ndim == 3:
            return np.asarray(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), dtype=np.uint8)
        gray = tone_map(image, self.cfg.tone_map)
        if self.cfg.suppress_dots and emitter_on is not False:
            gray = suppress_dots(gray, self.cfg.dot_kernel_px)
        return gray

    def detect_image(
        self,
        image: NDArray[Any],
        camera: CameraModel | None = None,
        emitter_on: bool | None = None,
        times: dict[str, float] | None = None,
    ) -> list[Detection]:
        """Markers in ``image``; with ``camera`` each gets its pose candidates.

        ``times``, when given, gains the wall milliseconds of the steps
        (``tone_map_ms``, and ``finish``'s ``refine_ms`` and ``pnp_ms``), as
        ``StageTimes`` names them; without it, so does the dict of an enclosing
        ``timing()`` on this thread."""
        return self.detect_seen(image, camera, emitter_on, times)[0]

    def detect_seen(
        self,
        image: NDArray[Any],
        camera: CameraModel | None = None,
        emitter_on: bool | None = None,
        times: dict[str, float] | None = None,
    ) -> tuple[list[Detection], NDArray[np.uint8]]:
        """``detect_image``'s detections and the prepared 8-bit image they were found in
        (what a viewer shows: the tone-mapped IR, not the raw 16-bit one)."""
        if times is None:
            times = getattr(self._local, "times", None)
        t0 = time.perf_counter()
        gray = self.prepare(image, emitter_on)
        if times is not None:
            times["tone_map_ms"] = times.get("tone_map_ms", 0.0) + _ms_since(t0)
        corners, ids = self.find_corners(gray)
        return self.finish(image, gray, corners, ids, camera, times), gray

    def describe_prepare(self, image: NDArray[Any], emitter_on: bool | None = None) -> str:
        """How ``prepare`` turns ``image`` into what the detector sees, for viewers:
        ``grey``, or the IR tone map (``percentile 1-99.99 %``) and dot removal."""
        if image.ndim == 3:
            return "grey"
        out = describe_tone_map(self.cfg.tone_map, image.dtype)
        if self.cfg.suppress_dots and emitter_on is not False:
            out += f", dots removed ({self.cfg.dot_kernel_px} px)"
        return out

    @property
    def min_distance_to_border(self) -> int:
        """OpenCV's ``minDistanceToBorder``: how near the image's edge a corner may lie."""
        return int(self._params.minDistanceToBorder)

    def aruco_parameter(self, name: str) -> float:
        """One of the stream's OpenCV ``DetectorParameters`` as configured."""
        return float(getattr(self._params, name))

    def find_corners(
        self,
        gray: NDArray[np.uint8],
        refine: bool = True,
        crop: bool = False,
        min_perimeter_rate: float = 0.0,
        overrides: Mapping[str, int | float] | None = None,
    ) -> tuple[FloatArray, NDArray[np.int64]]:
        """OpenCV's markers in a prepared grey image (or a crop of one): corners (N, 4, 2)
        as OpenCV refined them, and their ids (N,). Nothing found gives two empty arrays.

        ``refine`` False skips OpenCV's corner refinement (for a scan whose corners only
        say where to look). ``crop`` True searches a crop: OpenCV's border distance is
        not applied (the caller applies it to the full image). In a crop, a quad that
        touches the crop's edge (the white surround of a marker cut off there) can be
        grouped with the marker's own and, failing the border check, take it with it:
        the marker is then lost although it lies well inside.

        ``min_perimeter_rate`` (crops only) raises OpenCV's ``minMarkerPerimeterRate``
        for this call: a crop made for markers of a known size need not decode the
        small contours its noise makes (``retrocam/search/roi.py``). Callers quantise
        it, as each value is a detector of its own, made once per thread. ``overrides``
        (with ``refine`` False) sets further ``DetectorParameters`` for a scan (the
        discovery scan's threshold windows, ``retrocam/search/discovery.py``)."""
        if crop:
            rate = float(self._params.minMarkerPerimeterRate)
            if min_perimeter_rate > rate:
                rate = min(min_perimeter_rate, 0.5 * float(self._params.maxMarkerPerimeterRate))
            aruco = {**self.cfg.aruco, "minDistanceToBorder": 0}
            if rate > float(self._params.minMarkerPerimeterRate):
                aruco["minMarkerPerimeterRate"] = rate
            detector = self._variant(f"crop{rate:g}", lambda: replace(self.cfg, aruco=aruco))
        elif refine:
            detector = self._detector()
        elif overrides:
            detector = self._variant(
                f"coarse{sorted(overrides.items())}",
                lambda: replace(self.cfg, refinement="none", aruco={**self.cfg.aruco, **overrides}),
            )
        else:
            detector = self._variant("coarse", lambda: replace(self.cfg, refinement="none"))
        corners, ids, _ = detector.detectMarkers(gray)
        if ids is None or len(ids) == 0:
            return np.empty((0, 4, 2)), np.empty(0, np.int64)
        quads = np.asarray(corners, dtype=np.float64).reshape(-1, 4, 2)
        return quads, np.asarray(ids, dtype=np.int64).reshape(-1)

    def finish(
        self,
        image: NDArray[Any],
        gray: NDArray[np.uint8],
        corners: FloatArray,
        ids: NDArray[np.int64],
        camera: CameraModel | None = None,
        times: dict[str, float] | None = None,
        *,
        refined: bool = False,
    ) -> list[Detection]:
        """Detections from OpenCV's corners in the full image: the ``edges`` refinement on
        the full image, the ids filter, poses and covariances (``detect_image``'s last steps,
        shared with the search in regions of interest, ``retrocam/search``). ``times`` gains
        ``refine_ms`` and ``pnp_ms`` (wall milliseconds) when given. ``refined`` True takes
        ``corners`` as already refined (``refine``) and goes straight to the poses."""
        if len(ids) == 0:
            return []
        t0 = time.perf_counter()
        quads = (
            np.asarray(corners, dtype=np.float64).reshape(-1, 4, 2)
            if refined
            else self.refine(image, gray, corners, ids, camera)
        )
        t1 = time.perf_counter()
        out = []
        for quad, marker_id in zip(quads, np.asarray(ids).reshape(-1), strict=True):
            mid = int(marker_id)
            if self._ids is not None and mid not in self._ids:
                continue
            pts = np.asarray(quad, dtype=np.float64).reshape(4, 2)
            size = self.markers.size_for(mid)
            cands = self._solutions(image, gray, pts, size, camera) if camera is not None else ()
            out.append(
                Detection(mid, self.stream, pts, size if camera is not None else None, cands)
            )
        if times is not None:
            if not refined:
                times["refine_ms"] = times.get("refine_ms", 0.0) + (t1 - t0) * 1000.0
            times["pnp_ms"] = times.get("pnp_ms", 0.0) + _ms_since(t1)
        return out

    def refine(
        self,
        image: NDArray[Any],
        gray: NDArray[np.uint8],
        corners: FloatArray,
        ids: NDArray[np.int64],
        camera: CameraModel | None = None,
        iterations: int = 2,
    ) -> FloatArray:
        """Corners ``(N, 4, 2)`` refined as configured: the ``edges`` refinement on the
        full image (``iterations`` fit rounds, ``refine_edges``), or ``corners`` as they
        are (OpenCV refined them already). A marker whose ``edges`` refinement fails
        keeps the corners it came with."""
        if self.cfg.refinement != "edges" or len(ids) == 0:
            return np.asarray(corners, dtype=np.float64).reshape(-1, 4, 2)
        # Edge levels must be linear in light: the raw IR image (16-bit, or 8-bit whose
        # tone map or dot removal would bend or move its edges), colour's grey decoded.
        linear = image if image.ndim == 2 else gray
        modules = self._dictionary.markerSize + 2
        # By stream, not by channels: colour decoded straight to grey (replay's
        # ``color_decode: grey``) is gamma-encoded all the same.
        gamma = COLOR_GAMMA if self.stream == "color" else 1.0
        bits = (
            np.stack([self._bits(int(i)) for i in np.asarray(ids).reshape(-1)])
            if self.cfg.measure_edge_shift
            else None
        )
        return refine_edges(
            linear,
            np.asarray(corners),
            modules,
            camera,
            iterations,
            gamma=gamma,
            edge_offset_px=self.cfg.edge_offset_px,
            bits=bits,
        )

    @property
    def modules(self) -> int:
        """A marker's side in modules, border included (``markerSize + 2``)."""
        return int(self._dictionary.markerSize) + 2

    def cells(self, marker_id: int) -> NDArray[np.bool_]:
        """Marker ``marker_id``'s ``modules x modules`` cells, border included, True where
        white, in its own orientation (corner 0 at the top left)."""
        return self._bits(marker_id)

    def _solutions(
        self,
        image: NDArray[Any],
        gray: NDArray[np.uint8],
        pts: FloatArray,
        size: float,
        camera: CameraModel,
    ) -> tuple[PoseCandidate, ...]:
        """One detection's pose candidates with covariances: the compiled step
        (``pose_solutions.solve``), or the numpy forms for a lens it does not model."""
        obj = _object_points(float(size))
        clipped = clipped_near(image if image.ndim == 2 else gray, pts)
        if beyond_kernels(camera):
            cands = estimate_poses(pts, size, camera)
            if not cands:
                return cands
            return with_covariances(cands, gray, pts, obj, camera, self._noise_model, clipped)
        sols = solve_poses(pts, obj, camera, gray, self._noise_model, clipped)
        return tuple(PoseCandidate(T, e, c) for T, e, c in sols)

    def detect(self, frame: Frame, times: dict[str, float] | None = None) -> list[Detection]:
        """Markers in a frame, with poses in the frame's optical frame (``times``: as for
        ``detect_image``)."""
        return self.detect_frame(frame, times)[0]

    def detect_frame(
        self, frame: Frame, times: dict[str, float] | None = None
    ) -> tuple[list[Detection], NDArray[np.uint8]]:
        """``detect``'s detections and the prepared image they were found in (``detect_seen``)."""
        emitter = frame.metadata.get("emitter_on")
        return self.detect_seen(
            frame.image, frame.model, None if emitter is None else bool(emitter), times
        )
