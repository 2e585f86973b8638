"""Episode rates: Wilson intervals and the paired bootstrap of two columns."""

from __future__ import annotations

import numpy as np
import pytest

from flowgrasp.eval.stats import paired_rate_difference, wilson


def test_wilson_brackets_the_rate_and_narrows_with_trials():
    lo, hi = wilson(45, 50)
    assert lo < 90.0 < hi
    lo2, hi2 = wilson(450, 500)
    assert lo < lo2 < 90.0 < hi2 < hi
    assert wilson(50, 50)[1] == 100.0 and wilson(0, 50)[0] == 0.0


def test_wilson_holds_its_own_rate_at_every_count():
    # Computed, the ends at 0 and at all successes land a rounding error inside the rate
    # (6 of 6 gave 99.99999999999999): a plot's error bar then has a negative length.
    for n in range(1, 120):
        for k in range(n + 1):
            lo, hi = wilson(k, n)
            assert 0.0 <= lo <= 100 * k / n <= hi <= 100.0, (k, n)
    assert wilson(6, 6)[1] == 100.0 and wilson(0, 11)[0] == 0.0


@pytest.mark.parametrize("k, n", [(7, 6), (-1, 6)])
def test_wilson_refuses_counts_outside_the_trials(k, n):
    with pytest.raises(ValueError, match="successes must lie in 0-6"):
        wilson(k, n)


def test_identical_columns_tie_exactly():
    s, n = [1, 0, 1, 1, 0], [1, 1, 1, 1, 1]
    out = paired_rate_difference(s, n, s, n)
    assert out["diff"] == 0.0 and out["ci95"] == [0.0, 0.0]


def test_a_better_column_has_an_interval_above_zero():
    rng = np.random.default_rng(0)
    b = (rng.random(200) < 0.6).astype(int)
    a = np.maximum(b, (rng.random(200) < 0.5).astype(int))  # a succeeds wherever b does
    ones = np.ones(200, dtype=int)
    out = paired_rate_difference(a, ones, b, ones, seed=1)
    assert out["diff"] == pytest.approx(100 * (a.mean() - b.mean()))
    assert 0.0 < out["ci95"][0] <= out["diff"] <= out["ci95"][1]
    flipped = paired_rate_difference(b, ones, a, ones, seed=1)
    assert flipped["ci95"][1] < 0.0


def test_pairing_is_tighter_than_independent_noise():
    # Episodes that are hard for both columns: pairing cancels that shared difficulty.
    rng = np.random.default_rng(2)
    hard = rng.random(300) < 0.5
    a = (~hard | (rng.random(300) < 0.1)).astype(int)
    b = (~hard).astype(int)
    ones = np.ones(300, dtype=int)
    out = paired_rate_difference(a, ones, b, ones)
    width = out["ci95"][1] - out["ci95"][0]
    independent = 2 * 1.96 * np.sqrt(a.var() / 300 + b.var() / 300) * 100
    assert width < 0.5 * independent


def test_pooled_over_clutter_rounds_and_bad_input():
    out = paired_rate_difference([3, 5], [5, 5], [2, 5], [4, 5])
    assert out["diff"] == pytest.approx(100 * (8 / 10 - 7 / 9))
    with pytest.raises(ValueError, match="equally long"):
        paired_rate_difference([1], [1], [1, 0], [1, 1])
    with pytest.raises(ValueError, match="between 0"):
        paired_rate_difference([2], [1], [1], [1])
