"""``retrocam devices``: the RealSense and Kinect V2 cameras on the USB bus."""

from __future__ import annotations

import argparse
import json

from ..doctor import device_reports


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "devices",
        help="list connected RealSense and Kinect V2 cameras (USB speed, access, SDK)",
    )
    p.add_argument("--json", action="store_true", help="one JSON object per device")
    p.set_defaults(func=run)


def _yes_no(v: bool | None) -> str:
    return "?" if v is None else ("yes" if v else "no")


def run(args: argparse.Namespace) -> int:
    reports = device_reports()
    if args.json:
        for r in reports:
            print(json.dumps(r.to_json()))
        return 0
    if not reports:
        print("no RealSense or Kinect V2 found on the USB bus")
        return 0
    for r in reports:
        c = r.camera
        print(
            f"{c.model:<32} {c.id}  USB {c.port_path:<8} {c.speed:<6} serial {c.serial or '?':<14} "
            f"access {_yes_no(r.accessible):<3} SDK {_yes_no(r.sdk_sees_it)}"
        )
        for w in r.warnings:
            print(f"    warning: {w}")
    return 0
