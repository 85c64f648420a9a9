"""Outputs: configuration parsing, JSON lines to a file, stdout, text."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from retrocam.detect import MarkerDetector
from retrocam.detector_config import MarkersConfig
from retrocam.dictionary import load_dictionary
from retrocam.errors import ConfigError, RecordingError
from retrocam.frames import FramePair
from retrocam.outputs import build_outputs, parse_outputs
from retrocam.outputs.jsonl import JsonlFileOptions, JsonlFileOutput
from retrocam.pipeline import PairProcessor


def results(pairs: list[FramePair]) -> list:
    d = load_dictionary("DICT_4X4_50")
    m = MarkersConfig()
    proc = PairProcessor(MarkerDetector(d, m, stream="color"), MarkerDetector(d, m, stream="ir"))
    return [proc.process(p) for p in pairs]


def test_parse_outputs_forms(tmp_path: Path) -> None:
    outs = parse_outputs(
        ["stdout", "text", {"jsonl": "a.jsonl"}, {"jsonl": {"path": "b.jsonl", "append": True}}],
        base_dir=tmp_path,
    )
    assert [o.kind for o in outs] == ["stdout", "text", "jsonl", "jsonl"]
    assert outs[2].options.path == tmp_path / "a.jsonl"
    assert outs[3].options.append


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ("stdout", "expected a list"),
        (["zenohh"], r"outputs\[0\]: unknown output 'zenohh'"),
        ([{"jsonl": {"paht": "x"}}], r"outputs\[0\].jsonl.paht: unknown key"),
        ([{"stdout": 3}], r"outputs\[0\].stdout: expected a mapping"),
        ([{"a": 1, "b": 2}], "one-key mapping"),
    ],
)
def test_parse_outputs_errors(data: object, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        parse_outputs(data)


def test_jsonl_file_gets_one_line_per_result(tmp_path: Path, d435_pairs: list[FramePair]) -> None:
    path = tmp_path / "poses.jsonl"
    (out,) = build_outputs(parse_outputs([{"jsonl": str(path)}]))
    rs = results(d435_pairs[:3])
    for r in rs:
        out.write(r)
    out.close()
    lines = path.read_text().splitlines()
    assert [json.loads(line)["seq"] for line in lines] == [r.pair.seq for r in rs]


def test_unwritable_jsonl_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="cannot open for writing"):
        JsonlFileOutput(JsonlFileOptions(tmp_path / "no" / "such" / "dir" / "x.jsonl"))


def test_stdout_and_text(capsys: pytest.CaptureFixture[str], d435_pairs: list[FramePair]) -> None:
    outs = build_outputs(parse_outputs(["stdout", "text"]))
    r = results(d435_pairs[:1])[0]
    for o in outs:
        o.write(r)
        o.close()
    json_line, text_line = capsys.readouterr().out.splitlines()
    assert json.loads(json_line)["markers"][0]["id"] == 7
    assert text_line.startswith(f"{r.pair.camera_name} seq")
    assert "#7 rgb+ir" in text_line
