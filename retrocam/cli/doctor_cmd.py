"""``retrocam doctor``: check the whole camera setup, one line per check with a fix."""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict

from ..doctor import run_checks

_MARK = {"ok": "ok  ", "warn": "WARN", "fail": "FAIL", "skip": "--  "}


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("doctor", help="check SDKs, drivers, udev rules, USB ports and metadata")
    p.add_argument("--json", action="store_true", help="one JSON object per check")
    p.add_argument(
        "--no-stream", action="store_true", help="skip the check that streams a RealSense"
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    checks = run_checks(stream_check=not args.no_stream)
    for c in checks:
        if args.json:
            print(json.dumps(asdict(c)))
            continue
        print(f"{_MARK[c.status]} {c.name}: {c.message}")
        if c.fix and c.status in ("warn", "fail"):
            print(f"       fix: {c.fix}")
    return 1 if any(c.status == "fail" for c in checks) else 0
