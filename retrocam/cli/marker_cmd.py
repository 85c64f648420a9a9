"""``retrocam marker``: print-ready ArUco markers and their cut mask for retroreflective foil."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..dictionary import load_dictionary
from ..errors import ConfigError
from ..markers_print import write_sheets


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "marker",
        help="write print-ready markers (SVG or PDF) and a cut mask for retroreflective foil",
        description="Markers at exact physical size with a quiet zone and a caption, laid out on "
        "A4 or letter pages. NAME-cut.svg/pdf holds only the white bits: the foil's shape.",
    )
    p.add_argument("ids", nargs="+", type=int, metavar="ID")
    p.add_argument(
        "--dictionary", default="DICT_4X4_50", help="name or YAML file (default DICT_4X4_50)"
    )
    p.add_argument(
        "--size", type=float, default=0.15, help="black square side in metres (default 0.15)"
    )
    p.add_argument(
        "--page", choices=["a4", "letter", "fit"], default="a4", help="fit: a page per marker"
    )
    p.add_argument("--quiet", type=float, default=1.0, help="quiet zone in modules (default 1)")
    p.add_argument("-o", "--output", required=True, help="FILE.svg or FILE.pdf")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.quiet < 0:
        raise ConfigError("--quiet: must not be negative")
    dictionary = load_dictionary(args.dictionary, Path.cwd())
    for path in write_sheets(
        args.ids, dictionary, args.dictionary, args.size, Path(args.output), args.page, args.quiet
    ):
        print(path)
    return 0
