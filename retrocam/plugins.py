"""Named, configurable parts (outputs, stages): a name → options + lazily imported class table.

Both ``outputs:`` and ``stages:`` are lists in the configuration, each entry a
kind's name or a one-key mapping from the kind to its options::

    outputs:
      - stdout                 # a kind with all options at their defaults
      - jsonl: poses.jsonl     # the short form fills the kind's ``short_field``
      - jsonl: {path: poses.jsonl, append: true}

A kind's options are a dataclass that imports nothing heavy, so a file can be
checked without the libraries an output or stage needs at run time; the class
that does the work is named as ``module:Class`` and imported only when built.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import ConfigError
from .schema import parse


@dataclass(frozen=True)
class Kind:
    """One kind of part.

    Attributes:
        options: the dataclass its options are parsed into.
        target: ``module:Class`` of the implementation, imported when it is built.
        short_field: the option a bare value fills (``jsonl: FILE`` fills ``path``).
        doc: one line on what it does, for the configuration reference.
    """

    options: type
    target: str
    short_field: str | None = None
    doc: str = ""

    def load(self) -> Callable[..., Any]:
        """Import the implementation."""
        module_name, _, attr = self.target.partition(":")
        factory: Callable[..., Any] = getattr(importlib.import_module(module_name), attr)
        return factory


@dataclass(frozen=True)
class Entry:
    """One parsed list entry: the kind's name, its options, and keys the caller took out."""

    kind: str
    options: Any
    common: dict[str, Any]


def parse_entries(
    data: Any,
    path: str,
    kinds: Mapping[str, Kind],
    base_dir: Path | None = None,
    common_keys: tuple[str, ...] = (),
    noun: str = "kind",
) -> list[Entry]:
    """Validate a list of kinds (``noun`` names them in errors: ``unknown output 'x'``).

    ``common_keys`` are taken out of each entry's options unparsed, for the caller.
    """
    if data is None:
        return []
    if not isinstance(data, list):
        msg = f"{path}: expected a list, got {data!r}"
        raise ConfigError(msg)
    out: list[Entry] = []
    for i, entry in enumerate(data):
        where = f"{path}[{i}]"
        if isinstance(entry, str):
            name, opts = entry, None
        elif isinstance(entry, dict) and len(entry) == 1:
            name, opts = next(iter(entry.items()))
        else:
            msg = f"{where}: expected a name or a one-key mapping such as {{jsonl: FILE}}"
            raise ConfigError(msg)
        if name not in kinds:
            msg = f"{where}: unknown {noun} {name!r}; known: {', '.join(kinds)}"
            raise ConfigError(msg)
        kind = kinds[name]
        if not isinstance(opts, dict | type(None)):
            if kind.short_field is None:
                msg = f"{where}.{name}: expected a mapping of options, got {opts!r}"
                raise ConfigError(msg)
            opts = {kind.short_field: opts}
        opts = dict(opts or {})
        common = {k: opts.pop(k) for k in common_keys if k in opts}
        options: Any = parse(kind.options, opts, f"{where}.{name}", base_dir=base_dir)
        out.append(Entry(name, options, common))
    return out
