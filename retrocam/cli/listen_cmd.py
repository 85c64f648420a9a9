"""``retrocam listen``: print what a daemon publishes (a first check from another machine)."""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from typing import Any

from .zenoh_client import add_session_arguments, client_config, need_zenoh


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "listen",
        help="print what a running daemon publishes on Zenoh",
        description="Subscribe to KEY (default: PREFIX/**) and print each sample as KEY PAYLOAD. "
        "ROS 2 CDR samples (marker_poses, marker_ids) are decoded.",
    )
    p.add_argument("key", nargs="?", help="key expression (default: retrocam/**)")
    add_session_arguments(p)
    p.add_argument("--count", type=int, help="exit after this many samples")
    p.add_argument("--duration", type=float, help="exit after this many seconds")
    p.set_defaults(func=run)


def _text(key: str, payload: bytes) -> str:
    """A sample as one line; a sample that does not decode says so instead."""
    try:
        return _decoded(key, payload)
    except Exception as exc:  # a foreign or damaged sample: show it, do not stop
        return f"<{len(payload)} bytes that do not decode: {type(exc).__name__}>"


def _decoded(key: str, payload: bytes) -> str:
    from ..ros2 import messages as ros2

    if key.endswith("/marker_poses"):
        msg = ros2.decode(payload, ros2.POSES_TYPE)
        poses = [
            [round(p.position.x, 4), round(p.position.y, 4), round(p.position.z, 4)]
            for p in msg.poses
        ]
        return f"PoseArray frame_id={msg.header.frame_id} positions={poses}"
    if key.endswith("/marker_ids"):
        return f"ids={list(ros2.decode(payload, ros2.IDS_TYPE).data)}"
    return payload.decode(errors="replace")


def run(args: argparse.Namespace) -> int:
    zl = need_zenoh()
    cfg = client_config(args)
    key = args.key or f"{cfg.prefix}/**"
    session = zl.open_session(cfg)
    seen = 0
    done = threading.Event()
    lock = threading.Lock()

    def on_sample(sample: Any) -> None:
        nonlocal seen
        with lock:
            if done.is_set():
                return
            k = str(sample.key_expr)
            try:
                print(k, _text(k, sample.payload.to_bytes()), flush=True)
            except BrokenPipeError:  # `retrocam listen | head`: the reader has gone
                # Nothing more can be written; send what Python would still flush at exit
                # to /dev/null, so the exit is quiet.
                os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
                done.set()
                return
            seen += 1
            if args.count is not None and seen >= args.count:
                done.set()

    sub = session.declare_subscriber(key, on_sample)
    print(
        f"listening on {key} via {', '.join(cfg.connect) or 'scouting'}",
        file=sys.stderr,
        flush=True,
    )
    deadline = None if args.duration is None else time.monotonic() + args.duration
    try:
        while not done.is_set():
            if deadline is not None and time.monotonic() >= deadline:
                break
            done.wait(0.1)
    except KeyboardInterrupt:
        pass
    finally:
        sub.undeclare()
        session.close()
    return 0 if args.count is None or seen >= args.count else 1
