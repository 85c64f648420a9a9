"""Marker corner accuracy of every refinement, on real photos and on renders.

Real photos (tests/data/charuco_real: three 640x480 photos of a printed
ChArUco board and the camera's calibration): the reference is the board pose
solved from the chessboard corners (``CharucoDetector``, then ``cornerSubPix``,
which places these saddle points without bias), projected to where every
marker corner truly is. For each refinement, over all markers of the three
photos, it prints:

- size bias: mean side of the detected marker over the reference's, minus 1;
- corner RMS: distance of detected corners from the reference, px;
- distance error: the marker distance of the IPPE pose from the detected
  corners over the reference distance, minus 1 (mean, and worst marker).

Renders (the simulator, both presets, both streams): a 15 cm marker at
0.5-2.5 m and 0-60 degrees of tilt; the same figures against the exact
projected corners and true distance. Also the refinement's own cost per marker.

    python -m bench.corner_accuracy [--quick]
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from retrocam.camera_model import CameraModel
from retrocam.corners import COLOR_GAMMA, Lens, linear_lut, measure_black_shrink_px, refine_edges
from retrocam.detect import MarkerDetector
from retrocam.detector_config import MarkersConfig, StreamDetectorConfig
from retrocam.dictionary import load_dictionary
from retrocam.frames import MarkerTruth
from retrocam.geometry import FloatArray
from retrocam.sim.imaging import render_color, render_ir
from retrocam.sim.scene import facing
from retrocam.sim.sensors import preset

DATA = Path(__file__).resolve().parent.parent / "tests" / "data" / "charuco_real"
PHOTOS = ("img_00.jpg", "img_02.jpg", "img_03.jpg")
METHODS = ("none", "subpix", "contour", "apriltag", "edges")
BOARD_DICT = "DICT_6X6_250"
BOARD_SQUARES = (5, 7)
SQUARE_M = 0.04
MARKER_M = 0.02
SIM_DICT = "DICT_4X4_50"
SIM_SIZE_M = 0.15


@dataclass(frozen=True)
class PhotoReference:
    """One real photo with where its markers truly are.

    Attributes:
        name: file name.
        image: the photo (BGR).
        camera: its calibration.
        corners_px: marker id to its (4, 2) reference corners.
        distance_m: marker id to the distance of its centre from the camera.
        R_cam_board: the board's rotation in the camera frame.
        t_cam_board: the board's origin in the camera frame.
    """

    name: str
    image: np.ndarray
    camera: CameraModel
    corners_px: dict[int, FloatArray]
    distance_m: dict[int, float]
    R_cam_board: FloatArray
    t_cam_board: FloatArray


@dataclass(frozen=True)
class Errors:
    """Corner errors of one refinement over a set of markers."""

    size_bias: float
    corner_rms_px: float
    distance_bias: float
    distance_worst: float
    markers: int

    @classmethod
    def of(cls, pairs: list[tuple[FloatArray, FloatArray, float, float]]) -> Errors:
        """From (detected corners, reference corners, detected distance, true distance) tuples."""
        size = [_side(d) / _side(r) - 1.0 for d, r, _, _ in pairs]
        sq = [np.sum((d - r) ** 2, axis=1) for d, r, _, _ in pairs]
        dist = [dd / dr - 1.0 for _, _, dd, dr in pairs if np.isfinite(dd)]
        return cls(
            float(np.mean(size)),
            float(np.sqrt(np.mean(np.concatenate(sq)))),
            float(np.mean(dist)),
            float(dist[int(np.argmax(np.abs(dist)))]),
            len(pairs),
        )


def _side(c: FloatArray) -> float:
    return float(np.mean(np.linalg.norm(c - np.roll(c, -1, axis=0), axis=1)))


def board() -> cv2.aruco.CharucoBoard:
    """The board in the photos: 5 x 7 squares of 40 mm, 20 mm DICT_6X6_250 markers."""
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_6X6_250)
    return cv2.aruco.CharucoBoard(BOARD_SQUARES, SQUARE_M, MARKER_M, d)


def photo_references(data: Path = DATA) -> list[PhotoReference]:
    """The three photos, each with its markers' reference corners from the chessboard corners."""
    camera = CameraModel.load(data / "camera.yml")
    b = board()
    detector = cv2.aruco.CharucoDetector(b)
    out = []
    for name in PHOTOS:
        image = cv2.imread(str(data / name))
        gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        ch_corners, ch_ids, _, _ = detector.detectBoard(gray)
        criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-4)
        ch_corners = cv2.cornerSubPix(gray, ch_corners, (5, 5), (-1, -1), criteria)
        obj = b.getChessboardCorners()[ch_ids.reshape(-1)]
        ok, rvec, tvec = cv2.solvePnP(obj, ch_corners, camera.K, camera.D)
        if not ok:
            msg = f"{name}: no board pose"
            raise RuntimeError(msg)
        R, _ = cv2.Rodrigues(rvec)
        corners, distance = {}, {}
        for marker_id, pts in zip(b.getIds(), b.getObjPoints(), strict=True):
            pts3 = np.asarray(pts, dtype=np.float64).reshape(4, 3)
            cam_pts = pts3 @ R.T + tvec.reshape(1, 3)
            corners[int(marker_id)] = camera.project(cam_pts)
            distance[int(marker_id)] = float(np.linalg.norm(cam_pts.mean(axis=0)))
        out.append(PhotoReference(name, image, camera, corners, distance, R, tvec.reshape(3)))
    return out


def detector(
    method: str,
    dictionary: str,
    size_m: float,
    stream: str = "color",
    edge_offset_px: float = 0.0,
    measure_edge_shift: bool = True,
) -> MarkerDetector:
    """retrocam's detector with ``method`` as its corner refinement."""
    cfg = StreamDetectorConfig(
        refinement=method,  # type: ignore[arg-type]
        edge_offset_px=edge_offset_px,
        measure_edge_shift=measure_edge_shift,
    )
    return MarkerDetector(
        load_dictionary(dictionary),
        MarkersConfig(dictionary=dictionary, size_m=size_m),
        cfg,
        stream,  # type: ignore[arg-type]
    )


def chessboard_edge_offset_px(refs: list[PhotoReference], gamma: float = COLOR_GAMMA) -> float:
    """How far the photos themselves move an edge outwards from black, px (median over edges).

    The chessboard's squares are black on white like the markers, and their
    corners (saddle points) are placed without bias, so the reference says
    where each square's edge truly is. Held against it, the halfway crossing
    that ``refine_edges`` uses shows what the optics, the camera's processing
    and the print do to an edge by themselves; ``edge_offset_px`` undoes it.
    """
    lut = (np.arange(256) / 255.0) ** gamma
    b = board()
    grid = b.getChessboardCorners()
    shifts = []
    for ref in refs:
        gray = cv2.cvtColor(ref.image, cv2.COLOR_BGR2GRAY)
        linear = lut[gray].astype(np.float32)
        proj = _reference_chessboard(ref, b)
        index = {(round(p[0] / SQUARE_M), round(p[1] / SQUARE_M)): k for k, p in enumerate(grid)}
        offsets = np.arange(-4.0, 4.001, 0.05)
        for (i, j), k in index.items():
            for di, dj in ((1, 0), (0, 1)):
                k2 = index.get((i + di, j + dj))
                if k2 is None:
                    continue
                a, c = proj[k], proj[k2]
                along = (c - a) / np.linalg.norm(c - a)
                normal = np.array([along[1], -along[0]])
                ts = np.linspace(0.35, 0.65, 7)  # the middle of the edge, away from the saddles
                pts = (a + ts[:, None, None] * (c - a)) + offsets[None, :, None] * normal
                pts = pts.astype(np.float32)
                v = cv2.remap(linear, pts[..., 0], pts[..., 1], cv2.INTER_LINEAR).mean(axis=0)
                lo, hi = v[offsets < -2.5].mean(), v[offsets > 2.5].mean()
                crossing = _crossing(offsets, v, 0.5 * (lo + hi))
                if crossing is not None:
                    # Positive: the crossing lies on the white side (black looks larger).
                    shifts.append(crossing if hi > lo else -crossing)
    # The offset that moves the crossings back onto the true edges.
    return -float(np.median(shifts))


def _crossing(x: FloatArray, v: FloatArray, level: float) -> float | None:
    """Where ``v`` crosses ``level`` nearest ``x = 0``, linearly interpolated."""
    s = np.sign(v - level)
    ks = np.nonzero(s[:-1] != s[1:])[0]
    if len(ks) == 0:
        return None
    k = int(ks[np.argmin(np.abs(x[ks]))])
    return float(x[k] + (level - v[k]) / (v[k + 1] - v[k]) * (x[k + 1] - x[k]))


def _reference_chessboard(ref: PhotoReference, b: cv2.aruco.CharucoBoard) -> FloatArray:
    """Where every chessboard corner of the board lies in the photo, by the board pose."""
    return ref.camera.project(b.getChessboardCorners() @ ref.R_cam_board.T + ref.t_cam_board)


def bit_edge_shift_px(ref: PhotoReference) -> float:
    """The shift towards black that ``edge_shift`` measures on one photo's marker bits, px."""
    det = detector("edges", BOARD_DICT, MARKER_M, measure_edge_shift=False)
    found = det.detect_image(ref.image, ref.camera)
    lens = Lens.of(ref.camera)
    ideal = np.stack([lens.to_ideal(d.corners_px) for d in found])
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_6X6_250)
    bits = np.stack([cv2.aruco.generateImageMarker(d, f.id, 8, borderBits=1) > 127 for f in found])
    gray = cv2.cvtColor(ref.image, cv2.COLOR_BGR2GRAY)
    return measure_black_shrink_px(gray, linear_lut(COLOR_GAMMA), ideal, bits, lens)


def photo_errors(
    method: str,
    refs: list[PhotoReference],
    edge_offset_px: float = 0.0,
    measure_edge_shift: bool = True,
) -> Errors:
    """Errors of ``method`` over all markers of the photos."""
    det = detector(method, BOARD_DICT, MARKER_M, "color", edge_offset_px, measure_edge_shift)
    pairs = []
    for ref in refs:
        for d in det.detect_image(ref.image, ref.camera):
            if d.id not in ref.corners_px:
                continue
            dist = float(np.linalg.norm(d.best.T_cam_marker.t)) if d.best else float("nan")
            pairs.append((d.corners_px, ref.corners_px[d.id], dist, ref.distance_m[d.id]))
    return Errors.of(pairs)


def sim_poses(quick: bool = False) -> list[tuple[float, float]]:
    """(distance m, tilt degrees) of the rendered markers."""
    zs = (0.5, 1.5, 2.5) if quick else (0.5, 1.0, 1.5, 2.0, 2.5)
    tilts = (0.0, 30.0, 60.0) if quick else (0.0, 15.0, 30.0, 45.0, 60.0)
    return [(z, t) for z in zs for t in tilts]


def sim_errors(sensor: str, stream: str, method: str, poses: list[tuple[float, float]]) -> Errors:
    """Errors of ``method`` on rendered markers of one preset's stream."""
    p = preset(sensor)
    det = detector(method, SIM_DICT, SIM_SIZE_M, stream)
    model = p.color if stream == "color" else p.ir
    T_cam_color = p.T_color_ir.inverse() if stream == "ir" else None
    pairs = []
    for i, (z, tilt) in enumerate(poses):
        truth = facing((0.05, -0.03, z), yaw_deg=tilt, pitch_deg=5.0)
        markers = (MarkerTruth(7, truth, SIM_SIZE_M),)
        rng = np.random.default_rng(100 + i)
        if stream == "color":
            img = render_color(p, markers, SIM_DICT, rng, seed=i)
            T = truth
        else:
            img = render_ir(p, markers, SIM_DICT, rng, seed=i)
            T = T_cam_color @ truth if T_cam_color is not None else truth
        found = [d for d in det.detect_image(img, model) if d.id == 7]
        if not found:
            continue
        d = found[0]
        ref = model.project(T @ _object(SIM_SIZE_M))
        dist = float(np.linalg.norm(d.best.T_cam_marker.t)) if d.best else float("nan")
        pairs.append((d.corners_px, ref, dist, float(np.linalg.norm(T.t))))
    return Errors.of(pairs)


def photo_sized_errors(method: str, n: int = 8, side_px: float = 32.0) -> Errors:
    """Errors of ``method`` on D435 colour renders of a marker the size of the photos' markers.

    A DICT_6X6_250 marker about ``side_px`` wide, as on the photos, at 0-50
    degrees of tilt: the renders on which the simulator's optics are held
    against the photos.
    """
    p = preset("d435")
    det = detector(method, BOARD_DICT, SIM_SIZE_M)
    pairs = []
    for i in range(n):
        z = p.color.fx * SIM_SIZE_M / side_px * (1 + 0.05 * i)
        tilt = (0.0, 20.0, 35.0, 50.0)[i % 4]
        truth = facing(
            (0.1 * (i % 3 - 1), 0.05 * (i % 2), z), yaw_deg=tilt, pitch_deg=10.0 * (i % 2)
        )
        markers = (MarkerTruth(3, truth, SIM_SIZE_M),)
        img = render_color(p, markers, BOARD_DICT, np.random.default_rng(i), seed=i)
        found = [d for d in det.detect_image(img, p.color) if d.id == 3]
        if not found or found[0].best is None:
            continue
        ref = p.color.project(truth @ _object(SIM_SIZE_M))
        dist = float(np.linalg.norm(found[0].best.T_cam_marker.t))
        pairs.append((found[0].corners_px, ref, dist, float(np.linalg.norm(truth.t))))
    return Errors.of(pairs)


def _object(size_m: float) -> FloatArray:
    h = size_m / 2
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


def edge_cost_us(refs: list[PhotoReference], repeat: int = 50) -> dict[int, float]:
    """Microseconds ``refine_edges`` takes per marker, by markers per call (1, 4, all of a photo).

    The best of 5 runs of ``repeat`` calls each: other work on a shared
    machine only ever adds time.
    """
    det = detector("subpix", BOARD_DICT, MARKER_M)
    ref = refs[0]
    gray = cv2.cvtColor(ref.image, cv2.COLOR_BGR2GRAY)
    found = det.detect_image(gray)
    quads = np.stack([d.corners_px for d in found])
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_6X6_250)
    bits = np.stack([cv2.aruco.generateImageMarker(d, f.id, 8, borderBits=1) > 127 for f in found])
    out = {}
    for n in (1, 4, len(quads)):
        best = float("inf")
        for _ in range(5):
            t0 = time.perf_counter()
            for _ in range(repeat):
                refine_edges(gray, quads[:n], 8, ref.camera, gamma=COLOR_GAMMA, bits=bits[:n])
            best = min(best, (time.perf_counter() - t0) / repeat)
        out[n] = best / n * 1e6
    return out


def _row(name: str, e: Errors) -> str:
    return (
        f"| {name} | {100 * e.size_bias:+.2f} % | {e.corner_rms_px:.2f} px | "
        f"{100 * e.distance_bias:+.2f} % (worst {100 * e.distance_worst:+.2f} %) | {e.markers} |"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer renders (9 poses, not 25)")
    args = ap.parse_args()
    print(
        f"# {time.strftime('%Y-%m-%d')} {platform.machine()} {platform.processor() or ''}"
        f" {os.cpu_count()} cores, Python {platform.python_version()}, OpenCV {cv2.__version__},"
        f" numpy {np.__version__}"
    )
    refs = photo_references()
    print("\nReal photos (3 x 640x480, 20 mm DICT_6X6_250 markers):\n")
    print("| refinement | size bias | corner RMS | distance error | markers |")
    print("|---|---|---|---|---|")
    for m in METHODS:
        print(_row(m, photo_errors(m, refs)))
    print(_row("edges, measure_edge_shift false", photo_errors("edges", refs, 0.0, False)))
    offset = chessboard_edge_offset_px(refs)
    print(
        _row(
            f"edges, measure_edge_shift false, edge_offset_px {offset:.2f}",
            photo_errors("edges", refs, offset, False),
        )
    )
    shifts = ", ".join(f"{bit_edge_shift_px(r):.3f}" for r in refs)
    print(
        f"\nHow far the photos move edges towards black, px: {shifts} on each photo's marker bits"
        f" (corners/edge_shift.py, what `edges` undoes by default); {offset:.3f} on the chessboard's"
        " squares against the saddle points (chessboard_edge_offset_px)"
    )
    costs = edge_cost_us(refs)
    load = os.getloadavg()[0]
    print(
        "\nrefine_edges, us per marker: "
        + ", ".join(f"{c:.0f} with {n} a call" for n, c in costs.items())
        + f" (load average {load:.1f} on {os.cpu_count()} cores)"
    )
    print("\nD435 colour renders of 32 px DICT_6X6_250 markers, the photos' size (8 poses):\n")
    print("| refinement | size bias | corner RMS | distance error | markers |")
    print("|---|---|---|---|---|")
    for m in METHODS:
        print(_row(m, photo_sized_errors(m)))
    poses = sim_poses(args.quick)
    print(f"\nRenders (15 cm marker, {len(poses)} poses, 0.5-2.5 m, 0-60 degrees of tilt):\n")
    print("| preset | stream | refinement | size bias | corner RMS | distance error | markers |")
    print("|---|---|---|---|---|---|---|")
    for sensor in ("d435", "kinect2"):
        for stream in ("color", "ir"):
            for m in METHODS:
                row = _row(m, sim_errors(sensor, stream, m, poses))
                print(f"| {sensor} | {stream} {row}")


if __name__ == "__main__":
    main()
