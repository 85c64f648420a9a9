"""Build typed, frozen dataclasses from YAML mappings, rejecting what does not fit.

Every configuration section and every backend's options are plain dataclasses.
``parse`` walks their type hints and reports the first problem with the key path
of the offending value, for example::

    cameras.front.speed: expected a number, got 'fast'
    cameras.front.sped: unknown key; did you mean 'speed'?

Unknown keys are errors, never silently ignored. Numbers must be finite (no
``.inf`` or ``.nan``) and integers within 64 bits. A field may carry a check in
its metadata (``field(metadata=check(positive))``) for value ranges.

With ``from_strings=True`` scalar values may arrive as strings (a camera URL's
query, ``?speed=0&loop=true``) and are converted by the field's type.
"""

from __future__ import annotations

import contextlib
import dataclasses
import difflib
import math
import types
import typing
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Literal, TypeVar, Union, get_args, get_origin, get_type_hints

from .errors import ConfigError

T = TypeVar("T")
Check = Callable[[Any], "str | None"]

INT64_MIN, INT64_MAX = -(2**63), 2**63 - 1

_TRUE = {"1", "true", "yes", "on"}
_FALSE = {"0", "false", "no", "off"}


def check(fn: Check) -> dict[str, Check]:
    """Field metadata that runs ``fn(value)``; a returned string is the error message."""
    return {"check": fn}


def positive(value: Any) -> str | None:
    """Check: value > 0."""
    return None if value is None or value > 0 else "must be greater than 0"


def non_negative(value: Any) -> str | None:
    """Check: value >= 0."""
    return None if value is None or value >= 0 else "must not be negative"


def in_range(lo: float, hi: float) -> Check:
    """Check: lo <= value <= hi."""

    def _check(value: Any) -> str | None:
        return None if value is None or lo <= value <= hi else f"must be between {lo} and {hi}"

    return _check


def _join(path: str, key: object) -> str:
    return f"{path}.{key}" if path else str(key)


def _fail(path: str, message: str) -> typing.NoReturn:
    raise ConfigError(f"{path or '<top>'}: {message}")


def _describe(value: Any) -> str:
    if isinstance(value, Mapping):
        return "a mapping"
    if isinstance(value, list | tuple):
        return "a list"
    return repr(value)


def parse(
    cls: type[T],
    data: Any,
    path: str = "",
    *,
    from_strings: bool = False,
    base_dir: Path | None = None,
) -> T:
    """Build ``cls`` (a dataclass) from ``data`` (a mapping), validating every value.

    Args:
        cls: the dataclass to build.
        data: a mapping of field names to values (None means an empty mapping).
        path: key path of ``data`` in the whole document, used in error messages.
        from_strings: accept strings for numbers and booleans and convert them.
        base_dir: relative ``Path`` values are resolved against this directory.

    Raises:
        ConfigError: the first value that does not fit, with its key path.
    """
    ctx = _Context(from_strings=from_strings, base_dir=base_dir)
    return typing.cast("T", ctx.value(cls, {} if data is None else data, path))


class _Context:
    def __init__(self, *, from_strings: bool, base_dir: Path | None) -> None:
        self.from_strings = from_strings
        self.base_dir = base_dir

    def value(self, tp: Any, value: Any, path: str) -> Any:
        origin = get_origin(tp)
        if tp is Any:
            return value
        if origin is Union or origin is types.UnionType:
            members = get_args(tp)
            if value is None and type(None) in members:
                return None
            rest = [m for m in members if m is not type(None)]
            if len(rest) == 1:
                return self.value(rest[0], value, path)
            errors = []
            for member in rest:
                try:
                    return self.value(member, value, path)
                except ConfigError as exc:
                    errors.append(str(exc))
            _fail(path, f"does not fit any of the allowed forms ({'; '.join(errors)})")
        if value is None:
            _fail(path, "a value is required here (got null)")
        if origin is Literal:
            allowed = get_args(tp)
            if value in allowed and type(value) in {type(a) for a in allowed}:
                return value
            # YAML 1.1 reads a bare off/on (and no/yes) as booleans: `emitter: off` arrives
            # as False. Where the choices are the words, take the word that was written.
            if isinstance(value, bool) and ("off" in allowed or "on" in allowed):
                word = "on" if value else "off"
                if word in allowed:
                    return word
            names = ", ".join(repr(a) for a in allowed)
            _fail(path, f"expected one of {names}, got {_describe(value)}")
        if dataclasses.is_dataclass(tp) and isinstance(tp, type):
            return self.dataclass(tp, value, path)
        if origin in (list, tuple) or tp in (list, tuple):
            return self.sequence(tp, value, path)
        if origin is dict or tp is dict:
            return self.mapping(tp, value, path)
        if tp is bool:
            return self.boolean(value, path)
        if tp is int:
            return self.integer(value, path)
        if tp is float:
            return self.number(value, path)
        if tp is str:
            if not isinstance(value, str):
                _fail(path, f"expected a string, got {_describe(value)}")
            return value
        if tp is Path:
            if not isinstance(value, str | Path) or str(value) == "":
                _fail(path, f"expected a file path, got {_describe(value)}")
            p = Path(value).expanduser()
            if not p.is_absolute() and self.base_dir is not None:
                p = self.base_dir / p
            return p
        msg = f"schema type {tp!r} at {path} is not supported"
        raise TypeError(msg)

    def dataclass(self, cls: type, value: Any, path: str) -> Any:
        if not isinstance(value, Mapping):
            _fail(path, f"expected a mapping of keys to values, got {_describe(value)}")
        fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
        hints = get_type_hints(cls)
        for key in value:
            if not isinstance(key, str) or key not in fields:
                near = difflib.get_close_matches(str(key), list(fields), n=1)
                hint = f"; did you mean {near[0]!r}?" if near else f" (known: {', '.join(fields)})"
                _fail(_join(path, key), f"unknown key{hint}")
        kwargs: dict[str, Any] = {}
        for name, f in fields.items():
            sub = _join(path, name)
            if name in value:
                v = self.value(hints[name], value[name], sub)
                fn = f.metadata.get("check")
                if fn is not None and (problem := fn(v)):
                    _fail(sub, f"{problem}, got {v!r}")
                kwargs[name] = v
            elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                _fail(sub, "missing (this key is required)")
        try:
            return cls(**kwargs)
        except (ValueError, TypeError) as exc:
            _fail(path, str(exc))

    def sequence(self, tp: Any, value: Any, path: str) -> Any:
        if isinstance(value, str) and self.from_strings:
            value = [v for v in value.split(",") if v != ""]
        if not isinstance(value, list | tuple):
            _fail(path, f"expected a list, got {_describe(value)}")
        args = get_args(tp)
        if get_origin(tp) is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                _fail(path, f"expected a list of {len(args)} values, got {len(value)}")
            return tuple(
                self.value(a, v, f"{path}[{i}]")
                for i, (a, v) in enumerate(zip(args, value, strict=True))
            )
        item = args[0] if args else Any
        items = [self.value(item, v, f"{path}[{i}]") for i, v in enumerate(value)]
        return tuple(items) if get_origin(tp) is tuple or tp is tuple else items

    def mapping(self, tp: Any, value: Any, path: str) -> Any:
        if not isinstance(value, Mapping):
            _fail(path, f"expected a mapping, got {_describe(value)}")
        args = get_args(tp)
        key_tp, val_tp = args if args else (Any, Any)
        out = {}
        for k, v in value.items():
            sub = _join(path, k)
            key = (
                self.value(key_tp, k, sub) if key_tp is not int else self.integer(k, sub, key=True)
            )
            out[key] = self.value(val_tp, v, sub)
        return out

    def boolean(self, value: Any, path: str) -> bool:
        if isinstance(value, bool):
            return value
        if self.from_strings and isinstance(value, str) and value.lower() in _TRUE | _FALSE:
            return value.lower() in _TRUE
        _fail(path, f"expected true or false, got {_describe(value)}")

    def integer(self, value: Any, path: str, *, key: bool = False) -> int:
        out: int | None = None
        if isinstance(value, int) and not isinstance(value, bool):
            out = value
        elif (self.from_strings or key) and isinstance(value, str):
            with contextlib.suppress(ValueError):
                out = int(value)
        if out is None:
            _fail(path, f"expected an integer, got {_describe(value)}")
        if not INT64_MIN <= out <= INT64_MAX:
            _fail(path, f"{out} is out of the 64-bit integer range")
        return out

    def number(self, value: Any, path: str) -> float:
        out: float | None = None
        if isinstance(value, int | float) and not isinstance(value, bool):
            try:
                out = float(value)
            except OverflowError:  # an integer too large for a float
                _fail(path, "expected a finite number, got an integer beyond any float")
        elif self.from_strings and isinstance(value, str):
            with contextlib.suppress(ValueError):
                out = float(value)
        if out is None:
            _fail(path, f"expected a number, got {_describe(value)}")
        if not math.isfinite(out):
            # .inf and .nan validate as YAML floats, but no option means "forever" by them,
            # and they break the arithmetic they reach (a backoff, a frame period).
            _fail(path, f"expected a finite number, got {out}")
        return out
