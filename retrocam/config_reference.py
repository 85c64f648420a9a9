"""The configuration reference, docs/configuration.md, generated from the schema.

Every configuration section is a dataclass (see ``schema``), and each field
documents itself in its metadata: ``field(metadata={"doc": "..."})``, with an
optional range check (``check(positive)``). This module walks those
dataclasses and renders one markdown section per configuration section, with
a table of key, type, default and doc::

    python -m retrocam.config_reference           # write docs/configuration.md
    python -m retrocam.config_reference --check   # exit 1 when the file is stale

``make docs`` runs the first. The tests compare the committed file with
``render()`` and require a doc on every field.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import inspect
import json
import re
import sys
import types
import typing
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, get_args, get_origin, get_type_hints

from . import config
from .backends import registry as backend_registry

#: Where the reference lives in the source checkout.
REFERENCE_PATH = Path(__file__).resolve().parent.parent / "docs" / "configuration.md"

_HEADER = """\
# Configuration reference

<!-- Generated from the configuration schema by `make docs`
     (python -m retrocam.config_reference). Do not edit by hand. -->

This page lists every key of a retrocam configuration file, section by
section, with its type, its default and what it does. It is generated from
the schema that validates the file, so it always matches the code.

A configuration is YAML. Every value is checked when the file is loaded: an
unknown key, a wrong type or a value out of range is reported with its key
path, and `retrocam` exits with status 2. Relative paths are resolved against
the directory of the configuration file. `null` is YAML's empty value; a key
left out takes its default. How the daemon uses these settings is in the
[user guide](user-guide.md); the backends' behaviour is in
[backends.md](backends.md).
"""


@dataclass(frozen=True)
class Row:
    """One key of a section: its dotted name, type, default and doc."""

    key: str
    type: str
    default: str
    doc: str


@dataclass(frozen=True)
class Section:
    """One section of the reference: a heading, an introduction and its keys."""

    title: str
    level: int
    intro: str = ""
    rows: tuple[Row, ...] = ()
    where: str = ""  # the key path prefix, for messages about missing docs


# --- where the sections come from --------------------------------------------------


def backend_options() -> dict[str, type]:
    """The options class of every backend that ships with retrocam, in registry order.

    Uses ``registry.load_backend_options`` where it exists (it imports only the
    options module, not the vendor SDK), else the backend class's ``Options``.
    Backends added by other packages through entry points are left out: their
    options are documented by their own package.
    """
    load_options: Callable[[str], type] | None = getattr(
        backend_registry, "load_backend_options", None
    )
    builtin = getattr(backend_registry, "BUILTIN", None)
    out: dict[str, type] = {}
    for name in backend_registry.backend_targets():
        if builtin is not None and name not in builtin:
            continue
        if load_options is not None:
            out[name] = load_options(name)
        else:
            out[name] = backend_registry.load_backend(name).Options
    return out


def _first_found(candidates: Sequence[tuple[str, str]]) -> Any | None:
    """The first ``module.attr`` that exists, or None; a module that is absent is skipped."""
    for module, attr in candidates:
        try:
            found = getattr(importlib.import_module(module), attr, None)
        except ModuleNotFoundError as exc:
            if exc.name != module:
                raise
            continue
        if found is not None:
            return found
    return None


def output_kinds() -> Mapping[str, Any]:
    """Every output kind, name → kind (``.options`` is its options class).

    Read from ``retrocam.outputs.registry.output_kinds()`` where that exists,
    else from ``retrocam.outputs.base._kinds()``.
    """
    kinds = _first_found(
        [("retrocam.outputs.registry", "output_kinds"), ("retrocam.outputs.base", "_kinds")]
    )
    if kinds is None:
        msg = "no output registry found (retrocam.outputs.registry.output_kinds)"
        raise RuntimeError(msg)
    return typing.cast("Mapping[str, Any]", kinds())


def stage_kinds() -> Mapping[str, Any]:
    """Every stage kind, name → kind (``.options``); empty where there are no stages."""
    kinds = _first_found([("retrocam.stages.registry", "stage_kinds")])
    return {} if kinds is None else typing.cast("Mapping[str, Any]", kinds())


# --- types, defaults and checks as text ---------------------------------------------

_SCALARS: dict[Any, str] = {
    bool: "bool",
    int: "int",
    float: "number",
    str: "string",
    Path: "path",
    Any: "any",
}


def _is_dataclass_type(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _optional_of(tp: Any) -> Any | None:
    """``X`` when ``tp`` is ``X | None`` (a single type), else None."""
    if get_origin(tp) in (typing.Union, types.UnionType):
        rest = [m for m in get_args(tp) if m is not type(None)]
        if len(rest) == 1 and len(rest) < len(get_args(tp)):
            return rest[0]
    return None


def type_text(tp: Any) -> str:
    """How a schema type reads in the reference (``list of string``, ``number or null``)."""
    if tp in _SCALARS:
        return _SCALARS[tp]
    origin, args = get_origin(tp), get_args(tp)
    if origin in (typing.Union, types.UnionType):
        members = [m for m in args if m is not type(None)]
        text = " or ".join(type_text(m) for m in members)
        return f"{text} or null" if len(members) < len(args) else text
    if origin is Literal:
        return ", ".join(f"`{_yaml_scalar(a)}`" for a in args)
    if origin in (list, tuple) or tp in (list, tuple):
        if origin is tuple and args and args[-1] is not Ellipsis:
            return "[" + ", ".join(type_text(a) for a in args) + "]"
        return f"list of {type_text(args[0]) if args else 'any'}"
    if origin is dict or tp is dict:
        key, value = args if args else (Any, Any)
        return f"mapping of {type_text(key)} to {type_text(value)}"
    if _is_dataclass_type(tp):
        return "mapping (keys below)"
    return getattr(tp, "__name__", str(tp))


def _yaml_scalar(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return value if value else '""'
    if isinstance(value, Path):
        return str(value)
    return repr(value)


def default_text(f: dataclasses.Field[Any]) -> str:
    """A field's default as YAML would spell it; ``required`` when it has none."""
    if f.default is not dataclasses.MISSING:
        value = f.default
    elif f.default_factory is not dataclasses.MISSING:
        value = f.default_factory()
    else:
        return "required"
    if isinstance(value, list | tuple):
        return json.dumps(list(value)) if value else "[]"
    if isinstance(value, dict):
        return json.dumps(value) if value else "{}"
    return _yaml_scalar(value)


def _factory_of(fn: Callable[..., Any]) -> object:
    """The function that made ``fn`` (``in_range`` for ``in_range(0, 1)``), if any."""
    outer, sep, _ = getattr(fn, "__qualname__", "").rpartition(".<locals>.")
    module = sys.modules.get(getattr(fn, "__module__", ""))
    return getattr(module, outer, None) if sep and "." not in outer else None


def check_text(fn: Callable[[Any], Any] | None) -> str:
    """A range check as text, from its docstring: ``positive`` gives ``> 0``.

    Names bound in the check's closure are replaced by their values, so
    ``in_range(0, 360)`` gives ``0 <= value <= 360``. A check without a
    docstring gives an empty string.
    """
    if fn is None:
        return ""
    doc = inspect.getdoc(fn) or inspect.getdoc(_factory_of(fn)) or ""
    if not doc.startswith("Check:"):
        return ""
    text = doc.removeprefix("Check:").strip().split("\n")[0].rstrip(".")
    try:
        bound = inspect.getclosurevars(fn).nonlocals
    except (TypeError, ValueError):
        bound = {}
    for name, value in bound.items():
        if isinstance(value, int | float | str):
            text = re.sub(rf"\b{re.escape(name)}\b", _yaml_scalar(value), text)
    text = text.replace("``", "`")
    if m := re.fullmatch(r"(\S+) <= value <= (\S+)", text):
        return f"{m[1]} to {m[2]}"
    return text.removeprefix("value ")


# --- walking the dataclasses --------------------------------------------------------


def _fields(cls: type) -> list[tuple[dataclasses.Field[Any], Any]]:
    hints = get_type_hints(cls)
    return [(f, hints[f.name]) for f in dataclasses.fields(cls) if f.init]


def _rows(cls: type, prefix: str = "") -> Iterator[Row]:
    """The keys of ``cls`` that are not sections of their own.

    A field whose type is an optional dataclass (``T_color_ir``) is one row,
    followed by a row per key of that dataclass (``T_color_ir.translation``).
    """
    for f, tp in _fields(cls):
        if _is_dataclass_type(tp):
            continue  # a section of its own
        key = f"{prefix}{f.name}"
        kind = type_text(tp)
        if limit := check_text(f.metadata.get("check")):
            kind = f"{kind} ({limit})"
        yield Row(key, kind, default_text(f), str(f.metadata.get("doc", "")).strip())
        inner = _optional_of(tp)
        if inner is not None and _is_dataclass_type(inner):
            yield from _rows(inner, f"{key}.")


def _intro(cls: type) -> str:
    """The first paragraph of a dataclass's own docstring (none for a generated one)."""
    doc = inspect.getdoc(cls) or ""
    if not doc or doc.startswith(f"{cls.__name__}("):
        return ""
    return doc.split("\n\n")[0].replace("\n", " ").replace("``", "`")


def _dataclass_sections(cls: type, path: str, level: int, intro: str = "") -> Iterator[Section]:
    """``cls`` as a section titled ``path``, then its nested dataclasses as subsections.

    Sibling fields of one dataclass type (``detection.rgb`` and ``detection.ir``)
    share one subsection, ``detection.{rgb,ir}``.
    """
    yield Section(f"`{path}`", level, intro or _intro(cls), tuple(_rows(cls)), path)
    groups: dict[type, list[str]] = {}
    for f, tp in _fields(cls):
        if _is_dataclass_type(tp):
            groups.setdefault(tp, []).append(f.name)
    for sub, names in groups.items():
        name = names[0] if len(names) == 1 else "{" + ",".join(names) + "}"
        yield from _dataclass_sections(sub, f"{path}.{name}", level + 1)


def _camera_sections() -> Iterator[Section]:
    intro = (
        "A mapping of camera names to cameras, `cameras.<name>`; at least one is required. "
        "A name has letters, digits and underscores and starts with a letter. These keys "
        "are common to every camera; the chosen backend's own options follow in the same "
        "mapping."
    )
    common = config._CameraCommon
    yield Section("`cameras`", 2, intro, tuple(_rows(common)), "cameras.<name>")
    for name, options in backend_options().items():
        yield Section(
            f"`backend: {name}`",
            3,
            f"Options of the `{name}` backend; how it behaves is in "
            f"[backends.md](backends.md#{name}).",
            tuple(_rows(options)),
            f"cameras.<name> ({name})",
        )


_LISTS = {
    "outputs": (
        "output",
        "Where results go. A list; each entry is an output kind's name (`- stdout`) or a "
        "one-key mapping from the kind to its options (`- jsonl: {path: poses.jsonl}`). "
        "Without an `outputs` key the daemon prints to stdout. What each output does is in "
        "the [user guide](user-guide.md#outputs).",
    ),
    "stages": (
        "stage",
        "Steps each camera's fused results pass through before the outputs, applied in the "
        "order written. A list; each entry is a stage kind's name or a one-key mapping from "
        "the kind to its options. See the [user guide](user-guide.md#stages).",
    ),
}


def _list_sections(key: str, kinds: Mapping[str, Any]) -> Iterator[Section]:
    """A list of kinds (``outputs``, ``stages``): the list, keys every entry takes, each kind."""
    noun, intro = _LISTS[key]
    yield Section(f"`{key}`", 2, intro, (), key)
    if key == "outputs":
        queue = _first_found([("retrocam.outputs.base", "OutputQueueConfig")])
        if queue is not None:
            text = (
                "Every output takes a `queue` key besides its own options: the bounded "
                "queue in front of it (`- record: {path: rec, queue: {size: 256}}`)."
            )
            yield Section("`queue` (every output)", 3, text, tuple(_rows(queue)), f"{key}[].queue")
    for name, kind in kinds.items():
        what = str(getattr(kind, "doc", "") or "").strip()
        text = f"The `{name}` {noun}" + (f": {what}." if what else ".")
        short = getattr(kind, "short_field", None)
        if short:
            text += f" The short form `- {name}: VALUE` sets `{short}`."
        rows = tuple(_rows(kind.options))
        if not rows:
            text += " It has no options."
        yield Section(f"{noun}: `{name}`", 3, text, rows, f"{key}[].{name}")


def sections() -> list[Section]:
    """Every section of the reference, in the order of the configuration file."""
    out: list[Section] = []
    top_level: Sequence[str] = getattr(config, "TOP_LEVEL", ())
    for f, tp in _fields(config.Config):
        if top_level and f.name not in top_level:
            continue  # bookkeeping (origin, base_dir), not a key of the file
        if f.name == "cameras":
            out += _camera_sections()
        elif f.name == "outputs":
            out += _list_sections("outputs", output_kinds())
        elif f.name == "stages":
            out += _list_sections("stages", stage_kinds())
        elif _is_dataclass_type(tp):
            out += _dataclass_sections(tp, f.name, 2)
        else:
            row = Row(f.name, type_text(tp), default_text(f), str(f.metadata.get("doc", "")))
            out.append(Section(f"`{f.name}`", 2, "", (row,), ""))
    return out


def undocumented() -> list[str]:
    """Key paths of every key whose schema field has no doc."""
    return [
        f"{s.where}.{r.key}" if s.where else r.key for s in sections() for r in s.rows if not r.doc
    ]


# --- markdown -----------------------------------------------------------------------


def _cell(text: str) -> str:
    """Text fit for a table cell: pipes escaped, and ``<`` outside code spans (not a tag)."""
    parts = text.replace("|", "\\|").replace("\n", " ").split("`")
    return "`".join(p if i % 2 else p.replace("<", "&lt;") for i, p in enumerate(parts))


def _table(rows: Sequence[Row]) -> list[str]:
    lines = ["| key | type | default | doc |", "|---|---|---|---|"]
    for r in rows:
        default = r.default if r.default == "required" else f"`{r.default}`"
        lines.append(f"| `{r.key}` | {_cell(r.type)} | {_cell(default)} | {_cell(r.doc)} |")
    return lines


def render() -> str:
    """docs/configuration.md as it follows from the schema."""
    lines = [_HEADER]
    for s in sections():
        lines.append(f"{'#' * s.level} {s.title}")
        lines.append("")
        if s.intro:
            lines += [s.intro, ""]
        if s.rows:
            lines += [*_table(s.rows), ""]
    return "\n".join(lines).rstrip("\n") + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """Write the reference, or with ``--check`` report whether it is stale."""
    parser = argparse.ArgumentParser(
        prog="python -m retrocam.config_reference",
        description="Generate docs/configuration.md from the configuration schema.",
    )
    parser.add_argument(
        "--check", action="store_true", help="exit 1 if the file differs from the schema"
    )
    parser.add_argument("-o", "--output", type=Path, default=REFERENCE_PATH, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    text = render()
    path: Path = args.output
    if args.check:
        current = path.read_text(encoding="utf-8") if path.exists() else None
        if current != text:
            print(f"{path}: stale, regenerate it with `make docs`", file=sys.stderr)
            return 1
        return 0
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
