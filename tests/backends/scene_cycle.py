"""Which rendered scene a stand-in device shows as its frame ``n``."""

from __future__ import annotations


def scene_of(n: int, cycle: int, back_and_forth: bool = False) -> int:
    """The render of frame ``n`` among ``cycle``: in a loop (0, 1, ..., cycle - 1, 0, ...:
    the markers jump back every ``cycle`` frames), or back and forth (0, ..., cycle - 1,
    ..., 1, 0, ...: they move on without a jump, and turn round at each end)."""
    if not back_and_forth or cycle < 2:
        return n % cycle
    k = n % (2 * cycle - 2)
    return k if k < cycle else 2 * cycle - 2 - k
