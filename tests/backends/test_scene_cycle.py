"""The stand-in devices' order of rendered scenes."""

from __future__ import annotations

from tests.backends.scene_cycle import scene_of


def test_a_loop_jumps_back_and_back_and_forth_turns_round() -> None:
    assert [scene_of(n, 4) for n in range(9)] == [0, 1, 2, 3, 0, 1, 2, 3, 0]
    assert [scene_of(n, 4, True) for n in range(9)] == [0, 1, 2, 3, 2, 1, 0, 1, 2]
    # Every step of the back-and-forth order moves to a neighbouring render: no jump.
    assert all(abs(scene_of(n + 1, 30, True) - scene_of(n, 30, True)) == 1 for n in range(200))
    assert [scene_of(n, 1, True) for n in range(3)] == [0, 0, 0]
