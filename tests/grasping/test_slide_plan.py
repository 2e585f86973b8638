"""A slide plan's checks at the boundary."""

from __future__ import annotations

import numpy as np
import pytest

from grasping.slide import SlidePlan


def test_a_direction_is_made_unit_and_the_end_follows() -> None:
    plan = SlidePlan(np.array([0.5, 0.1, 0.03]), np.array([0.0, 2.0, 0.0]), 0.3)
    np.testing.assert_allclose(plan.direction_world, [0.0, 1.0, 0.0])
    np.testing.assert_allclose(plan.end_world, [0.5, 0.4, 0.03])


@pytest.mark.parametrize(
    ("contact", "direction", "distance", "message"),
    [
        ([0.5, 0.1, 0.03], [0.0, 0.0, 1.0], 0.3, "horizontal"),
        ([0.5, 0.1, 0.03], [0.0, 1.0, 0.5], 0.3, "horizontal"),
        ([0.5, 0.1, 0.03], [0.0, 1.0, 0.0], 0.0, "distance"),
        ([0.5, 0.1, 0.03], [0.0, 1.0, 0.0], np.nan, "distance"),
        ([0.5, np.nan, 0.03], [0.0, 1.0, 0.0], 0.3, "contact"),
        ([0.5, 0.1], [0.0, 1.0, 0.0], 0.3, "contact"),
    ],
)
def test_bad_plans_are_refused_with_the_reason(contact, direction, distance, message) -> None:
    with pytest.raises(ValueError, match=message):
        SlidePlan(np.array(contact, dtype=float), np.array(direction, dtype=float), distance)
