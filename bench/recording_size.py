"""What chunk compression and image storage do to a recording: its size and the writer's CPU.

Renders D435 pairs with the simulator (the default scene of the ``synthetic``
backend: 1280x720 colour, 848x480 Y8 IR, two markers) and writes them with
``RecordingWriter`` once per combination of image storage (``raw``, ``png``:
both lossless, ``jpeg``: colour JPEG, IR PNG) and chunk compression (``none``,
``zstd`` at the levels given, ``lz4``). For each it reports the file's size
and the CPU time of the writing thread per pair (image encoding, CDR,
chunk compression, CRCs, writes; ``close`` included), the median of
``--rounds`` rounds. The same pairs are written every time, so the sizes are
exact and only the CPU figures vary with the machine's load.

    python -m bench.recording_size [--pairs 20] [--rounds 3] [--zstd-levels 1 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

from retrocam.backends.synthetic import SyntheticCamera
from retrocam.frames import FramePair
from retrocam.recording import mcap_file
from retrocam.recording.writer import RecordingWriter, WriterOptions


def render(pairs: int) -> list[FramePair]:
    """``pairs`` rendered D435 pairs of the default scene."""
    with SyntheticCamera("d435", preset="d435", frames=pairs, speed=0) as cam:
        return list(cam.pairs())


def write_once(path: Path, pairs: list[FramePair], options: WriterOptions) -> tuple[int, float]:
    """(file size in bytes, CPU seconds of this thread) for writing ``pairs`` to ``path``."""
    start = time.thread_time()
    with RecordingWriter(path, options) as w:
        for pair in pairs:
            w.write_pair(pair)
    cpu = time.thread_time() - start
    return path.stat().st_size, cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=20)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--zstd-levels", type=int, nargs="+", default=[1, 3])
    args = ap.parse_args()
    pairs = render(args.pairs)
    chunkings: list[tuple[str, str, int | None]] = [("none", "none", None)]
    chunkings += [(f"zstd-{lvl}", "zstd", lvl) for lvl in args.zstd_levels]
    chunkings.append(("lz4", "lz4", None))
    print(f"{len(pairs)} D435 pairs, load average {os.getloadavg()[0]:.2f}")
    print(f"{'images':7} {'chunks':8} {'size MB':>8} {'MB/pair':>8} {'CPU ms/pair':>12}")
    default_level = mcap_file.ZSTD_LEVEL
    with tempfile.TemporaryDirectory() as tmp:
        n = 0
        for storage in ("none", "png", "jpeg"):
            for label, kind, level in chunkings:
                mcap_file.ZSTD_LEVEL = default_level if level is None else level
                options = WriterOptions.preset(storage, chunk_compression=kind)  # type: ignore[arg-type]
                sizes, cpus = [], []
                for _ in range(args.rounds):
                    n += 1
                    size, cpu = write_once(Path(tmp) / f"r{n}.mcap", pairs, options)
                    sizes.append(size)
                    cpus.append(cpu)
                size = sizes[0]
                cpu_ms = 1e3 * statistics.median(cpus) / len(pairs)
                images = "raw" if storage == "none" else storage
                print(
                    f"{images:7} {label:8} {size / 1e6:8.1f} {size / 1e6 / len(pairs):8.2f} "
                    f"{cpu_ms:12.1f}"
                )
    mcap_file.ZSTD_LEVEL = default_level


if __name__ == "__main__":
    main()
