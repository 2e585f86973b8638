"""The paired bootstrap of a metric difference between two estimators."""

from __future__ import annotations

import math

import pytest

from perception.evaluation.metrics import ObjectScore, aggregate
from perception.evaluation.paired import paired_difference


def _score(category: str, rot_deg: float, iou: float = 0.9) -> ObjectScore:
    return ObjectScore(category, iou, math.radians(rot_deg), 0.001, 0.001, 0.01)


def test_identical_columns_differ_by_exactly_zero():
    scores = [_score(c, r) for c in ("can", "box") for r in (1.0, 3.0, 8.0, 20.0)]
    out = paired_difference(scores, scores, metric="5deg2cm")
    assert out == {"diff": 0.0, "ci95": [0.0, 0.0]}


def test_difference_is_the_difference_of_the_category_means():
    # can: a passes 20/20, b 10/20; box: both pass 1/4 -> difference (50 + 0) / 2 = 25 points
    a = [_score("can", 1.0)] * 20 + [_score("box", 1.0)] + [_score("box", 30.0)] * 3
    b = [_score("can", 1.0)] * 10 + [_score("can", 30.0)] * 10 + a[20:]
    out = paired_difference(a, b, metric="5deg2cm", seed=1)
    means = aggregate(a)["mean"]["5deg2cm"] - aggregate(b)["mean"]["5deg2cm"]
    assert out["diff"] == pytest.approx(25.0) == pytest.approx(means)
    lo, hi = out["ci95"]
    assert 0.0 < lo <= 25.0 <= hi <= 50.0


def test_noisy_tie_has_an_interval_around_zero():
    a = [_score("mug", r) for r in (1, 9, 1, 9, 1, 9, 1, 9)]
    b = [_score("mug", r) for r in (9, 1, 9, 1, 9, 1, 9, 1)]
    out = paired_difference(a, b, metric="5deg2cm")
    assert out["diff"] == 0.0 and out["ci95"][0] < 0.0 < out["ci95"][1]
    rot = paired_difference(a, b, metric="rot_err_deg")
    assert rot["diff"] == pytest.approx(0.0)


def test_mismatched_lists_are_refused():
    with pytest.raises(ValueError, match="equally long"):
        paired_difference([_score("can", 1.0)], [], metric="5deg2cm")
    with pytest.raises(ValueError, match="same objects"):
        paired_difference([_score("can", 1.0)], [_score("box", 1.0)], metric="5deg2cm")
    with pytest.raises(ValueError, match="unknown metric"):
        paired_difference([_score("can", 1.0)], [_score("can", 1.0)], metric="6deg")
