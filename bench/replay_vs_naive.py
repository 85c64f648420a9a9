"""``retrocam replay`` against a plain OpenCV loop, as whole processes, on one bag.

Writes a realsense-ros bag of ``--pairs`` pairs (``/camera/camera/color/image_raw/compressed``,
1280x720 JPEG, and ``/camera/camera/infra1/image_rect_raw/compressed``, 848x480
mono8 JPEG, with camera_info and ``/tf_static``) from the frames of
``fakes/d435.mcap``, looped, into a temporary directory. Then runs, in turn,
``--runs`` times each:

- A: ``retrocam replay BAG`` (the whole program: start-up, detection with the
  default ``edges`` corners, covariances, fusion, the tracker, text output);
- B: ``python -m bench.naive_loop BAG`` (read, decode, grey, detectMarkers with
  SUBPIX, solvePnP IPPE, average; see that module).

and prints each run's CPU (user + system of the finished child, from
``resource.getrusage(RUSAGE_CHILDREN)``), its wall time, and the medians and
the median of the per-run ratios A/B. Both write their output to /dev/null.

Both are also run on a bag of 2 pairs: what that costs is each program's fixed
cost (interpreter, imports, for retrocam numba's cache load and the bag's
topics), and the difference, divided by the pairs between, its cost per pair.
On a short bag the fixed cost dominates the ratio; on a long one the ratio
tends to the ratio per pair.

Both programs are measured as installed: their modules' bytecode is written
first (``compileall``; pip does it when it installs a package). Without it, an
environment with ``PYTHONDONTWRITEBYTECODE`` set compiles retrocam's 94
modules from source in every process, 0.26 s of CPU that no installation pays.
retrocam's corner kernel is the one built ahead of time when ``retrocam kernels
build`` has been run (the first line says which), else numba's; ``--jit`` makes
it numba's either way (``RETROCAM_AOT=0``).

``--search roi`` and ``--opencv-threads 1`` are passed on to ``retrocam replay``
(the search in regions of interest; OpenCV on one thread).

    python -m bench.replay_vs_naive [--pairs 90] [--runs 5] [--keep DIR] [--jit]
        [--search full|roi] [--opencv-threads N]
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from retrocam.backends.replay import ReplayCamera
from retrocam.corners import aot
from retrocam.geometry import Transform

ROOT = Path(__file__).resolve().parent.parent
NS = "/camera/camera"


def write_bag(path: Path, pairs: int) -> Path:
    """A realsense-ros bag with JPEG colour and JPEG IR, ``pairs`` pairs at 30 fps."""
    sys.path.insert(0, str(ROOT))
    from tests.bags import LINK_TO_OPTICAL, BagBuilder

    bag = BagBuilder(path, ros=2)
    t0 = 1_700_000_000_000_000_000
    with ReplayCamera("src", source=ROOT / "fakes" / "d435.mcap", speed=0, loop=True) as cam:
        first = True
        for n in range(pairs):
            p = cam.read()
            if first:
                T_link_color = Transform(t=np.array([0.0, 0.015, 0.0])) @ LINK_TO_OPTICAL
                T_link_ir = T_link_color @ p.T_color_ir
                edges = [
                    ("camera_link", "camera_color_frame", Transform(t=T_link_color.t)),
                    ("camera_color_frame", "camera_color_optical_frame", Transform(T_link_color.R)),
                    ("camera_link", "camera_infra1_frame", Transform(t=T_link_ir.t)),
                    ("camera_infra1_frame", "camera_infra1_optical_frame", Transform(T_link_ir.R)),
                ]
                bag.tf("/tf_static", t0, edges)
                first = False
            stamp = t0 + n * 33_333_333
            for stream, frame, fmt, delay in (
                ("color", p.color, "rgb8; jpeg compressed bgr8", 4_000_000),
                ("infra1", p.ir, "mono8; jpeg compressed ", 3_000_000),
            ):
                fid = f"camera_{stream}_optical_frame"
                image = f"{NS}/{stream}/{'image_raw' if stream == 'color' else 'image_rect_raw'}"
                bag.compressed(f"{image}/compressed", stamp + delay, stamp, fid, frame.image, fmt)
                bag.camera_info(
                    f"{NS}/{stream}/camera_info", stamp + delay + 1, stamp, fid, frame.model
                )
    bag.close()
    return path


def written(path: Path, pairs: int) -> Path:
    """``write_bag`` under a temporary name, renamed to ``path`` once complete (so that a
    run stopped midway leaves no half-written bag for ``--keep`` to reuse)."""
    partial = path.with_name(path.name + ".partial")
    shutil.rmtree(partial, ignore_errors=True)
    write_bag(partial, pairs)
    partial.rename(path)
    return path


def run(cmd: list[str]) -> tuple[float, float]:
    """CPU seconds (user + system) and wall seconds of one whole child process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return cpu, wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=90)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument(
        "--keep",
        type=Path,
        help="write the bags here and keep them (bags already there are reused)",
    )
    ap.add_argument("--jit", action="store_true", help="numba's kernel even if one is built")
    ap.add_argument("--search", choices=["full", "roi"], help="retrocam replay --search")
    ap.add_argument("--opencv-threads", type=int, help="retrocam replay --opencv-threads")
    args = ap.parse_args()
    extra = [] if args.search is None else ["--search", args.search]
    if args.opencv_threads is not None:
        extra += ["--opencv-threads", str(args.opencv_threads)]
    print(f"retrocam replay {' '.join(extra) or '(defaults)'}")
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    )
    if args.jit:
        os.environ["RETROCAM_AOT"] = "0"
    built = aot.import_from(aot.directory()) is not None and not args.jit
    print(f"corner kernel: {'built ahead of time' if built else 'numba (cached JIT)'}")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    subprocess.run(
        [sys.executable, "-m", "compileall", "-q", "retrocam", "bench"],
        check=True,
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
    )
    with tempfile.TemporaryDirectory() as tmp:
        where = args.keep or Path(tmp)
        bag, short = (
            path if path.exists() else written(path, n)
            for path, n in (
                (where / f"realsense-{args.pairs}", args.pairs),
                (where / "realsense-2", 2),
            )
        )
        python = sys.executable

        def commands(path: Path) -> tuple[list[str], list[str]]:
            return (
                [python, "-m", "retrocam", "replay", str(path), *extra],
                [python, "-m", "bench.naive_loop", str(path)],
            )

        a, b = commands(bag)
        sa, sb = commands(short)
        run(a)  # a warm-up each: the page cache, numba's cache
        run(b)
        rows, fixed = [], []
        for n in range(args.runs):
            (ca, wa), (cb, wb) = run(a), run(b)
            rows.append((ca, wa, cb, wb))
            fixed.append((run(sa)[0], run(sb)[0]))
            print(
                f"run {n + 1}: replay {ca:.2f} s CPU, {wa:.2f} s wall; naive {cb:.2f} s CPU, "
                f"{wb:.2f} s wall; CPU ratio {ca / cb:.2f}"
            )
    med = [statistics.median(col) for col in zip(*rows, strict=True)]
    ratio = statistics.median(r[0] / r[2] for r in rows)
    print(
        f"median of {args.runs} ({args.pairs} pairs): retrocam replay {med[0]:.2f} s CPU, "
        f"{med[1]:.2f} s wall; naive loop {med[2]:.2f} s CPU, {med[3]:.2f} s wall; "
        f"CPU ratio replay / naive {ratio:.2f}"
    )
    fa, fb = (statistics.median(col) for col in zip(*fixed, strict=True))
    per_a = (med[0] - fa) / (args.pairs - 2) * 1000
    per_b = (med[2] - fb) / (args.pairs - 2) * 1000
    print(
        f"fixed cost (a 2-pair bag): replay {fa:.2f} s CPU, naive {fb:.2f} s; per pair beyond: "
        f"replay {per_a:.1f} ms CPU, naive {per_b:.1f} ms, ratio {per_a / per_b:.2f}"
    )


if __name__ == "__main__":
    main()
