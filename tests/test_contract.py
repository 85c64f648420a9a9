"""The output contract: its fields, their types, and a JSON round trip."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from retrocam.contract import MARKER_KEYS, PAIR_KEYS, dumps, marker_to_dict, result_to_dict
from retrocam.detect import Detection, MarkerDetector, PoseCandidate
from retrocam.detector_config import MarkersConfig
from retrocam.dictionary import load_dictionary
from retrocam.frames import FramePair
from retrocam.fuse import fuse
from retrocam.geometry import Transform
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
    assert obj["host_stamp_ns"] == pair.host_stamp_ns
    assert obj["stamp_source"] == (pair.stamp_source or "arrival")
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


def test_host_stamp_and_its_source(d435_pairs: list[FramePair]) -> None:
    """A mapped pair carries its host stamp; an unmapped one its colour frame's arrival."""
    d = load_dictionary("DICT_4X4_50")
    m = MarkersConfig(sizes_m={23: 0.10})
    proc = PairProcessor(MarkerDetector(d, m, stream="color"), MarkerDetector(d, m, stream="ir"))
    raw = replace(d435_pairs[0], host_stamp=None, stamp_source="")
    obj = json.loads(dumps(result_to_dict(proc.process(raw))))
    assert obj["stamp_ns"] == raw.color.stamp_ns
    assert obj["host_stamp_ns"] == raw.color.host_stamp_ns
    assert obj["stamp_source"] == "arrival"
    host = 1_765_950_000_012_345_678
    mapped = replace(raw, host_stamp=host, stamp_source="mapped")
    obj = json.loads(dumps(result_to_dict(proc.process(mapped))))
    assert tuple(obj) == PAIR_KEYS
    assert obj["stamp_ns"] == raw.color.stamp_ns  # the device stamp is kept as it was
    assert obj["host_stamp_ns"] == host  # exact: an int through JSON
    assert obj["stamp_source"] == "mapped"


def _symmetric_36(values: list[float]) -> bool:
    m = np.asarray(values, dtype=float).reshape(6, 6)
    return bool(np.allclose(m, m.T, rtol=1e-3, atol=0.0) and np.all(np.diag(m) > 0))


def test_covariances_in_the_contract(d435_pairs: list[FramePair]) -> None:
    d = load_dictionary("DICT_4X4_50")
    m = MarkersConfig(sizes_m={23: 0.10})
    proc = PairProcessor(MarkerDetector(d, m, stream="color"), MarkerDetector(d, m, stream="ir"))
    result = proc.process(d435_pairs[1])
    obj = json.loads(dumps(result_to_dict(result)))
    for mk, pose in zip(obj["markers"], result.markers, strict=True):
        # 36 numbers, row-major, x y z rx ry rz, in the colour optical frame.
        assert len(mk["cov"]) == 36
        assert _symmetric_36(mk["cov"])
        assert pose.cov is not None
        assert mk["cov"][2 * 6 + 2] == float(f"{pose.cov[2, 2]:.4g}")  # z variance, m^2
        assert mk["consistent"] in (True, False)
        for stream in ("rgb", "ir"):
            assert len(mk[stream]["cov"]) == 36
            assert _symmetric_36(mk[stream]["cov"])
        # The fused pose is at least as certain as either stream, direction by direction.
        for k in range(6):
            assert mk["cov"][7 * k] <= min(mk["rgb"]["cov"][7 * k], mk["ir"]["cov"][7 * k]) * 1.001


def test_covariances_are_null_when_not_estimated() -> None:
    corners = np.array([[0.0, 0.0], [80.0, 0.0], [80.0, 80.0], [0.0, 80.0]])
    T = Transform.from_euler_xyz((3.0, 0.3, 0.0), (0.0, 0.0, 1.0))
    det = Detection(7, "color", corners, 0.15, (PoseCandidate(T, 0.1),))
    (mk,) = fuse([det], [], Transform())
    out = marker_to_dict(mk)
    assert tuple(out) == MARKER_KEYS
    assert out["cov"] is None
    assert out["consistent"] is None
    assert out["rgb"]["cov"] is None


def test_the_contract_prints_no_negative_zero() -> None:
    """A component of -1e-18 (a chain of rotations about one axis) rounds to -0.0, which
    json prints as such; the contract prints 0.0."""
    from retrocam.contract import _pose, _rounded_4g
    from retrocam.geometry import Transform

    T = (
        Transform.from_euler_xyz([0, 0, 0.3], [0, 0, 0.1])
        @ Transform.from_euler_xyz([0, 0, -0.1])
        @ Transform.from_euler_xyz([0, 0, -0.2])
    )
    t, q = _pose(T)
    cov = _rounded_4g((np.diag([-1e-30, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6]) * 0.0 - 0.0).reshape(36))
    printed = json.dumps([t, q, cov])
    assert "-0.0" not in printed
    assert q == [0.0, 0.0, 0.0, 1.0]


def test_covariances_round_as_4g_does() -> None:
    """The covariances are rounded all at once in numpy (``_rounded_4g``); each number
    must be the one ``float(f"{x:.4g}")`` gives, to the last bit: across the decades
    a covariance spans and beyond the exact powers of ten (1e-25..1e6), zeros of
    both signs, subnormals, and values on and next to a rounding tie."""
    from retrocam.contract import _rounded_4g

    rng = np.random.default_rng(7)
    values = rng.standard_normal(20000) * 10.0 ** rng.uniform(-25, 6, 20000)
    ties = (rng.integers(1000, 9999, 2000) + 0.5) * 10.0 ** rng.integers(-22, 3, 2000)
    edges = np.array([0.0, -0.0, 5e-324, -1e-300, 9.9995e-5, 1e22, 999.95, 1e3])
    values = np.concatenate(
        [values, ties, np.nextafter(ties, 0.0), np.nextafter(ties, np.inf), edges]
    )
    got = _rounded_4g(values)
    want = [float(f"{x:.4g}") + 0.0 for x in values.tolist()]
    assert [repr(x) for x in got] == [repr(x) for x in want]


def test_numbers_that_are_not_finite_are_refused_not_written_as_null() -> None:
    """orjson would write NaN as ``null``; the contract refuses it, as ``json`` did with
    ``allow_nan=False``, in a pose, a covariance and a stream's scalars alike."""
    corners = np.array([[0.0, 0.0], [80.0, 0.0], [80.0, 80.0], [0.0, 80.0]])
    T = Transform.from_euler_xyz((3.0, 0.3, 0.0), (0.0, 0.0, 1.0))
    det = Detection(7, "color", corners, 0.15, (PoseCandidate(T, 0.1),))
    (mk,) = fuse([det], [], Transform())
    assert mk.color is not None
    bad_t = Transform._trusted(T.R, np.array([0.0, np.nan, 1.0]))
    cov = np.eye(6) * 1e-6
    cov[2, 2] = np.inf
    huge = np.eye(6) * 1e-6
    huge[0, 0] = np.finfo(np.float64).max  # finite, but rounds to 1.798e308: infinity
    for broken in (
        replace(mk, T_color_marker=bad_t),
        replace(mk, cov=cov),
        replace(mk, cov=huge),
        replace(mk, id=float("nan")),
        replace(mk, color=replace(mk.color, reproj_px=float("nan"))),
        replace(mk, agreement_deg=float("inf")),
    ):
        with pytest.raises(ValueError, match="NaN|number|infinity"):
            marker_to_dict(broken)
    # What orjson cannot write is refused the same way, not with orjson's TypeError.
    with pytest.raises(ValueError, match="cannot be written"):
        dumps({"stamp_ns": 2**64})


def test_a_covariance_shared_by_two_fields_is_two_lists() -> None:
    """A marker seen by one stream has that stream's covariance as its own (one array):
    the two fields must still be lists of their own, so that a caller changing one of
    ``result_to_dict``'s fields does not change the other."""
    corners = np.array([[0.0, 0.0], [80.0, 0.0], [80.0, 80.0], [0.0, 80.0]])
    T = Transform.from_euler_xyz((3.0, 0.3, 0.0), (0.0, 0.0, 1.0))
    cand = PoseCandidate(T, 0.1, cov=np.eye(6) * 1e-6)
    (mk,) = fuse([Detection(7, "color", corners, 0.15, (cand,))], [], Transform())
    assert mk.color is not None and mk.cov is mk.color.cov
    out = marker_to_dict(mk)
    assert out["cov"] == out["rgb"]["cov"] and out["cov"] is not out["rgb"]["cov"]


def test_dumps_writes_numpy_scalars_as_their_numbers() -> None:
    line = dumps({"a": np.float64(0.25), "b": np.int64(3), "c": np.bool_(True), "d": [1e-5]})
    assert json.loads(line) == {"a": 0.25, "b": 3, "c": True, "d": [1e-5]}
    assert " " not in line
