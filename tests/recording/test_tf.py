"""Chaining transforms between frames."""

from __future__ import annotations

import numpy as np

from retrocam.geometry import Transform
from retrocam.recording.tf import TfGraph


def test_chain_through_a_common_parent_in_both_directions() -> None:
    g = TfGraph()
    T_link_color = Transform.from_euler_xyz((0.1, 0.0, 0.2), (0.0, 0.015, 0.0))
    T_link_ir = Transform.from_euler_xyz((0.0, -0.05, 0.0), (0.0, -0.035, 0.001))
    g.add("camera_link", "color_optical", T_link_color)
    g.add("camera_link", "ir_optical", T_link_ir)
    T = g.lookup("color_optical", "ir_optical")
    assert T is not None
    assert T.almost_equal(T_link_color.inverse() @ T_link_ir, atol_m=1e-12, atol_rad=1e-12)
    back = g.lookup("ir_optical", "color_optical")
    assert back is not None
    assert back.almost_equal(T.inverse(), atol_m=1e-12, atol_rad=1e-12)
    p = np.array([0.1, 0.2, 1.0])
    assert np.allclose(T @ (back @ p), p)


def test_unconnected_and_unknown_frames() -> None:
    g = TfGraph()
    g.add("a", "b", Transform())
    g.add("c", "d", Transform())
    assert g.lookup("a", "d") is None
    assert g.lookup("a", "zzz") is None
    lookup = g.lookup("a", "a")
    assert lookup is not None
    assert lookup.almost_equal(Transform())
    assert g.frames == {"a", "b", "c", "d"}


def test_latest_edge_wins() -> None:
    g = TfGraph()
    g.add("a", "b", Transform(t=np.array([1.0, 0, 0])))
    g.add("a", "b", Transform(t=np.array([2.0, 0, 0])))
    T = g.lookup("a", "b")
    assert T is not None
    assert T.t[0] == 2.0
