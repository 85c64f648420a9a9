"""``retrocam backends``: every camera backend and whether it works here."""

from __future__ import annotations

import argparse
import json

from ..backends.registry import backend_statuses


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("backends", help="list camera backends and why any is unavailable")
    p.add_argument("--json", action="store_true", help="one JSON object per backend")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    for st in backend_statuses():
        if args.json:
            print(
                json.dumps(
                    {
                        "name": st.name,
                        "target": st.target,
                        "available": st.available,
                        "reason": st.reason,
                    }
                )
            )
        else:
            state = "available" if st.available else f"unavailable: {st.reason}"
            print(f"{st.name:<12} {state}  ({st.target})")
    return 0
