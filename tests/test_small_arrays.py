"""The lock-keeping stand-ins for small numpy calls give numpy's own answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from retrocam.small_arrays import norm, rows


@pytest.mark.parametrize("n", [1, 2, 3, 4, 6, 12, 100])
def test_norm_is_numpys(n: int) -> None:
    rng = np.random.default_rng(n)
    for _ in range(200):
        v = rng.normal(scale=10.0 ** rng.integers(-6, 4), size=n)
        # Both are sqrt(sum of squares); BLAS may sum in another order: 4 ulp.
        assert norm(v) == pytest.approx(float(np.linalg.norm(v)), rel=4 * np.finfo(float).eps)


def test_norm_of_matrices_lists_and_edge_values() -> None:
    m = np.arange(12.0).reshape(3, 4)
    assert norm(m) == pytest.approx(float(np.linalg.norm(m)), rel=1e-15)
    assert norm([3, 4]) == 5.0
    assert norm(np.zeros(3)) == 0.0
    assert norm(np.array([1.0, -2.0, 2.0], dtype=np.float32)) == 3.0
    assert math.isnan(norm([1.0, math.nan, 0.0]))
    assert norm([math.inf, 0.0]) == math.inf
    assert isinstance(norm(np.ones(3)), float)


def test_rows_are_fancy_indexing() -> None:
    a = np.arange(5 * 4 * 2, dtype=np.float64).reshape(5, 4, 2)
    for index in ([0], [4, 1], [2, 2, 0], [-1, 0], [0, 1, 2, 3, 4]):
        got = rows(a, index)
        assert got.dtype == a.dtype
        np.testing.assert_array_equal(got, a[index])
    got = rows(a, [1])
    got[0, 0, 0] = -1.0  # a new array, not a view of ``a``
    assert a[1, 0, 0] == 8.0


def test_rows_of_nothing_keep_the_shape_and_type() -> None:
    a = np.zeros((3, 4, 2), dtype=np.float32)
    empty = rows(a, [])
    assert empty.shape == (0, 4, 2)
    assert empty.dtype == np.float32
    with pytest.raises(IndexError):
        rows(a, [3])


def test_rows_take_an_index_array_and_refuse_a_mask() -> None:
    a = np.arange(3 * 4 * 2, dtype=np.float64).reshape(3, 4, 2)
    np.testing.assert_array_equal(rows(a, np.array([0])), a[[0]])
    mask = np.array([True, False, True])
    np.testing.assert_array_equal(rows(a, np.flatnonzero(mask).tolist()), a[mask])
    assert rows(a, np.flatnonzero(~np.ones(3, bool))).shape == (0, 4, 2)
    for bad in ([True, False, True], mask):
        with pytest.raises(TypeError, match="not a mask"):
            rows(a, bad)
