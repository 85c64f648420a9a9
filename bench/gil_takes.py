"""How often a pair's detection gives up Python's interpreter lock, and on which lines.

Every time a call gives up the lock (an OpenCV call, a numpy call that does,
a blocking read) the thread must take it back, and beside other busy Python
threads that is where a pair's CPU and wall time go (retrocam/small_arrays.py
and docs/performance-and-accuracy.md, "The interpreter lock given up by
small numpy calls"). This counts it exactly: a perf uprobe on CPython's
``take_gil``, read per thread with ``perf_event_open``, around every line the
pair runs (``sys.settrace``), and charged to the innermost line of retrocam's
own code. It runs the live benchmark's stand-in scenes (the simulator's
renders of a sensor preset, played back and forth, every marker tracked in
place) through ``PairProcessor.process`` and the ``tracker`` stage on one
thread, colour already grey as when no output shows colour.

Needs Linux, root (or ``perf_event_paranoid`` at most 1 with uprobe access)
and ``perf`` to place the probe the first time:

    perf probe -x "$(python -c 'import sysconfig as s; print(s.get_config_var("LIBDIR"))')/libpython3.11.so" take_gil
    python -m bench.gil_takes [--sensor d435|kinect2] [--pairs 60]

The tracing slows the pair a hundredfold; the counts do not depend on speed.
"""

from __future__ import annotations

import argparse
import ctypes
import os
import platform
import struct
import sys
import threading
from collections import Counter
from dataclasses import replace
from pathlib import Path
from types import FrameType
from typing import Any

import cv2

from retrocam.backends.synthetic import SyntheticCamera
from retrocam.config import DetectionConfig
from retrocam.detect import MarkerDetector
from retrocam.detector_config import MarkersConfig
from retrocam.dictionary import load_dictionary
from retrocam.frames import FramePair
from retrocam.pipeline.processor import PairProcessor
from retrocam.search import SearchConfig
from retrocam.stages.registry import StageConfig, build_stages
from retrocam.stages.tracker import TrackerOptions
from tests.backends.scene_cycle import scene_of

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = str(ROOT / "retrocam")
EVENTS = (Path("/sys/kernel/tracing/events"), Path("/sys/kernel/debug/tracing/events"))
#: Where takes are charged when no line of retrocam's is on the stack.
OUTSIDE = ("(outside retrocam)", 0)
_PERF_TYPE_TRACEPOINT = 2
_SYS_PERF_EVENT_OPEN = 298  # x86_64


class _Attr(ctypes.Structure):
    # struct perf_event_attr up to config2 (PERF_ATTR_SIZE_VER1, 72 bytes), zeros after.
    _fields_ = [
        ("type", ctypes.c_uint32),
        ("size", ctypes.c_uint32),
        ("config", ctypes.c_uint64),
        ("sample_period", ctypes.c_uint64),
        ("sample_type", ctypes.c_uint64),
        ("read_format", ctypes.c_uint64),
        ("flags", ctypes.c_uint64),
        ("wakeup_events", ctypes.c_uint32),
        ("bp_type", ctypes.c_uint32),
        ("config1", ctypes.c_uint64),
        ("config2", ctypes.c_uint64),
        ("reserved", ctypes.c_uint64 * 8),
    ]


def take_gil_counter() -> int:
    """A counter of this thread's ``take_gil`` calls (a file descriptor to ``os.read``)."""
    if platform.machine() != "x86_64":
        raise SystemExit("gil_takes: perf_event_open's system call number is x86_64's")
    ids = [d / "take_gil" / "id" for d in EVENTS for d in d.glob("probe_libpython*")]
    found = [p for p in ids if p.exists()]
    if not found:
        raise SystemExit("gil_takes: no take_gil uprobe; place one with perf probe (see --help)")
    attr = _Attr(type=_PERF_TYPE_TRACEPOINT, size=72, config=int(found[0].read_text()))
    libc = ctypes.CDLL(None, use_errno=True)
    fd = libc.syscall(_SYS_PERF_EVENT_OPEN, ctypes.byref(attr), 0, -1, -1, 0)
    if fd < 0:
        raise SystemExit(f"gil_takes: perf_event_open: {os.strerror(ctypes.get_errno())}")
    return int(fd)


def _ours(frame: FrameType | None) -> tuple[str, int] | None:
    while frame is not None:
        if frame.f_code.co_filename.startswith(PACKAGE):
            return frame.f_code.co_filename, frame.f_lineno
        frame = frame.f_back
    return None


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--sensor", choices=("d435", "kinect2"), default="d435")
    ap.add_argument("--pairs", type=int, default=60)
    ap.add_argument("--lines", type=int, default=15, help="how many lines to list")
    args = ap.parse_args()
    fd = take_gil_counter()
    cv2.setNumThreads(1)

    with SyntheticCamera("cam", preset=args.sensor, speed=0) as cam:
        renders = [cam.render(k) for k in range(30)]
    renders = [_grey(p) for p in renders]
    dictionary = load_dictionary("DICT_4X4_50")
    det = DetectionConfig()
    proc = PairProcessor(
        MarkerDetector(dictionary, MarkersConfig(), det.color, "color", "detection.color"),
        MarkerDetector(dictionary, MarkersConfig(), det.ir, "ir", "detection.ir"),
        search=SearchConfig(),
    )
    (stage,) = build_stages((StageConfig("tracker", TrackerOptions()),), args.sensor)

    base = renders[0].stamp_ns

    def pair(n: int) -> FramePair:
        r = renders[scene_of(n, 30, True)]
        stamp = base + round(n * 1e9 / 30)
        return replace(
            r,
            seq=n,
            color=replace(r.color, stamp_ns=stamp, host_stamp_ns=stamp),
            ir=replace(r.ir, stamp_ns=stamp, host_stamp_ns=stamp),
        )

    warm = 240  # the tracks settle and every search variant is made, as in the live benchmark
    for n in range(warm):
        stage.process(proc.process(pair(n)))

    lines: Counter[tuple[str, int]] = Counter()
    state: dict[str, Any] = {"at": OUTSIDE, "count": 0}
    me = threading.get_ident()

    def read() -> int:
        return int(struct.unpack("q", os.read(fd, 8))[0])

    def tracer(frame: FrameType, event: str, _arg: object) -> Any:
        if threading.get_ident() != me:
            return None
        now = read()
        if now > state["count"]:
            lines[state["at"]] += now - state["count"]
        # After a return, the caller's line runs on: what it calls next is its own.
        state["at"] = _ours(frame.f_back if event == "return" else frame) or OUTSIDE
        # A read gives up the lock too, and takes it back once it has its value.
        state["count"] = read() + 1
        return tracer

    state["count"] = read() + 1
    sys.settrace(tracer)
    for n in range(warm, warm + args.pairs):
        stage.process(proc.process(pair(n)))
    sys.settrace(None)

    total = sum(lines.values())
    print(
        f"{args.sensor}: {total / args.pairs:.2f} lock takes per pair over {args.pairs} pairs "
        "(detection of both streams, fusion and the tracker, one thread)"
    )
    for (path, line), n in lines.most_common(args.lines):
        if (path, line) == OUTSIDE:
            print(f"  {n / args.pairs:6.2f}  {path}")
            continue
        text = Path(path).read_text().splitlines()[line - 1].strip()
        print(f"  {n / args.pairs:6.2f}  {Path(path).relative_to(ROOT)}:{line}  {text[:80]}")


def _grey(p: FramePair) -> FramePair:
    c = p.color
    grey = cv2.cvtColor(c.image, cv2.COLOR_BGR2GRAY)
    return replace(p, color=replace(c, image=grey, metadata={**c.metadata, "decoded_grey": True}))


if __name__ == "__main__":
    main()
