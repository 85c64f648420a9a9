"""``retrocam eval``: detection probability vs distance, on recordings or the paper's grid in simulation."""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

from ..errors import ConfigError
from ..evaluation.distance import parse_source
from ..evaluation.grid import CAMERAS, LIGHTS, MATERIALS, TILTS, GridSpec, run_grid
from ..evaluation.plots import plot_probability
from ..evaluation.probability import STREAMS, bin_outcomes
from ..evaluation.report import write_report
from ..evaluation.run import describe, evaluate_pairs, recording_pairs, with_distances
from .progress import Progress


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "eval",
        help="detection probability vs distance (RGB, IR, fused), as in the paper",
        description="Per distance bin: frames captured, frames detected and p = detected / captured for "
        "RGB, IR and fused (a frame counts when either stream detects). --grid runs the paper's whole "
        "grid in simulation and writes figures and a markdown report.",
    )
    p.add_argument("recordings", nargs="*", metavar="RECORDING")
    p.add_argument("--bin", type=float, default=0.1, help="bin width in metres (default 0.1)")
    p.add_argument("--max", type=float, default=2.5, help="last bin edge in metres (default 2.5)")
    p.add_argument(
        "--distance", default="truth", help="truth | csv:FILE | estimated (default truth)"
    )
    p.add_argument(
        "--id",
        type=int,
        help="the marker to evaluate (default: every marker the ground truth knows, "
        "each at its own distance; any marker when there is no ground truth)",
    )
    p.add_argument("--plot", type=Path, help="write the plot (.png or .svg)")
    p.add_argument("--csv", type=Path, help="write the bins as CSV")
    p.add_argument("--json", action="store_true", help="print the bins as JSON")
    g = p.add_argument_group("grid")
    g.add_argument("--grid", action="store_true", help="run the paper's grid in simulation")
    g.add_argument("--out", type=Path, default=Path("paper-grid"), help="grid output directory")
    g.add_argument("--frames-per-bin", type=int, default=3)
    g.add_argument("--cameras", nargs="+", choices=CAMERAS, default=list(CAMERAS))
    g.add_argument("--materials", nargs="+", choices=MATERIALS, default=list(MATERIALS))
    g.add_argument("--lights", nargs="+", choices=LIGHTS, default=list(LIGHTS))
    g.add_argument("--tilts", nargs="+", type=float, default=list(TILTS))
    p.set_defaults(func=run)


def _write_csv(doc: dict[str, object], path: Path) -> None:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            ["lo_m", "hi_m", "captured", *(f"{s}_{k}" for s in STREAMS for k in ("detected", "p"))]
        )
        for b in doc["bins"]:  # type: ignore[attr-defined]
            w.writerow(
                [
                    b["lo"],
                    b["hi"],
                    b["captured"],
                    *(b[s][k] for s in STREAMS for k in ("detected", "p")),
                ]
            )


def run(args: argparse.Namespace) -> int:
    if args.bin <= 0 or args.max <= 0:
        raise ConfigError("--bin and --max: must be greater than 0")
    if args.grid:
        spec = GridSpec(
            tuple(args.cameras),
            tuple(args.materials),
            tuple(args.lights),
            tuple(args.tilts),
            bin_m=args.bin,
            max_m=args.max,
            frames_per_bin=args.frames_per_bin,
        )
        total = len(spec.setups()) * len(spec.distances())
        result = run_grid(spec, Progress(total, "grid"))
        for path in write_report(result, args.out):
            print(path)
        return 0
    if not args.recordings:
        raise ConfigError("give one or more recordings, or --grid")
    source, csv_path = parse_source(args.distance)
    outcomes = []
    for rec in args.recordings:
        pairs, markers = recording_pairs(Path(rec))
        found = evaluate_pairs(pairs, markers, args.id, Progress(0, f"evaluating {rec}"))
        outcomes += with_distances(found, source, csv_path)
    doc = bin_outcomes(outcomes, args.bin, args.max)
    if args.csv:
        _write_csv(doc, args.csv)
    if args.plot:
        plot_probability(doc, args.plot, ", ".join(Path(r).name for r in args.recordings))
    print(json.dumps(doc) if args.json else describe(doc))
    return 0
