"""Rates of seeded episodes and their intervals: one column alone, and two columns paired.

Grasp columns run the same seeds, so their difference is resampled by episode: a bootstrap
draws episodes with replacement (the same draw for both columns) and recomputes each
column's pooled rate (successes / attempts over the drawn episodes); the 2.5 / 97.5
percentiles of the difference are the 95% interval. An interval holding 0 is a tie.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

__all__ = ["paired_rate_difference", "wilson"]


def wilson(successes: int, trials: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a rate, in percent; it always holds the rate itself.

    At 0 or all successes the interval's end is the rate exactly: computed, ``centre +
    half`` at ``successes == trials`` lands a rounding error below 1 (a rate of 100 above
    its own interval, which a plot's error bar refuses as a negative length)."""
    if not 0 <= successes <= trials:
        raise ValueError(f"successes must lie in 0-{trials} (the trials), got {successes}")
    if trials == 0:
        return (0.0, 100.0)
    phat = successes / trials
    denom = 1 + z * z / trials
    centre = (phat + z * z / (2 * trials)) / denom
    half = z * math.sqrt(phat * (1 - phat) / trials + z * z / (4 * trials * trials)) / denom
    lo = 0.0 if successes == 0 else 100 * min(phat, max(0.0, centre - half))
    hi = 100.0 if successes == trials else 100 * max(phat, min(1.0, centre + half))
    return (lo, hi)


def paired_rate_difference(
    successes_a: Sequence[int],
    trials_a: Sequence[int],
    successes_b: Sequence[int],
    trials_b: Sequence[int],
    *,
    num_resamples: int = 2000,
    seed: int = 0,
) -> dict:
    """Rate of column a minus rate of column b, in percent points, over the same episodes
    (entry k of every sequence is episode k). -> {"diff", "ci95": [lo, hi], "episodes"}."""
    arrays = [np.asarray(x, dtype=float) for x in (successes_a, trials_a, successes_b, trials_b)]
    if len({len(x) for x in arrays}) != 1 or len(arrays[0]) == 0:
        raise ValueError("need four equally long, non-empty per-episode sequences")
    sa, na, sb, nb = arrays
    if np.any(sa > na) or np.any(sb > nb) or np.any(sa < 0) or np.any(sb < 0):
        raise ValueError("successes must lie between 0 and the episode's trials")

    def rate(s: np.ndarray, n: np.ndarray) -> np.ndarray:
        total = n.sum(-1)
        return 100.0 * np.divide(s.sum(-1), total, out=np.zeros_like(total), where=total > 0)

    rng = np.random.default_rng(seed)
    draw = rng.integers(0, len(sa), size=(num_resamples, len(sa)))
    boot = rate(sa[draw], na[draw]) - rate(sb[draw], nb[draw])
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return {
        "diff": float(rate(sa, na) - rate(sb, nb)),
        "ci95": [float(lo), float(hi)],
        "episodes": len(sa),
    }
