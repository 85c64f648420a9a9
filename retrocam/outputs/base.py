"""The output interface and the ``outputs:`` configuration list.

``outputs`` is a list; each entry is either a kind's name (``stdout``) or a
one-key mapping from the kind to its options::

    outputs:
      - stdout                      # the output contract, one JSON line per pair
      - text                        # one human-readable line per pair
      - jsonl: {path: poses.jsonl, append: true}
      - jsonl: poses.jsonl          # the short form gives the path
      - record: {path: /data/retrocam, max_size_mb: 1024, max_duration_s: 600}
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from ..errors import ConfigError
from ..result import PairResult
from ..schema import parse


class Output(Protocol):
    """Receives every result, in order per camera, from one thread at a time."""

    name: str

    def write(self, result: PairResult) -> None:
        """Take one result."""

    def flush(self) -> None:
        """Push buffered data to its destination."""

    def close(self) -> None:
        """Flush and release resources; idempotent."""


@dataclass(frozen=True)
class OutputConfig:
    """One configured output: its kind and its validated options."""

    kind: str
    options: Any


@dataclass(frozen=True)
class _Kind:
    options: type
    short_field: str | None
    factory: Callable[[Any], Output]


def _kinds() -> dict[str, _Kind]:
    from .jsonl import JsonlFileOptions, JsonlFileOutput, StdoutOptions, StdoutOutput
    from .record import RecordOptions, RecordOutput
    from .text import TextOptions, TextOutput

    return {
        "stdout": _Kind(StdoutOptions, None, StdoutOutput),
        "jsonl": _Kind(JsonlFileOptions, "path", JsonlFileOutput),
        "text": _Kind(TextOptions, None, TextOutput),
        "record": _Kind(RecordOptions, "path", RecordOutput),
    }


def parse_outputs(
    data: Any, path: str = "outputs", base_dir: Path | None = None
) -> tuple[OutputConfig, ...]:
    """Validate the ``outputs`` list."""
    kinds = _kinds()
    if data is None:
        return ()
    if not isinstance(data, list):
        msg = f"{path}: expected a list of outputs, got {data!r}"
        raise ConfigError(msg)
    out = []
    for i, entry in enumerate(data):
        where = f"{path}[{i}]"
        if isinstance(entry, str):
            kind, opts = entry, None
        elif isinstance(entry, dict) and len(entry) == 1:
            kind, opts = next(iter(entry.items()))
        else:
            msg = f"{where}: expected an output name or a one-key mapping such as {{jsonl: FILE}}"
            raise ConfigError(msg)
        if kind not in kinds:
            msg = f"{where}: unknown output {kind!r}; known: {', '.join(kinds)}"
            raise ConfigError(msg)
        spec = kinds[kind]
        if not isinstance(opts, dict | type(None)):
            if spec.short_field is None:
                msg = f"{where}.{kind}: expected a mapping of options, got {opts!r}"
                raise ConfigError(msg)
            opts = {spec.short_field: opts}
        out.append(
            OutputConfig(kind, parse(spec.options, opts, f"{where}.{kind}", base_dir=base_dir))
        )
    return tuple(out)


def build_outputs(configs: Sequence[OutputConfig]) -> list[Output]:
    """Create the outputs; a failure closes those already created and raises."""
    kinds = _kinds()
    made: list[Output] = []
    try:
        for cfg in configs:
            made.append(kinds[cfg.kind].factory(cfg.options))
    except BaseException:
        for o in made:
            o.close()
        raise
    return made
