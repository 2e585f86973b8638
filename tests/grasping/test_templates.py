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
    assert set(templates.name) == {"box_x_across_z", "box_y_across_z", "box_edge", "box_corner"}
    faces = np.array([n not in ("box_edge", "box_corner") for n in templates.name])
    approach = templates.T_obj_grasp[faces, :3, 2]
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


def test_box_edge_pinches_close_across_the_thinnest_axis_between_the_faces() -> None:
    """A flat box's edge pinches close along its thin z, approach level in its xy plane at
    every 15 deg between the face normals where the palm stays clear, the grasp point
    1.5 cm inside the rim where the approach line crosses it."""
    size = np.array([0.20, 0.12, 0.03])
    templates = make_templates(category="box", size=size, symmetry=SYMMETRY["box"])
    edge = np.array([n == "box_edge" for n in templates.name])
    T = templates.T_obj_grasp[edge]
    closing, approach, origin = T[:, :3, 1], T[:, :3, 2], T[:, :3, 3]
    np.testing.assert_allclose(np.abs(closing[:, 2]), 1.0, atol=1e-9)
    np.testing.assert_allclose(approach[:, 2], 0.0, atol=1e-9)
    azimuth = set(np.round(np.rad2deg(np.arctan2(-approach[:, 1], -approach[:, 0])) % 360))
    # At 45 deg from the faces the palm's corner would meet the long side: not closed.
    assert azimuth == {a for a in range(15, 360, 15) if a % 90 and a % 90 != 45}
    np.testing.assert_allclose(templates.width[edge], size[2])
    # Each point lies 1.5 cm (along the approach) inside the footprint's rim.
    rim = origin - 0.015 * approach
    on_x = np.isclose(np.abs(rim[:, 0]), 0.5 * size[0])
    on_y = np.isclose(np.abs(rim[:, 1]), 0.5 * size[1])
    assert np.all(on_x | on_y)
    assert np.all(np.abs(rim[:, :2]) <= 0.5 * size[:2] + 1e-9)
    # Corner pinches: 2 cm inside a corner along a level approach within 45 deg of its
    # bisector, closing along z.
    corner = np.array([n == "box_corner" for n in templates.name])
    T = templates.T_obj_grasp[corner]
    assert len(T) > 0
    np.testing.assert_allclose(np.abs(T[:, 2, 1]), 1.0, atol=1e-9)
    tip = T[:, :3, 3] - 0.02 * T[:, :3, 2]
    np.testing.assert_allclose(np.abs(tip[:, :2]), np.broadcast_to(0.5 * size[:2], (len(T), 2)))
    bisector = -np.sign(tip[:, :2]) / np.sqrt(2.0)
    assert np.all(np.sum(T[:, :2, 2] * bisector, axis=1) >= np.cos(np.deg2rad(45.0)) - 1e-9)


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
