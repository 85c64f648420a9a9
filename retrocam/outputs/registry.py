"""Output kinds by name, the ``outputs:`` list, and building outputs from it.

::

    outputs:
      - stdout                      # the output contract, one JSON line per pair
      - text                        # one human-readable line per pair
      - jsonl: {path: poses.jsonl, append: true, queue: {size: 128, policy: drop_oldest}}
      - jsonl: poses.jsonl          # the short form gives the path
      - record: {path: /data/retrocam, max_size_mb: 1024, max_duration_s: 600}
      - zenoh: {ros2: rmw_zenoh}   # listens on tcp/127.0.0.1:7448, connects a router on 7447
      - foxglove                    # a live view on ws://127.0.0.1:8765 (docs/live-view.md)

Every output takes a ``queue`` key besides its own options (``OutputQueueConfig``).
Its default policy is the kind's: ``block`` for files and recordings, which
must not lose what a recording replays; ``drop_oldest`` for publishers, where
a late result is worth less than a fresh one. Adding an output is one module
with an ``Output`` subclass and its options dataclass, plus one line in
``OUTPUT_KINDS``.
"""

from __future__ import annotations

import importlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import ConfigError
from ..foxglove.options import FoxgloveOptions
from ..plugins import Kind, parse_entries
from ..schema import parse
from ..transport.zenoh_config import ZenohOptions
from .base import Output, OutputConfig, OutputQueueConfig, QueuePolicy
from .jsonl import JsonlFileOptions, StdoutOptions
from .record import RecordOptions
from .text import TextOptions


@dataclass(frozen=True)
class OutputKind(Kind):
    """An output kind and the queue policy it gets unless configured otherwise."""

    policy: QueuePolicy = "block"


OUTPUT_KINDS: dict[str, OutputKind] = {
    "stdout": OutputKind(
        StdoutOptions, "retrocam.outputs.jsonl:StdoutOutput", doc="the output contract on stdout"
    ),
    "jsonl": OutputKind(
        JsonlFileOptions, "retrocam.outputs.jsonl:JsonlFileOutput", "path", "the contract in a file"
    ),
    "text": OutputKind(
        TextOptions, "retrocam.outputs.text:TextOutput", doc="one readable line per pair"
    ),
    "record": OutputKind(
        RecordOptions, "retrocam.outputs.record:RecordOutput", "path", "rotating MCAP recordings"
    ),
    "zenoh": OutputKind(
        ZenohOptions,
        "retrocam.outputs.zenoh:ZenohOutput",
        doc="results and status on Zenoh, plus remote control",
        policy="drop_oldest",
    ),
    "foxglove": OutputKind(
        FoxgloveOptions,
        "retrocam.outputs.foxglove:FoxgloveOutput",
        doc="a live view in Foxglove (WebSocket): images, annotations, 3D markers, TF",
        policy="drop_oldest",
    ),
}


def output_kinds() -> dict[str, OutputKind]:
    """Every output kind by name."""
    return dict(OUTPUT_KINDS)


def parse_outputs(
    data: Any, path: str = "outputs", base_dir: Path | None = None
) -> tuple[OutputConfig, ...]:
    """Validate the ``outputs`` list."""
    entries = parse_entries(
        data, path, OUTPUT_KINDS, base_dir, common_keys=("queue",), noun="output"
    )
    out = []
    claimed: dict[str, int] = {}
    for i, e in enumerate(entries):
        queue = parse(OutputQueueConfig, e.common.get("queue"), f"{path}[{i}].{e.kind}.queue")
        if queue.policy is None:
            queue = OutputQueueConfig(queue.size, OUTPUT_KINDS[e.kind].policy)
        for what in _destinations(e.kind, e.options):
            if what in claimed:
                msg = (
                    f"{path}[{i}].{e.kind}: {what} is also written by {path}[{claimed[what]}]; "
                    "two outputs on one destination lose data"
                )
                raise ConfigError(msg)
            claimed[what] = i
        out.append(OutputConfig(e.kind, e.options, queue))
    return tuple(out)


def _destinations(kind: str, options: Any) -> list[str]:
    """What an output writes to, for finding two outputs on one destination."""
    if kind in ("stdout", "text"):
        # Both on standard output is a choice (whole lines, one kind after the other);
        # one kind twice would print every line twice.
        return [f"standard output ({kind})"]
    if kind == "jsonl":
        return [f"the file {Path(options.path).resolve()}"]
    if kind == "record":
        return [f"the recordings {Path(options.path).resolve() / options.prefix}_*"]
    if kind == "zenoh":
        return [f"the endpoint {e}" for e in options.listen]
    if kind == "foxglove" and options.port != 0:
        # One port, one server; port 0 takes any free port, so such outputs never collide.
        return [f"the port {options.port} (a Foxglove server)"]
    return []


def preflight(configs: Sequence[OutputConfig], path: str = "outputs") -> None:
    """What can be checked of the outputs without creating them (and so without
    touching what running outputs hold): the libraries they need, and whether
    their files and directories can be written. A reload runs this before it
    stops the running configuration.

    Raises:
        ConfigError: the first output that could not start, with why.
    """
    for i, cfg in enumerate(configs):
        where = f"{path}[{i}].{cfg.kind}"
        module = OUTPUT_KINDS[cfg.kind].target.partition(":")[0]
        try:
            importlib.import_module(module)
        except ImportError as exc:
            msg = f"{where}: needs {exc.name}, which is not installed"
            if exc.name == "foxglove":
                msg += " (pip install 'retrocam[foxglove]')"
            raise ConfigError(msg) from None
        target: Path | None = None
        if cfg.kind == "jsonl":
            target = Path(cfg.options.path)
        elif cfg.kind == "record":
            target = Path(cfg.options.path) / ".write-check"
        if target is not None and (problem := _unwritable(target)):
            msg = f"{where}: {problem}"
            raise ConfigError(msg)


def _unwritable(path: Path) -> str | None:
    """Why ``path`` could not be written, or None; found by trying, as permission bits
    tell root nothing. An existing file is opened for appending (nothing changes); a
    missing one is created and removed again; missing directories stay created, as
    the output would create them anyway."""
    if path.is_fifo() or path.is_char_device():
        return None  # opened by the output itself (a FIFO waits for its reader there)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        existed = path.exists()
        with path.open("a"):
            pass
        if not existed:
            path.unlink()
    except OSError as exc:
        return f"{path} is not writable: {exc.strerror or exc}"
    return None


def build_outputs(configs: Sequence[OutputConfig]) -> list[Output]:
    """Create the outputs; a failure closes those already created and raises."""
    made: list[Output] = []
    try:
        for cfg in configs:
            try:
                factory = OUTPUT_KINDS[cfg.kind].load()
            except ImportError as exc:
                msg = f"output {cfg.kind!r} needs {exc.name}, which is not installed"
                extra = {"zenoh": "zenoh", "foxglove": "foxglove"}.get(exc.name or "")
                if extra:
                    msg += f": pip install 'retrocam[{extra}]'"
                raise ConfigError(msg) from None
            made.append(factory(cfg.options))
    except BaseException:
        for o in made:
            o.close()
        raise
    return made
