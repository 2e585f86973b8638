"""Procedural categories: canonical frames, declared symmetries, graspable sizes, splits."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from envs.categories import (
    CATEGORIES,
    CATEGORY_NAMES,
    get_category,
    instance_seed,
    make_instance,
    split_of_seed,
)
from envs.transforms import rot_x, rot_z

SEEDS = [instance_seed("train", 3), instance_seed("test", 7), instance_seed("train", 41)]


def _surface_distance(mesh: trimesh.Trimesh, R: np.ndarray, num: int = 1500) -> float:
    """Largest distance from the rotated mesh's surface samples to the original surface."""
    points, _ = trimesh.sample.sample_surface(mesh, num, seed=0)
    _, distance, _ = trimesh.proximity.closest_point(mesh, points @ R.T)
    return float(distance.max())


def _declared_rotations(category: str, rng: np.random.Generator) -> np.ndarray:
    symmetry = CATEGORIES[category].symmetry
    if symmetry.kind == "axis":
        return symmetry.sample(6, rng)
    return symmetry.rotation_matrices()


UNDECLARED = {
    "mug": rot_z(np.pi / 2),
    "bowl": rot_x(np.pi),
    "bottle": rot_x(np.pi),
    "can": rot_x(np.pi / 2),
    "box": rot_z(np.pi / 2),
}


def test_category_order_and_specs():
    assert CATEGORY_NAMES[:5] == ("mug", "bowl", "bottle", "can", "box")
    assert set(CATEGORY_NAMES) == set(CATEGORIES)
    assert [name for name in CATEGORY_NAMES if CATEGORIES[name].can_lie] == ["bottle", "can", "box"]
    assert CATEGORIES["can"].symmetry.flip and not CATEGORIES["bottle"].symmetry.flip
    assert not CATEGORIES["bowl"].symmetry.flip
    assert CATEGORIES["mug"].symmetry.kind == "none"
    assert len(CATEGORIES["box"].symmetry.rotation_matrices()) == 4


@pytest.mark.parametrize("category", CATEGORY_NAMES)
def test_mesh_is_invariant_under_its_declared_symmetry(category):
    rng = np.random.default_rng(0)
    for seed in SEEDS[:2]:
        mesh = make_instance(category, seed).visual
        for R in _declared_rotations(category, rng):
            # Revolved meshes are 24-gons: a rotation off the chord grid moves the surface
            # by at most r (1 - cos(pi / 24)), under 0.7 mm here.
            assert _surface_distance(mesh, R) < 1e-3, (category, seed, R)


@pytest.mark.parametrize("category", CATEGORY_NAMES)
def test_mesh_is_not_invariant_under_an_undeclared_rotation(category):
    for seed in SEEDS[:2]:
        mesh = make_instance(category, seed).visual
        assert _surface_distance(mesh, UNDECLARED[category]) > 5e-3, (category, seed)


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
        assert inst.params["grasp_width"] < 0.07
        assert spec.mass[0] <= inst.mass <= spec.mass[1] and 0.05 <= inst.mass <= 0.6
        assert spec.friction[0] <= inst.friction <= spec.friction[1]
        if category in ("bottle", "can"):
            assert max(inst.size[:2]) <= 0.07


def test_box_axes_are_sorted_with_a_gap():
    for index in range(100):
        x, y, z = make_instance("box", instance_seed("train", index)).size
        assert x - y >= 0.012 - 1e-9 and y - z >= 0.012 - 1e-9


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
