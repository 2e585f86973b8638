"""Grasp templates land on the object, for every category and across its sizes."""

from __future__ import annotations

import numpy as np
import pytest

from geometry.rigid import invert, make_T, rot_z
from grasping.gripper import MAX_OPENING
from grasping.shapes import ShapePrior, polygon_sdf
from grasping.templates import RING_STEP, make_templates
from perception.symmetry import Symmetry

SYMMETRY = {
    "mug": Symmetry.none(),
    "cup": Symmetry.continuous((0.0, 0.0, 1.0), flip=False),
    "bowl": Symmetry.continuous((0.0, 0.0, 1.0), flip=False),
    "bottle": Symmetry.continuous((0.0, 0.0, 1.0), flip=False),
    "can": Symmetry.continuous((0.0, 0.0, 1.0), flip=True),
    "box": Symmetry.box(),
}
# Small, middle and large instances of each procedural family (bbox extents, metres).
SIZES = {
    "mug": [(0.088, 0.068, 0.075), (0.112, 0.08, 0.095), (0.15, 0.101, 0.11)],
    "cup": [(0.05, 0.05, 0.06), (0.07, 0.07, 0.1), (0.1, 0.1, 0.14)],
    "bowl": [(0.11, 0.11, 0.04), (0.135, 0.135, 0.055), (0.16, 0.16, 0.07)],
    "bottle": [(0.049, 0.049, 0.15), (0.058, 0.058, 0.19), (0.068, 0.068, 0.23)],
    "can": [(0.051, 0.051, 0.07), (0.06, 0.06, 0.1), (0.068, 0.068, 0.13)],
    "box": [(0.066, 0.054, 0.03), (0.11, 0.06, 0.045), (0.16, 0.072, 0.06)],
}
CASES = [(c, s) for c, sizes in SIZES.items() for s in sizes]


def _segment_hits_box(a: np.ndarray, b: np.ndarray, half: np.ndarray) -> np.ndarray:
    """(G,) whether segments a -> b ((G, 3) each) cross the box |x| <= half (slab method)."""
    d = b - a
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-half - a) / d
        t2 = (half - a) / d
    lo = np.where(d == 0, np.where(np.abs(a) <= half, -np.inf, np.inf), np.minimum(t1, t2))
    hi = np.where(d == 0, np.where(np.abs(a) <= half, np.inf, -np.inf), np.maximum(t1, t2))
    t_in = np.maximum(lo.max(axis=1), 0.0)
    t_out = np.minimum(hi.min(axis=1), 1.0)
    return t_in <= t_out


@pytest.mark.parametrize(("category", "size"), CASES)
def test_closing_lines_cross_the_true_box(category: str, size: tuple) -> None:
    """With the true pose, every template's closing line passes through the object's box."""
    rng = np.random.default_rng(0)
    size = np.asarray(size)
    templates = make_templates(category=category, size=size, symmetry=SYMMETRY[category])
    assert len(templates) > 0
    T_world_obj = make_T(rot_z(rng.uniform(0, 2 * np.pi)), rng.uniform(-0.3, 0.3, 3))
    T_world_grasp = T_world_obj @ templates.T_obj_grasp
    half_open = 0.5 * templates.opening[:, None]
    a = T_world_grasp[:, :3, 3] - half_open * T_world_grasp[:, :3, 1]
    b = T_world_grasp[:, :3, 3] + half_open * T_world_grasp[:, :3, 1]
    T_obj_world = invert(T_world_obj)
    a_obj = a @ T_obj_world[:3, :3].T + T_obj_world[:3, 3]
    b_obj = b @ T_obj_world[:3, :3].T + T_obj_world[:3, 3]
    assert _segment_hits_box(a_obj, b_obj, 0.5 * size).all()
    # The grasp point itself lies inside the box, and the object fits the opening.
    assert np.all(np.abs(templates.T_obj_grasp[:, :3, 3]) <= 0.5 * size + 1e-9)
    assert np.all(templates.width < templates.opening)
    assert np.all(templates.opening <= MAX_OPENING + 1e-12)
    # Grasp frames are proper rotations.
    R = templates.T_obj_grasp[:, :3, :3]
    assert np.allclose(R.transpose(0, 2, 1) @ R, np.eye(3), atol=1e-9)
    assert np.allclose(np.linalg.det(R), 1.0)


@pytest.mark.parametrize(("category", "size"), CASES)
def test_expected_contacts_lie_on_the_prior_surface(category: str, size: tuple) -> None:
    """The contacts a template expects sit on the shape prior's surface, inside the opening."""
    templates = make_templates(
        category=category, size=np.asarray(size), symmetry=SYMMETRY[category]
    )
    prior = ShapePrior(category, np.asarray(size))
    for contact in (templates.contact_lo, templates.contact_hi):
        points = (
            templates.T_obj_grasp[:, :3, 3] + contact[:, None] * templates.T_obj_grasp[:, :3, 1]
        )
        # Contacts are probe points just inside the surface (probes are <= 3.3 mm apart).
        assert np.all(np.abs(prior.distance(points)) < 0.004)
    assert np.all(templates.contact_lo < templates.contact_hi + 1e-12)
    assert np.all(np.abs(templates.contact_lo) < 0.5 * templates.opening)


def test_kinds_per_category() -> None:
    names = {
        c: set(make_templates(category=c, size=np.asarray(SIZES[c][1]), symmetry=SYMMETRY[c]).name)
        for c in SIZES
    }
    assert names["mug"] == {"rim", "handle"}
    assert names["cup"] == {"rim", "side"}
    assert names["bowl"] == {"rim"}
    assert names["bottle"] == {"side", "neck", "top"}
    assert names["can"] == {"side", "top"}
    assert {"box_z_across_y", "box_x_across_y"} <= names["box"]


def test_rings_follow_the_continuous_symmetry() -> None:
    """Turning a can by one ring step about its axis maps its templates onto themselves."""
    size = np.asarray(SIZES["can"][1])
    templates = make_templates(category="can", size=size, symmetry=SYMMETRY["can"])
    turned = make_T(rot_z(RING_STEP), np.zeros(3)) @ templates.T_obj_grasp
    diff = np.abs(turned[:, None] - templates.T_obj_grasp[None]).max(axis=(2, 3))
    assert np.all(diff.min(axis=1) < 1e-9)


def test_can_templates_cover_both_ends_but_the_bottle_only_its_top() -> None:
    """The can's flip symmetry copies its top grasps to the bottom; a bottle has no flip."""
    can = make_templates(category="can", size=np.asarray(SIZES["can"][1]), symmetry=SYMMETRY["can"])
    bottle = make_templates(
        category="bottle", size=np.asarray(SIZES["bottle"][1]), symmetry=SYMMETRY["bottle"]
    )
    top = np.array([n == "top" for n in can.name])
    assert set(np.sign(can.T_obj_grasp[top, 2, 2]).astype(int)) == {-1, 1}
    top = np.array([n == "top" for n in bottle.name])
    assert np.all(bottle.T_obj_grasp[top, 2, 2] < -0.99)


def test_box_symmetry_copies_and_width_limit() -> None:
    """Box templates come from every face the group maps onto; too-wide spans are dropped."""
    size = np.array([0.12, 0.085, 0.04])
    templates = make_templates(category="box", size=size, symmetry=SYMMETRY["box"])
    assert "box_z_across_y" not in templates.name
    assert set(templates.name) == {"box_x_across_z", "box_y_across_z"}
    approach = templates.T_obj_grasp[:, :3, 2]
    assert {tuple(np.round(a).astype(int)) for a in approach} == {
        (-1, 0, 0),
        (1, 0, 0),
        (0, -1, 0),
        (0, 1, 0),
    }
    assert (
        len(
            make_templates(
                category="box", size=np.array([0.2, 0.15, 0.1]), symmetry=SYMMETRY["box"]
            )
        )
        == 0
    )


def test_mug_rim_avoids_the_handle() -> None:
    size = np.asarray(SIZES["mug"][1])
    templates = make_templates(category="mug", size=size, symmetry=SYMMETRY["mug"])
    rim = np.array([n == "rim" for n in templates.name])
    axis_x = 0.5 * size[1] - 0.5 * size[0]
    offset = templates.T_obj_grasp[rim, :3, 3] - np.array([axis_x, 0.0, 0.0])
    azimuth = np.abs(np.arctan2(offset[:, 1], offset[:, 0]))
    assert azimuth.min() > np.deg2rad(35)
    handle = ~rim
    assert np.all(templates.T_obj_grasp[handle, 0, 3] > 0.5 * size[0] - 0.01)


def test_shape_priors_fill_their_box() -> None:
    """Each prior stays inside its bbox and reaches every face of it."""
    rng = np.random.default_rng(1)
    for category, sizes in SIZES.items():
        size = np.asarray(sizes[1])
        prior = ShapePrior(category, size)
        grid = rng.uniform(-0.6, 0.6, size=(200_000, 3)) * size
        inside = grid[prior.distance(grid) < 0]
        assert np.all(np.abs(inside) <= 0.5 * size + 1e-3), category
        extent = inside.max(axis=0) - inside.min(axis=0)
        assert np.allclose(extent, size, atol=0.004), (category, extent, size)


def test_polygon_sdf_of_a_square() -> None:
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    points = np.array([[0.5, 0.5], [2.0, 0.5], [0.5, -0.25], [2.0, 2.0]])
    expected = np.array([-0.5, 1.0, 0.25, np.sqrt(2.0)])
    assert np.allclose(polygon_sdf(points, square), expected)
