"""The yardstick: a plain sequential OpenCV loop over a realsense-ros bag.

What anyone would write in an afternoon: read the bag with rosbags, decode each
JPEG, take grey, ``detectMarkers`` with SUBPIX corners, ``solvePnP`` (IPPE, the
first solution) per marker, move IR poses into the colour frame with the bag's
``/tf_static`` and average the two streams (translations and sign-aligned
quaternions), one printed line per pair. No covariances, no tracker, no
threads. ``bench/replay_vs_naive.py`` runs it beside ``retrocam replay``.

    python -m bench.naive_loop BAG [--size 0.15]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

NS = "/camera/camera"
COLOR, IR = f"{NS}/color/image_raw/compressed", f"{NS}/infra1/image_rect_raw/compressed"
INFO = {COLOR: f"{NS}/color/camera_info", IR: f"{NS}/infra1/camera_info"}


def transform(tf: object) -> np.ndarray:
    q, t = tf.transform.rotation, tf.transform.translation  # type: ignore[attr-defined]
    T = np.eye(4)
    x, y, z, w = q.x, q.y, q.z, q.w
    T[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    T[:3, 3] = [t.x, t.y, t.z]
    return T


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bag", type=Path)
    ap.add_argument("--size", type=float, default=0.15)
    args = ap.parse_args()
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    detector = cv2.aruco.ArucoDetector(dictionary, params)
    s = args.size / 2
    obj = np.array([[-s, s, 0], [s, s, 0], [s, -s, 0], [-s, -s, 0]], dtype=np.float64)
    cams: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    edges: dict[str, tuple[str, np.ndarray]] = {}  # child -> (parent, T_parent_child)
    pending: dict[int, dict[str, dict[int, tuple[np.ndarray, np.ndarray]]]] = {}
    with AnyReader([args.bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/tf_static":
                for tf in msg.transforms:
                    edges[tf.child_frame_id] = (tf.header.frame_id, transform(tf))
            elif conn.topic in INFO.values():
                cams[conn.topic] = (msg.k.reshape(3, 3), np.asarray(msg.d))
            elif conn.topic in INFO and INFO[conn.topic] in cams:
                img = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_UNCHANGED)
                grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img
                corners, ids, _ = detector.detectMarkers(grey)
                K, D = cams[INFO[conn.topic]]
                poses = {}
                for c, i in zip(corners, [] if ids is None else ids.ravel(), strict=True):
                    ok, rvec, tvec = cv2.solvePnP(obj, c[0], K, D, flags=cv2.SOLVEPNP_IPPE_SQUARE)
                    if ok:
                        poses[int(i)] = (cv2.Rodrigues(rvec)[0], tvec.ravel())
                stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                pending.setdefault(stamp, {})[conn.topic] = poses
                if len(pending[stamp]) == 2:
                    fuse(stamp, pending.pop(stamp), color_from_ir(edges))


def color_from_ir(edges: dict[str, tuple[str, np.ndarray]]) -> np.ndarray:
    def to_root(frame: str) -> np.ndarray:
        T = np.eye(4)
        while frame in edges:
            parent, T_parent_frame = edges[frame]
            T, frame = T_parent_frame @ T, parent
        return T

    c, i = to_root("camera_color_optical_frame"), to_root("camera_infra1_optical_frame")
    return np.linalg.inv(c) @ i


def fuse(stamp: int, streams: dict[str, dict], T: np.ndarray) -> None:
    out = []
    for marker_id in sorted(set(streams[COLOR]) | set(streams[IR])):
        ts, qs = [], []
        for topic in (COLOR, IR):
            if marker_id in streams[topic]:
                R, t = streams[topic][marker_id]
                if topic == IR:
                    R, t = T[:3, :3] @ R, T[:3, :3] @ t + T[:3, 3]
                q = quaternion(R)
                qs.append(q if not qs or q @ qs[0] >= 0 else -q)
                ts.append(t)
        q = np.mean(qs, axis=0)
        t = np.round(np.mean(ts, axis=0), 4).tolist()
        out.append(f"{marker_id} t={t} q={np.round(q / np.linalg.norm(q), 4).tolist()}")
    print(stamp, "; ".join(out))


def quaternion(R: np.ndarray) -> np.ndarray:
    rvec = cv2.Rodrigues(R)[0].ravel()
    angle = float(np.linalg.norm(rvec))
    axis = rvec / angle if angle > 0 else np.zeros(3)
    return np.array([*(axis * np.sin(angle / 2)), np.cos(angle / 2)])


if __name__ == "__main__":
    main()
