"""Matching the copies of one marker id in a pair to what follows them over time.

An id printed more than once is seen as several markers of one id. The
search's predictions (``search/predict.py``) and the tracker stage
(``stages/tracker.py``) each keep a history or a track per copy, and match the
copies of a pair to them by distance; fusion pairs a stream's copies with the
other stream's (``fuse._pair_up``), and IR's detections take colour's earlier
predictions under ``guide: ir_first`` (``search/guide.py``), the same way. The match is the one-to-one assignment
with the least summed distance, not the nearest pair first: two copies moving
together by more than half their spacing in a step would be swapped by the
nearest-first rule, and are not by the sum. A distance that is not finite
(a NaN measurement) is never matched.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterable, Sequence

#: Up to this many assignments (6 copies and 6 tracks: 6! = 720), every one is tried;
#: beyond, nearest first. A pair holds as many copies of an id as were printed, and an
#: id has about as many histories or tracks, so this is never reached in practice.
_EXHAUSTIVE = 720


def assign(cost: Sequence[Sequence[float]]) -> list[int | None]:
    """For each row, the column matched to it, or None: one-to-one, least summed cost.

    ``cost[i][j]`` is the distance from row ``i`` (a copy seen now) to column ``j``
    (a history or a track). As many rows are matched as can be, then with the least
    sum; a pair whose cost is not finite is never matched. Beyond ``_EXHAUSTIVE``
    assignments, nearest first, one to one, which may match fewer or sum more.
    """
    rows = len(cost)
    cols = len(cost[0]) if rows else 0
    if not rows or not cols:
        return [None] * rows
    if math.perm(max(rows, cols), min(rows, cols)) > _EXHAUSTIVE:
        return _nearest_first(cost, rows, cols)
    best: tuple[int, float, tuple[int | None, ...]] | None = None
    options: Iterable[tuple[int | None, ...]]
    if rows <= cols:
        options = itertools.permutations(range(cols), rows)
    else:
        options = (_rows_to_cols(perm, rows) for perm in itertools.permutations(range(rows), cols))
    for option in options:
        matched = 0
        total = 0.0
        for i, j in enumerate(option):
            if j is None:
                continue
            c = cost[i][j]
            if math.isfinite(c):
                matched += 1
                total += c
        # The most pairs that can be matched, then the least sum.
        if best is None or (-matched, total) < (-best[0], best[1]):
            best = (matched, total, option)
    assert best is not None
    return [
        j if j is not None and math.isfinite(cost[i][j]) else None for i, j in enumerate(best[2])
    ]


def assign_by_id(
    row_ids: Sequence[int], col_ids: Sequence[int], cost: Callable[[int, int], float]
) -> list[int | None]:
    """``assign`` within each id: row ``i`` can only be matched to a column of its own id,
    at ``cost(i, j)``. An id seen once on either side costs one call of ``cost`` per
    pair of that id, as a lookup would; only the ids seen more than once are matched
    as a whole."""
    cols_of: dict[int, list[int]] = {}
    for j, marker_id in enumerate(col_ids):
        cols_of.setdefault(marker_id, []).append(j)
    rows_of: dict[int, list[int]] = {}
    for i, marker_id in enumerate(row_ids):
        rows_of.setdefault(marker_id, []).append(i)
    out: list[int | None] = [None] * len(row_ids)
    for marker_id, rows in rows_of.items():
        cols = cols_of.get(marker_id, [])
        matched = assign([[cost(i, j) for j in cols] for i in rows])
        for i, k in zip(rows, matched, strict=True):
            out[i] = None if k is None else cols[k]
    return out


def _rows_to_cols(perm: tuple[int, ...], rows: int) -> tuple[int | None, ...]:
    """Columns ``0..len(perm)-1`` given to rows ``perm``: as a row-to-column tuple."""
    out: list[int | None] = [None] * rows
    for j, i in enumerate(perm):
        out[i] = j
    return tuple(out)


def _nearest_first(cost: Sequence[Sequence[float]], rows: int, cols: int) -> list[int | None]:
    pairs = sorted(
        (cost[i][j], i, j) for i in range(rows) for j in range(cols) if math.isfinite(cost[i][j])
    )
    out: list[int | None] = [None] * rows
    taken: set[int] = set()
    for _, i, j in pairs:
        if out[i] is None and j not in taken:
            out[i] = j
            taken.add(j)
    return out
