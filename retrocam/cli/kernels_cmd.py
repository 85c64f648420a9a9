"""``retrocam kernels``: build the corner kernel ahead of time, or say whether it is built."""

from __future__ import annotations

import argparse
import os

from ..errors import RetrocamError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "kernels",
        help="build the corner kernel for this computer (start-up without numba)",
        description="Compile the edges refinement's kernel ahead of time for this processor "
        "(numba.pycc; needs numba and a C compiler, about 15 s of CPU, once). Every start "
        "then imports it instead of loading numba's cache: about 0.6 s of CPU less. "
        "Rebuild after upgrading retrocam, numba or numpy; until then numba is used.",
    )
    p.add_argument(
        "action", nargs="?", default="status", choices=["status", "build"], help="(default: status)"
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..corners import aot

    if args.action == "build":
        try:
            path = aot.build()
        except Exception as exc:  # the compiler's or numba's failure, reported in one line
            raise RetrocamError(f"building the corner kernel failed: {exc}") from exc
        print(f"built {path}")
        return 0
    module = aot.load()
    if module is None and os.environ.get("RETROCAM_AOT") == "0":
        print("RETROCAM_AOT=0 is set: numba is used")
        return 1
    if module is None:
        where = aot.directory()
        print(f"not built for this computer (key {aot.key()}; builds go to {where}): numba is used")
        return 1
    print(f"built for this computer: {module.__file__}")
    return 0
