"""Procedural categories: canonical frames, declared symmetries, graspable sizes, splits."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from envs.categories import (
    CATEGORIES,
    CATEGORY_NAMES,
    GRIPPABLE_WIDTH,
    get_category,
    instance_seed,
    make_instance,
    split_of_seed,
)
from envs.generators import BOX_MIN_GAP
from geometry.rigid import rot_x, rot_y, rot_z
from perception.symmetry import Symmetry

SEEDS = [instance_seed("train", 3), instance_seed("test", 7), instance_seed("train", 41)]


def _surface_distance(mesh: trimesh.Trimesh, R: np.ndarray, num: int = 1500) -> float:
    """Largest distance from the rotated mesh's surface samples to the original surface."""
    points, _ = trimesh.sample.sample_surface(mesh, num, seed=0)
    _, distance, _ = trimesh.proximity.closest_point(mesh, points @ R.T)
    return float(distance.max())


def _declared_rotations(symmetry: Symmetry, rng: np.random.Generator) -> np.ndarray:
    if symmetry.kind == "axis":
        return symmetry.sample(6, rng)
    return symmetry.rotation_matrices()


UNDECLARED_AXIS = {"bowl": rot_x(np.pi), "bottle": rot_x(np.pi), "can": rot_x(np.pi / 2)}
"""A rotation outside each continuous category group (the cup's is the bowl's)."""
UNDECLARED_AXIS["cup"] = UNDECLARED_AXIS["bowl"]


def _undeclared(category: str, symmetry: Symmetry) -> np.ndarray:
    """A rotation outside the object's own group."""
    if symmetry.kind == "axis":
        return UNDECLARED_AXIS[category]
    group = symmetry.rotation_matrices()
    for R in (rot_z(np.pi / 2), rot_x(np.pi / 2), rot_y(np.pi), rot_z(np.pi / 4)):
        if np.abs(group - R).max(axis=(1, 2)).min() > 1e-6:
            return R
    raise AssertionError(f"no test rotation lies outside {symmetry}")


def _box_seeds_by_style(count: int = 400) -> dict[str, int]:
    """The first train seed of each box style."""
    out: dict[str, int] = {}
    for index in range(count):
        seed = instance_seed("train", index)
        out.setdefault(make_instance("box", seed).params["style"], seed)
    return out


BOX_STYLES = ("plain", "flat", "square", "tile", "cube", "gable")


def test_category_order_and_specs():
    assert CATEGORY_NAMES == ("mug", "bowl", "bottle", "can", "box", "cup")
    assert set(CATEGORY_NAMES) == set(CATEGORIES)
    assert [name for name in CATEGORY_NAMES if CATEGORIES[name].can_lie] == ["bottle", "can", "box"]
    assert CATEGORIES["can"].symmetry.flip and not CATEGORIES["bottle"].symmetry.flip
    assert not CATEGORIES["bowl"].symmetry.flip and not CATEGORIES["cup"].symmetry.flip
    assert CATEGORIES["mug"].symmetry.kind == "none"
    assert len(CATEGORIES["box"].symmetry.rotation_matrices()) == 4


@pytest.mark.parametrize("category", CATEGORY_NAMES)
def test_mesh_is_invariant_under_its_declared_symmetry(category):
    rng = np.random.default_rng(0)
    seeds = SEEDS[:2] + (list(_box_seeds_by_style().values()) if category == "box" else [])
    for seed in seeds:
        inst = make_instance(category, seed)
        for R in _declared_rotations(inst.symmetry, rng):
            # Revolved meshes are 24-gons: a rotation off the chord grid moves the surface
            # by at most r (1 - cos(pi / 24)), about 1 mm for the widest bowls.
            tolerance = 1e-3 if category != "bowl" else 2e-3
            assert _surface_distance(inst.visual, R) < tolerance, (category, seed, R)


@pytest.mark.parametrize("category", CATEGORY_NAMES)
def test_mesh_is_not_invariant_under_an_undeclared_rotation(category):
    seeds = SEEDS[:2] + (list(_box_seeds_by_style().values()) if category == "box" else [])
    for seed in seeds:
        inst = make_instance(category, seed)
        R = _undeclared(category, inst.symmetry)
        assert _surface_distance(inst.visual, R) > 5e-3, (category, seed)


def test_box_styles_declare_their_own_groups():
    seeds = _box_seeds_by_style()
    assert set(seeds) == set(BOX_STYLES)
    expected = {
        "plain": Symmetry.box(),
        "flat": Symmetry.box(),
        "square": Symmetry.dihedral("x", 4),
        "tile": Symmetry.dihedral("z", 4),
        "cube": Symmetry.octahedral(),
        "gable": Symmetry.cyclic("x", 2),
    }
    for style, seed in seeds.items():
        inst = make_instance("box", seed)
        assert inst.symmetry == expected[style], style
        assert inst.symmetry in (CATEGORIES["box"].symmetry, *CATEGORIES["box"].object_symmetries)
    # A flat box is wider than the gripper opens across both of its long sides.
    assert make_instance("box", seeds["flat"]).size[1] > GRIPPABLE_WIDTH


@pytest.mark.parametrize("category", CATEGORY_NAMES)
def test_canonical_frame_sizes_and_grasp_widths(category):
    spec = get_category(category)
    for index in range(25):
        inst = make_instance(category, instance_seed("train", index))
        lo, hi = inst.visual.bounds
        np.testing.assert_allclose(0.5 * (lo + hi), 0.0, atol=1e-9)
        assert np.all(inst.size >= np.array(spec.size_min) - 1e-9), inst.size
        assert np.all(inst.size <= np.array(spec.size_max) + 1e-9), inst.size
        assert spec.grasp_width[0] <= inst.params["grasp_width"] <= spec.grasp_width[1]
        assert inst.params["grasp_width"] <= GRIPPABLE_WIDTH
        assert spec.mass[0] <= inst.mass <= spec.mass[1] and 0.02 <= inst.mass <= 0.6
        assert spec.friction[0] <= inst.friction <= spec.friction[1]


def test_box_axes_are_sorted_and_either_distinct_or_tied_with_the_larger_group():
    for index in range(200):
        inst = make_instance("box", instance_seed("train", index))
        x, y, z = inst.size
        assert x >= y >= z
        group = inst.symmetry.rotation_matrices()
        for a, b, turn in ((x, y, rot_z(np.pi / 2)), (y, z, rot_x(np.pi / 2))):
            declared = np.abs(group - turn).max(axis=(1, 2)).min() < 1e-9
            if declared:
                assert np.isclose(a, b, atol=1e-12), (index, inst.size)
            elif inst.params["style"] != "gable":  # its roof, not its extents, breaks a tie
                assert a - b >= BOX_MIN_GAP - 1e-9, (index, inst.size)


def _mug_axis_x(inst) -> float:
    """x of a mug's body axis in its canonical frame: the rim touches the bbox's -x face."""
    return -0.5 * inst.size[0] + inst.params["radius"] * (1 + inst.params["flare"])


def test_mug_handle_points_along_plus_x():
    for seed in SEEDS:
        inst = make_instance("mug", seed)
        rim = inst.params["radius"] * (1 + inst.params["flare"])
        beyond_rim = inst.visual.vertices[:, 0].max() - _mug_axis_x(inst) - rim
        assert beyond_rim > inst.params["handle_reach"] - 0.5 * inst.params["wall"] - 1e-6
        assert np.isclose(inst.size[1], 2 * rim)


@pytest.mark.parametrize("category", CATEGORY_NAMES)
def test_collision_pieces_are_an_exact_decomposition(category):
    inst = make_instance(category, SEEDS[2])
    hulls = [trimesh.convex.convex_hull(v) for v in inst.collision_pieces]
    assert np.isclose(sum(h.volume for h in hulls), inst.visual.volume, rtol=1e-6)
    for hull in hulls:
        _, distance, _ = trimesh.proximity.closest_point(inst.visual, hull.vertices)
        assert distance.max() < 1e-6  # every piece corner lies on the real surface


@pytest.mark.parametrize("category", ["mug", "bowl"])
def test_hollow_categories_are_hollow(category):
    inst = make_instance(category, SEEDS[0])
    size = inst.size
    axis_x = 0.0 if category == "bowl" else _mug_axis_x(inst)
    cavity = np.array([[axis_x, 0.0, 0.3 * size[2]]])
    hulls = [trimesh.convex.convex_hull(v) for v in inst.collision_pieces]
    assert not any(h.contains(cavity)[0] for h in hulls)
    assert not inst.visual.contains(cavity)[0]


def test_instances_are_deterministic_and_splits_disjoint():
    a = make_instance("mug", instance_seed("test", 5))
    b = make_instance("mug", instance_seed("test", 5))
    assert np.array_equal(a.visual.vertices, b.visual.vertices) and a.mass == b.mass
    c = make_instance("mug", instance_seed("train", 5))
    assert not np.allclose(a.size, c.size)
    train = {instance_seed("train", i) for i in range(1000)}
    test = {instance_seed("test", i) for i in range(1000)}
    assert not train & test
    assert {split_of_seed(s) for s in train} == {"train"} and {split_of_seed(s) for s in test} == {
        "test"
    }
    assert a.key != c.key and "test" in a.key


def test_mass_properties_are_physical():
    inst = make_instance("mug", SEEDS[0])
    com, R, inertia = inst.mass_properties
    assert np.allclose(R.T @ R, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
    assert np.all(inertia > 0)
    # The handle pulls the centre of mass towards +x of the body axis, the floor pulls it down.
    assert com[0] > _mug_axis_x(inst) and com[2] < 0


def test_bad_category_and_seed_raise():
    with pytest.raises(ValueError, match="unknown category 'teapot'.*mug"):
        make_instance("teapot", 0)
    with pytest.raises(ValueError, match="seed must be >= 0"):
        make_instance("mug", -3)
    with pytest.raises(ValueError, match="unknown split"):
        instance_seed("val", 0)


def test_box_instance_is_a_canonical_box_and_refuses_unsorted_extents():
    from envs.categories import box_instance

    inst = box_instance([0.15, 0.10, 0.03])
    np.testing.assert_allclose(inst.size, [0.15, 0.10, 0.03])
    assert inst.category == "box" and inst.seed == -1 and inst.symmetry == Symmetry.box()
    with pytest.raises(ValueError, match="x >= y >= z"):
        box_instance([0.03, 0.10, 0.15])
