"""Matching the copies of one marker id to their histories or tracks (retrocam/assignment.py)."""

from __future__ import annotations

import itertools
import math

import numpy as np

from retrocam.assignment import assign, assign_by_id

NAN = math.nan


def test_two_copies_moving_together_are_not_swapped() -> None:
    # Two prints 12 cm apart, both moved 6.7 cm (2 m/s at 30 fps) towards the second's old
    # place: nearest first would give the first copy's new place to the second's track
    # (5.3 cm) and swap them; the least sum keeps each with its own.
    old, new = (0.0, 12.0), (6.7, 18.7)
    cost = [[abs(n - o) for o in old] for n in new]
    assert assign(cost) == [0, 1]


def test_leftovers_and_distances_that_are_not_numbers() -> None:
    assert assign([[1.0], [0.5]]) == [None, 0]  # a copy just come into view
    assert assign([[2.0, 1.0]]) == [1]  # one copy seen, two tracks
    assert assign([[NAN, 1.0]]) == [1]
    assert assign([[NAN]]) == [None]  # a NaN measurement is never matched
    assert assign([[NAN, 3.0], [1.0, 2.0]]) == [1, 0]  # matching all beats a smaller sum
    assert assign([]) == [] and assign([[], []]) == [None, None]


def test_the_least_sum_over_every_assignment() -> None:
    # Up to 5 on a side every assignment is tried: the result is the brute force's.
    rng = np.random.default_rng(3)
    for _ in range(300):
        rows, cols = (int(n) for n in rng.integers(1, 6, 2))
        cost = rng.uniform(0.0, 1.0, (rows, cols)).tolist()
        got = assign(cost)
        total = sum(cost[i][j] for i, j in enumerate(got) if j is not None)
        assert sum(j is not None for j in got) == min(rows, cols)
        assert len({j for j in got if j is not None}) == min(rows, cols)
        m = min(rows, cols)
        best = min(
            sum(cost[i][j] for i, j in zip(r, c, strict=True))
            for r in itertools.combinations(range(rows), m)
            for c in itertools.permutations(range(cols), m)
        )
        assert math.isclose(total, best, abs_tol=1e-12)


def test_many_copies_are_matched_nearest_first() -> None:
    # Beyond 720 assignments (never seen on a robot, but possible) the match is nearest
    # first, one to one: still every row matched while columns last.
    cost = [[abs(i - j) + 0.1 * j for j in range(8)] for i in range(7)]
    got = assign(cost)
    assert got == list(range(7))


def test_matching_by_id_keeps_ids_apart() -> None:
    # Rows of ids 7, 9, 7 against columns 9, 7, 7, 11: a row is only matched to its own
    # id's columns, copies of 7 with the least summed distance; id 11 has no row.
    rows, cols = [7, 9, 7], [9, 7, 7, 11]
    where = {0: 0.0, 1: 5.0, 2: 1.0}  # rows' positions
    at = {0: 5.0, 1: 0.9, 2: 0.1, 3: 0.0}  # columns' positions
    calls = []

    def cost(i: int, j: int) -> float:
        calls.append((i, j))
        return abs(where[i] - at[j])

    assert assign_by_id(rows, cols, cost) == [2, 0, 1]
    assert all(rows[i] == cols[j] for i, j in calls)  # never asked across ids
    assert assign_by_id([5], [6], cost) == [None]
