"""``retrocam detect``: markers (and poses) in still images."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from .. import MAX_IMAGE_PIXELS
from ..camera_model import CameraModel
from ..config import DetectionConfig
from ..detect import Detection, MarkerDetector
from ..detector_config import MarkersConfig
from ..dictionary import load_dictionary
from ..errors import ConfigError
from .arguments import metres


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "detect",
        help="detect markers in images",
        description="Detect ArUco markers in still images. With --camera-info and --size, also estimate "
        "each marker's pose (IPPE) in the camera's optical frame. Colour images use the colour "
        "detector; single-channel images (8- or 16-bit IR) the IR detector with its tone map.",
    )
    p.add_argument("images", nargs="+", metavar="IMAGE")
    p.add_argument(
        "--dictionary",
        default="DICT_4X4_50",
        help="name (DICT_4X4_50, ...) or dictionary YAML file",
    )
    p.add_argument("--camera-info", help="intrinsics: OpenCV FileStorage or ROS camera_info YAML")
    p.add_argument(
        "--size", type=metres(10.0), help="marker side in metres, at most 10 (needed for poses)"
    )
    p.add_argument("--json", action="store_true", help="one JSON object per image")
    p.set_defaults(func=run)


def _marker_json(det: Detection) -> dict[str, Any]:
    out: dict[str, Any] = {
        "id": det.id,
        "corners": [[round(float(x), 3), round(float(y), 3)] for x, y in det.corners_px],
    }
    if det.best is not None:
        out["t"] = [round(float(v), 6) for v in det.best.T_cam_marker.t]
        out["q"] = [round(float(v), 6) for v in det.best.T_cam_marker.quat]
        out["reproj_px"] = round(det.best.reproj_px, 3)
    return out


def _text(path: str, dets: list[Detection]) -> str:
    if not dets:
        return f"{path}: no markers"
    parts = []
    for d in dets:
        cx, cy = np.mean(d.corners_px, axis=0)
        pose = ""
        if d.best is not None:
            x, y, z = d.best.T_cam_marker.t
            pose = f" t=({x:.3f}, {y:.3f}, {z:.3f}) m"
        parts.append(f"#{d.id} at ({cx:.1f}, {cy:.1f}) px{pose}")
    return f"{path}: " + ", ".join(parts)


def run(args: argparse.Namespace) -> int:
    if (args.camera_info is None) != (args.size is None):
        msg = "--camera-info and --size go together (a pose needs both)"
        raise ConfigError(msg)
    if args.size is not None and not args.size > 0:
        msg = "--size: must be greater than 0"
        raise ConfigError(msg)
    dictionary = load_dictionary(args.dictionary)
    markers = MarkersConfig(size_m=args.size or 0.15)
    cfg = DetectionConfig()
    detectors = {
        "color": MarkerDetector(dictionary, markers, cfg.color, "color"),
        "ir": MarkerDetector(dictionary, markers, cfg.ir, "ir"),
    }
    failures = 0
    for name in args.images:
        try:
            image = cv2.imread(name, cv2.IMREAD_UNCHANGED) if Path(name).is_file() else None
        except cv2.error:  # OpenCV refuses an image over its pixel limit
            image = None
        if image is None:
            why = (
                "no such file"
                if not Path(name).exists()
                else (
                    f"not an image OpenCV can read, or larger than {MAX_IMAGE_PIXELS // 10**6} "
                    "megapixels"
                )
            )
            print(f"retrocam: error: {name}: cannot read this image: {why}", file=sys.stderr)
            failures += 1
            continue
        if image.ndim == 3 and image.shape[2] == 4:
            image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
        camera = None
        if args.camera_info:
            camera = CameraModel.load(args.camera_info, size=(image.shape[1], image.shape[0]))
            if camera.size != (image.shape[1], image.shape[0]):
                size = f"{image.shape[1]}x{image.shape[0]}"
                msg = (
                    f"{name} is {size} but {args.camera_info} is for {camera.width}x{camera.height}"
                )
                raise ConfigError(msg)
        if image.dtype not in (np.uint8, np.uint16):
            print(
                f"retrocam: error: {name}: {image.dtype} images are not supported", file=sys.stderr
            )
            failures += 1
            continue
        detector = detectors["color" if image.ndim == 3 else "ir"]
        dets = detector.detect_image(image, camera)
        if args.json:
            print(json.dumps({"image": name, "markers": [_marker_json(d) for d in dets]}))
        else:
            print(_text(name, dets))
    return 1 if failures else 0
