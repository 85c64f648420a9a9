"""Running percentiles: numpy's default definition, without numpy's percentile."""

from __future__ import annotations

import numpy as np
import pytest

from retrocam.stats import Percentiles


@pytest.mark.parametrize("n", [1, 2, 3, 10, 1024, 3000])
def test_percentiles_equal_numpys_linear_definition(n: int, rng: np.random.Generator) -> None:
    p = Percentiles(window=1024)
    values = rng.lognormal(2.0, 1.0, n)  # latencies: positive, skewed
    for v in values:
        p.add(v)
    window = values[-1024:]
    for q in (0, 1, 50, 90, 99, 99.9, 100):
        # numpy's lerp rounds differently past the middle: equal to 1e-12, not to the bit
        assert p.percentile(q) == pytest.approx(np.percentile(window, q), rel=1e-12)
    assert p.count == n


def test_no_samples_and_bad_quantiles() -> None:
    p = Percentiles()
    assert p.percentile(50) is None
    p.add(3.0)
    assert p.percentile(0) == p.percentile(100) == 3.0
    with pytest.raises(ValueError, match="between 0 and 100"):
        p.percentile(101)
