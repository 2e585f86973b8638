"""Paired comparison of two estimators scored on the same objects.

The benchmark's means differ by fractions of a point between strong methods, so a table of
means alone cannot say whether one is better. Both columns saw the same objects, so the
difference is resampled pairwise: a stratified bootstrap draws each category's objects with
replacement (its count kept, as the metric is the unweighted mean over categories) and
recomputes the difference of the two category means; the 2.5 / 97.5 percentiles are the
95% interval. An interval that contains 0 is a tie at this sample size.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from perception.evaluation.metrics import ObjectScore, per_object

__all__ = ["paired_difference"]


def paired_difference(
    a: Sequence[ObjectScore],
    b: Sequence[ObjectScore],
    *,
    metric: str,
    num_resamples: int = 2000,
    seed: int = 0,
) -> dict:
    """``a`` and ``b`` score the same objects in the same order. -> {"diff": mean over
    categories of a minus that of b, "ci95": [lo, hi]} in the metric's units."""
    if len(a) != len(b) or not a:
        raise ValueError(f"need two equally long, non-empty score lists, got {len(a)}, {len(b)}")
    cats = np.array([s.category for s in a])
    if any(s.category != t.category for s, t in zip(a, b)):
        raise ValueError("the two score lists are not over the same objects")
    delta = per_object(a, metric) - per_object(b, metric)
    rng = np.random.default_rng(seed)
    names = sorted(set(cats))
    boot = np.zeros(num_resamples)
    for name in names:
        d = delta[cats == name]
        boot += d[rng.integers(0, len(d), size=(num_resamples, len(d)))].mean(1)
    boot /= len(names)
    diff = float(np.mean([delta[cats == name].mean() for name in names]))
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return {"diff": diff, "ci95": [float(lo), float(hi)]}
