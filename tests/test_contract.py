"""The output contract: its fields, their types, and a JSON round trip."""

from __future__ import annotations

import json

from retrocam.contract import MARKER_KEYS, PAIR_KEYS, dumps, result_to_dict
from retrocam.detect import MarkerDetector, MarkersConfig
from retrocam.dictionary import load_dictionary
from retrocam.frames import FramePair
from retrocam.pipeline import PairProcessor


def test_contract_fields_and_types(d435_pairs: list[FramePair]) -> None:
    d = load_dictionary("DICT_4X4_50")
    m = MarkersConfig(sizes_m={23: 0.10})
    proc = PairProcessor(MarkerDetector(d, m, stream="color"), MarkerDetector(d, m, stream="ir"))
    pair = d435_pairs[1]
    obj = json.loads(dumps(result_to_dict(proc.process(pair))))
    assert tuple(obj) == PAIR_KEYS
    assert obj["camera"] == pair.camera_name
    assert obj["stamp_ns"] == pair.color.stamp_ns
    assert obj["seq"] == pair.seq
    assert obj["emitter"] is False  # the synthetic D435 reports its projector state
    assert isinstance(obj["skew_ns"], int)
    assert [mk["id"] for mk in obj["markers"]] == [7, 23]
    for mk in obj["markers"]:
        assert tuple(mk) == MARKER_KEYS
        assert mk["sources"] == ["rgb", "ir"]
        assert len(mk["t"]) == 3
        assert len(mk["q"]) == 4
        assert mk["q"][3] >= 0
        assert abs(sum(v * v for v in mk["q"]) - 1.0) < 1e-5
        assert abs(mk["distance"] - sum(v * v for v in mk["t"]) ** 0.5) < 1e-5
        for stream in ("rgb", "ir"):
            s = mk[stream]
            assert set(s) >= {"t", "q", "reproj_px"}
            assert s["reproj_px"] >= 0
            assert 0.0 < s["weight"] < 1.0
        assert abs(mk["rgb"]["weight"] + mk["ir"]["weight"] - 1.0) < 1e-3
