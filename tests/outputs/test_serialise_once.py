"""Outputs that carry the output contract serialise each result once between them."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from retrocam import contract
from retrocam.detect import MarkerDetector
from retrocam.detector_config import MarkersConfig
from retrocam.dictionary import load_dictionary
from retrocam.frames import FramePair
from retrocam.outputs.jsonl import JsonlFileOptions, JsonlFileOutput
from retrocam.pipeline import PairProcessor


def test_two_outputs_share_one_serialisation_and_write_the_same_line(
    d435_pairs: list[FramePair], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    d = load_dictionary("DICT_4X4_50")
    markers = MarkersConfig(sizes_m={23: 0.10})
    processor = PairProcessor(
        MarkerDetector(d, markers, stream="color"), MarkerDetector(d, markers, stream="ir")
    )
    results = [processor.process(p) for p in d435_pairs[:3]]
    calls: list[int] = []
    original = contract.dumps

    def counting(obj: dict[str, Any]) -> str:
        calls.append(1)
        return original(obj)

    monkeypatch.setattr(contract, "dumps", counting)
    outs = [JsonlFileOutput(JsonlFileOptions(tmp_path / f"{n}.jsonl")) for n in ("a", "b")]
    for r in results:
        for out in outs:
            out.write(r)
    for out in outs:
        out.close()
    assert len(calls) == len(results)
    a, b = ((tmp_path / f"{n}.jsonl").read_text() for n in ("a", "b"))
    assert a == b and len(a.splitlines()) == len(results)
    # The shared line is the contract itself.
    assert a.splitlines()[0] == original(contract.result_to_dict(results[0]))
