"""The dataclass schema: types, key paths, unknown keys, checks, string conversion."""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import pytest

from retrocam.errors import ConfigError
from retrocam.schema import check, parse, positive


@dataclass(frozen=True)
class Inner:
    fps: int = 30
    mode: Literal["off", "on"] = "off"


@dataclass(frozen=True)
class Outer:
    source: Path
    speed: float = field(default=1.0, metadata=check(positive))
    loop: bool = False
    inner: Inner = field(default_factory=Inner)
    sizes: dict[int, float] = field(default_factory=dict)
    ids: list[int] | None = None
    pair: tuple[float, float] = (0.0, 0.0)


def test_builds_nested_dataclasses_and_resolves_paths(tmp_path: Path) -> None:
    out = parse(
        Outer,
        {
            "source": "rec.mcap",
            "inner": {"fps": 15, "mode": "on"},
            "sizes": {7: 0.1},
            "ids": [1, 2],
            "pair": [1, 2.5],
        },
        base_dir=tmp_path,
    )
    assert out.source == tmp_path / "rec.mcap"
    assert out.inner == Inner(15, "on")
    assert out.sizes == {7: 0.1}
    assert out.ids == [1, 2]
    assert out.pair == (1.0, 2.5)
    assert isinstance(out.speed, float)


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"source": "x", "speed": "fast"}, "cam.speed: expected a number, got 'fast'"),
        ({"source": "x", "inner": {"fps": 1.5}}, "cam.inner.fps: expected an integer, got 1.5"),
        ({"source": "x", "inner": {"fps": True}}, "cam.inner.fps: expected an integer, got True"),
        (
            {"source": "x", "inner": {"mode": "blink"}},
            "cam.inner.mode: expected one of 'off', 'on'",
        ),
        ({"source": "x", "sped": 1}, "cam.sped: unknown key; did you mean 'speed'?"),
        ({"source": "x", "zzz": 1}, "cam.zzz: unknown key (known: source, speed"),
        ({}, "cam.source: missing (this key is required)"),
        ({"source": "x", "speed": -1}, "cam.speed: must be greater than 0, got -1.0"),
        ({"source": "x", "loop": "yes"}, "cam.loop: expected true or false, got 'yes'"),
        ({"source": "x", "sizes": {"a": 1}}, "cam.sizes.a: expected an integer"),
        ({"source": "x", "pair": [1]}, "cam.pair: expected a list of 2 values, got 1"),
        ({"source": "x", "ids": [1, "b"]}, "cam.ids[1]: expected an integer"),
        ({"source": 3}, "cam.source: expected a file path, got 3"),
        ("source", "cam: expected a mapping"),
    ],
)
def test_errors_name_the_key_path(data: object, message: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(message)):
        parse(Outer, data, "cam")


def test_strings_convert_when_asked() -> None:
    out = parse(
        Outer,
        {"source": "x", "speed": "0.5", "loop": "true", "inner": {"fps": "60"}},
        from_strings=True,
    )
    assert (out.speed, out.loop, out.inner.fps) == (0.5, True, 60)
    with pytest.raises(ConfigError, match="expected a number"):
        parse(Outer, {"source": "x", "speed": "0.5"})


def test_config_error_exit_status_is_two() -> None:
    assert ConfigError("x").exit_status == 2
