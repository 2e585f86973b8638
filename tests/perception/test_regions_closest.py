"""``regions._closest``: the pruned nearest-pair search gives what one full query gives."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from perception.frames.regions import _closest


def _full(tree: cKDTree, points: np.ndarray, bound: float):
    gap, j = tree.query(points, distance_upper_bound=bound)
    first = int(np.argmin(gap))
    return None if not gap[first] < bound else (float(gap[first]), first, int(j[first]))


@pytest.mark.parametrize("seed", range(20))
@pytest.mark.parametrize("bound", [0.005, 0.02, 0.12, np.inf])
def test_closest_matches_one_full_query(seed: int, bound: float) -> None:
    rng = np.random.default_rng(seed)
    # Two surface-like clouds, a few millimetres to a few centimetres apart, float32 as
    # the frame's points; some points repeat (ties in the distance) to test the first.
    big = rng.uniform([0.0, 0.0, 0.5], [0.1, 0.1, 0.52], size=(int(rng.integers(3, 3000)), 3))
    shift = rng.uniform(0.0, 0.08)
    small = rng.uniform([0.1, 0.0, 0.5], [0.15, 0.1, 0.52], size=(int(rng.integers(1, 800)), 3))
    small[:, 0] += shift
    small = np.concatenate([small, small[: len(small) // 3]]).astype(np.float32)
    big = big.astype(np.float32)
    tree = cKDTree(big, balanced_tree=False, compact_nodes=False)
    got = _closest(tree, small, big.min(axis=0), big.max(axis=0), bound)
    assert got == _full(tree, small, bound)


def test_closest_none_beyond_the_bound() -> None:
    big = np.zeros((5, 3), np.float32)
    small = np.full((100, 3), 1.0, np.float32)
    tree = cKDTree(big)
    assert _closest(tree, small, big.min(axis=0), big.max(axis=0), 1.0) is None
    d, first, partner = _closest(tree, small, big.min(axis=0), big.max(axis=0), 2.0)
    assert (first, partner) == (0, 0) and d == pytest.approx(np.sqrt(3.0))
