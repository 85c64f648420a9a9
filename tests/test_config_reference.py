"""docs/configuration.md is generated from the schema, and every key has a doc."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import pytest

from retrocam import config_reference
from retrocam.schema import check, in_range, non_negative, positive


def test_the_committed_reference_matches_the_schema() -> None:
    committed = config_reference.REFERENCE_PATH.read_text(encoding="utf-8")
    assert committed == config_reference.render(), (
        "docs/configuration.md is stale: the configuration schema changed; run `make docs`"
    )


def test_every_key_has_a_doc() -> None:
    missing = sorted(config_reference.undocumented())
    assert not missing, (
        "these configuration keys have no doc; give each field "
        f'metadata={{"doc": "..."}} and run `make docs`: {", ".join(missing)}'
    )


def test_every_section_of_the_file_is_in_the_reference() -> None:
    text = config_reference.render()
    for section in ("cameras", "markers", "detection", "fusion", "pipeline", "outputs", "daemon"):
        assert f"## `{section}`" in text
    for backend in ("replay", "synthetic", "realsense", "kinect2"):
        assert f"### `backend: {backend}`" in text
    for output in ("stdout", "jsonl", "record"):
        assert f"### output: `{output}`" in text
    assert "`detection.{color,ir}.tone_map`" in text


def test_check_reports_a_stale_file_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "configuration.md"
    assert config_reference.main(["--check", "-o", str(out)]) == 1
    message = capsys.readouterr().err
    assert message.count("\n") == 1
    assert "make docs" in message
    assert config_reference.main(["-o", str(out)]) == 0
    assert config_reference.main(["--check", "-o", str(out)]) == 0
    out.write_text(out.read_text(encoding="utf-8") + "edited by hand\n", encoding="utf-8")
    assert config_reference.main(["--check", "-o", str(out)]) == 1


def test_checks_read_as_ranges() -> None:
    assert config_reference.check_text(positive) == "> 0"
    assert config_reference.check_text(non_negative) == ">= 0"
    assert config_reference.check_text(in_range(0, 360)) == "0 to 360"
    assert config_reference.check_text(lambda v: None) == ""
    assert config_reference.check_text(None) == ""


@dataclass(frozen=True)
class _Inner:
    x: float = field(default=1.0, metadata={"doc": "inner x"})


@dataclass(frozen=True)
class _Example:
    mode: Literal["a", "b"] = field(default="a", metadata={"doc": "which"})
    endpoints: tuple[str, ...] = field(default=("tcp/x:1",), metadata={"doc": "where"})
    size: float | None = field(default=None, metadata={**check(positive), "doc": "how big"})
    pose: _Inner | None = field(default=None, metadata={"doc": "optional block"})
    nested: _Inner = field(default_factory=_Inner)
    bare: int = 0


def test_a_section_lists_types_defaults_and_nested_blocks() -> None:
    sections = list(config_reference._dataclass_sections(_Example, "example", 2))
    top, nested = sections
    rows = {r.key: r for r in top.rows}
    assert list(rows) == ["mode", "endpoints", "size", "pose", "pose.x", "bare"]
    assert rows["mode"].type == "`a`, `b`"
    assert rows["endpoints"].type == "list of string"
    assert rows["endpoints"].default == '["tcp/x:1"]'
    assert rows["size"].type == "number or null (> 0)"
    assert rows["size"].default == "null"
    assert rows["pose.x"].doc == "inner x"
    assert rows["bare"].doc == ""
    assert nested.title == "`example.nested`"
    assert [r.key for r in nested.rows] == ["x"]
