"""Shape priors fitted to observed points: profiles recover the shape the camera saw, the
templates read their radii from them, and no template closes across more than the opening."""

from __future__ import annotations

import numpy as np
import pytest

from grasping.gripper import MAX_OPENING
from grasping.profile import template_profile
from grasping.shapes import VESSEL_WALL, ShapePrior
from grasping.templates import MAX_WIDTH, make_templates
from perception.symmetry import Symmetry

AXIS = Symmetry.continuous((0.0, 0.0, 1.0), flip=False)
# A wine-like bottle too wide to hold by its body: 8.8 cm body, 2.2 cm neck, 28 cm tall.
BODY_R, NECK_R, HEIGHT = 0.044, 0.011, 0.28
BODY_TOP, NECK_BOTTOM = 0.16, 0.21


def _bottle_radius(h: np.ndarray) -> np.ndarray:
    """Radius at height h above the bottle's bottom: body, a cosine shoulder, the neck."""
    s = np.clip((h - BODY_TOP) / (NECK_BOTTOM - BODY_TOP), 0.0, 1.0)
    return NECK_R + (BODY_R - NECK_R) * 0.5 * (1 + np.cos(np.pi * s))


def _visible_points(radius_fn, height, num, rng, *, noise=1e-3, axis_x=0.0):
    """Canonical-frame points of a solid of revolution seen from +x: the half of its side
    facing the camera and the top, with depth noise."""
    h = rng.uniform(0.0, height, num)
    azimuth = rng.uniform(-0.45 * np.pi, 0.45 * np.pi, num)
    r = radius_fn(h)
    points = np.column_stack([axis_x + r * np.cos(azimuth), r * np.sin(azimuth), h - height / 2])
    return points + rng.normal(0.0, noise, points.shape)


def test_profile_fit_recovers_a_bottle_neck() -> None:
    rng = np.random.default_rng(0)
    points = _visible_points(_bottle_radius, HEIGHT, 4000, rng)
    size = np.array([2 * BODY_R, 2 * BODY_R, HEIGHT])
    prior = ShapePrior.from_points("bottle", size, points)
    neck_z = np.linspace(NECK_BOTTOM + 0.01, HEIGHT - 0.005, 10) - HEIGHT / 2
    body_z = np.linspace(0.01, BODY_TOP - 0.01, 10) - HEIGHT / 2
    assert np.all(np.abs(prior.profile.at(neck_z) - NECK_R) < 0.003)
    assert np.all(np.abs(prior.profile.at(body_z) - BODY_R) < 0.003)
    # The size alone would have put the neck elsewhere: the fit is what found it.
    template = template_profile("bottle", size)
    assert np.all(np.abs(template.at(neck_z) - NECK_R) > 0.005)
    # The body is wider than the opening: only the neck and the top are grasped, across
    # the neck's own width.
    templates = make_templates(category="bottle", size=size, symmetry=AXIS, shape=prior)
    assert set(templates.name) == {"neck", "top"}
    assert templates.too_wide > 0
    neck = np.array([n == "neck" for n in templates.name])
    assert np.all(np.abs(templates.width[neck] - 2 * NECK_R) < 0.006)


def test_unseen_bins_are_filled_and_the_fit_stays_inside_the_size() -> None:
    """Points only of the lower half and a few strays far outside: the upper half comes
    from the template, the strays are clamped to the size's radius."""
    rng = np.random.default_rng(1)
    size = np.array([0.06, 0.06, 0.12])
    points = _visible_points(lambda h: np.full_like(h, 0.02), 0.06, 1500, rng)
    points[:, 2] -= 0.03
    strays = np.column_stack([np.full(20, 0.035), np.zeros(20), rng.uniform(-0.06, 0.0, 20)])
    prior = ShapePrior.from_points("can", size, np.concatenate([points, strays]))
    lower = prior.profile.at(np.linspace(-0.055, -0.005, 20))
    upper = prior.profile.at(np.linspace(0.01, 0.06, 20))
    assert np.all(np.abs(lower - 0.02) < 0.003)
    assert np.allclose(upper, 0.03)
    assert prior.profile.radius.max() <= 0.03 + 1e-12
    assert not prior.profile.observed[-1] and prior.profile.observed[1]


def test_mug_body_fit_leaves_the_handle_out_and_finds_it() -> None:
    rng = np.random.default_rng(2)
    body_r, height, handle_out = 0.04, 0.1, 0.03
    size = np.array([2 * body_r + handle_out, 2 * body_r, height])
    axis_x = body_r - size[0] / 2
    # The body seen from +y (the handle in view), and a handle bar along its outer face.
    h = rng.uniform(0.0, height, 3000)
    a = rng.uniform(0.05 * np.pi, 0.95 * np.pi, 3000)
    body = np.column_stack([axis_x + body_r * np.cos(a), body_r * np.sin(a), h - height / 2])
    hz = rng.uniform(-0.01, 0.04, 400)
    handle = np.column_stack(
        [np.full(400, size[0] / 2 - 0.003), rng.uniform(-0.008, 0.008, 400), hz]
    )
    prior = ShapePrior.from_points("mug", size, np.concatenate([body, handle]))
    assert np.all(np.abs(prior.profile.radius - body_r) < 0.002)
    assert prior.handle.observed
    assert prior.handle.z_lo == pytest.approx(-0.01, abs=0.004)
    assert prior.handle.z_hi == pytest.approx(0.04, abs=0.004)
    templates = make_templates(category="mug", size=size, symmetry=Symmetry.none(), shape=prior)
    handle_grasp = np.array([n == "handle" for n in templates.name])
    # Pinched at the middle of the handle that was seen, not of the template's (z = 0).
    assert handle_grasp.any()
    assert np.allclose(templates.T_obj_grasp[handle_grasp, 2, 3], 0.015, atol=0.003)


def test_a_tapered_cup_is_pinched_at_its_fitted_rim() -> None:
    rng = np.random.default_rng(3)
    height, r_bottom, r_top = 0.1, 0.025, 0.04

    def radius(h):
        return r_bottom + (r_top - r_bottom) * h / height

    size = np.array([2 * r_top, 2 * r_top, height])
    points = _visible_points(radius, height, 3000, rng)
    prior = ShapePrior.from_points("cup", size, points)
    templates = make_templates(category="cup", size=size, symmetry=AXIS, shape=prior)
    rim = np.array([n == "rim" for n in templates.name])
    assert rim.any()
    z = templates.T_obj_grasp[rim, 2, 3]
    expected = radius(z + height / 2) - 0.5 * VESSEL_WALL
    assert np.all(np.abs(np.hypot(*templates.T_obj_grasp[rim, :2, 3].T) - expected) < 0.003)
    # Across the body low enough that the palm (3.9 cm behind the grasp point, 6.4 cm tall)
    # clears the 8 cm rim, closing across the body's width there, not the rim's.
    side = np.array([n == "side" for n in templates.name])
    assert side.any()
    z = templates.T_obj_grasp[side, 2, 3] + height / 2
    assert np.all(z + 0.032 < height - 0.01)
    assert np.all(np.abs(templates.width[side] - 2 * radius(z + 0.0105)) < 0.004)


SYMMETRY = {
    "mug": Symmetry.none(),
    "cup": AXIS,
    "bowl": AXIS,
    "bottle": AXIS,
    "can": Symmetry.continuous((0.0, 0.0, 1.0), flip=True),
    "box": Symmetry.box(),
}


@pytest.mark.parametrize("category", list(SYMMETRY))
def test_no_template_closes_across_more_than_the_opening(category: str) -> None:
    """Over sizes far beyond today's ranges (2-25 cm), every template's span fits the
    opening with its clearance, and so does the span the fingers find on the prior."""
    rng = np.random.default_rng(4)
    proposed = 0
    for _ in range(12):
        size = rng.uniform(0.02, 0.25, 3)
        if category != "box":
            size[1] = size[0] if category != "mug" else size[0] * rng.uniform(0.6, 0.9)
        templates = make_templates(category=category, size=size, symmetry=SYMMETRY[category])
        proposed += len(templates)
        assert np.all(templates.width <= MAX_WIDTH + 1e-12)
        assert np.all(templates.opening <= MAX_OPENING + 1e-12)
        # Closing-line probes sit at most 3.3 mm apart at the full opening.
        assert np.all(templates.contact_hi - templates.contact_lo <= MAX_WIDTH + 0.0035)
    assert proposed > 0
