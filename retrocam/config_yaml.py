"""Configuration YAML as a user means it: ``1e9`` is a number, a key given twice an error.

Its own module so that PyYAML is imported only when a configuration is read
(``config._yaml``): a ``retrocam replay`` of a bag reads none.
"""

from __future__ import annotations

import re
from collections.abc import Hashable
from typing import Any

import yaml

from .errors import ConfigError


class _Loader(yaml.SafeLoader):
    """YAML as a user means it: ``1e9`` is a number, and a key given twice is an error.

    YAML 1.1 (PyYAML) reads a float only with a dot (``1.0e9``), so ``1e9``
    would arrive as the string ``'1e9'``; and a repeated key silently replaces
    the first, so a second ``front:`` camera would hide the first one.
    """

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen: dict[Any, int] = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            line = key_node.start_mark.line + 1
            if isinstance(key, Hashable) and key in seen:
                msg = f"key {key!r} at line {line} repeats the one at line {seen[key]}"
                raise yaml.constructor.ConstructorError(None, None, msg, key_node.start_mark)
            if isinstance(key, Hashable):
                seen[key] = line
        return super().construct_mapping(node, deep)


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def load_yaml(text: str, origin: str) -> Any:
    """``text`` as YAML; a syntax error is a one-line ``ConfigError`` naming ``origin``."""
    try:
        return yaml.load(text, Loader=_Loader)  # a SafeLoader subclass: no arbitrary objects
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        msg = f"{origin}: not valid YAML{where}: {problem}"
        raise ConfigError(msg) from None
