"""Out-of-category shapes: seeded, solid, tabletop-sized, and placeable like any object."""

from __future__ import annotations

import numpy as np
import pytest

from envs import ood_fit, ood_shapes
from envs.camera import look_at
from envs.categories import (
    CATEGORIES,
    CATEGORY_NAMES,
    UNKNOWN_PREFIX,
    instance_seed,
    is_known_category,
    make_instance,
)
from envs.heldout import HELDOUT_FIRST_SEED
from envs.object_views import render_object_points
from envs.observation import observe
from envs.ood_fit import (
    FIT_FAMILIES,
    FIT_PREFIX,
    fit_category,
    make_fit_instance,
    read_outlier_views,
    render_outlier_views,
)
from envs.ood_shapes import (
    MAX_EXTENT_RANGE,
    MIN_EXTENT,
    OOD_FAMILIES,
    make_ood_instance,
    ood_category,
)
from envs.scene import TABLE_TOP_Z, SceneConfig, TabletopScene
from geometry.rigid import apply
from perception.symmetry import Symmetry


def test_families_stay_out_of_the_known_categories():
    assert CATEGORY_NAMES == ("mug", "bowl", "bottle", "can", "box", "cup")
    assert set(CATEGORIES) == set(CATEGORY_NAMES)
    assert len(OOD_FAMILIES) >= 5 and {"torus", "blob", "toy"} <= set(OOD_FAMILIES)
    for family in OOD_FAMILIES:
        inst = make_ood_instance(family, instance_seed("test", 0))
        assert inst.category == ood_category(family) == UNKNOWN_PREFIX + family
        assert not is_known_category(inst.category)
        assert inst.symmetry == Symmetry.none()
        assert ":" not in inst.key  # cache directory names stay portable
    with pytest.raises(ValueError, match="unknown OOD family 'mug'"):
        make_ood_instance("mug", 1)
    with pytest.raises(ValueError, match="seed must be >= 0"):
        make_ood_instance("torus", -1)


@pytest.mark.parametrize("family", OOD_FAMILIES)
def test_same_seed_same_object_other_seed_other_object(family):
    a, b = make_ood_instance(family, 7), make_ood_instance(family, 7)
    c = make_ood_instance(family, 9)
    assert a.key == b.key and np.array_equal(a.visual.vertices, b.visual.vertices)
    assert (a.mass, a.friction, a.rgba) == (b.mass, b.friction, b.rgba)
    assert a.key != c.key and not np.allclose(a.size, c.size)


@pytest.mark.parametrize("family", OOD_FAMILIES)
def test_solid_tabletop_sized_and_centred(family):
    for index in range(20):
        inst = make_ood_instance(family, instance_seed("train", index))
        lo, hi = inst.visual.bounds
        np.testing.assert_allclose(0.5 * (lo + hi), 0.0, atol=1e-9)  # canonical: bbox centre
        assert MAX_EXTENT_RANGE[0] <= inst.size.max() <= MAX_EXTENT_RANGE[1], inst.size
        assert inst.size.min() >= MIN_EXTENT, inst.size
        assert inst.visual.is_watertight and inst.visual.volume > 0
        # The collision pieces cover the object: their hull spans its bbox.
        pieces = np.concatenate(inst.collision_pieces)
        np.testing.assert_allclose(pieces.min(0), lo, atol=1e-6)
        np.testing.assert_allclose(pieces.max(0), hi, atol=1e-6)
        com, _, inertia = inst.mass_properties
        assert np.all(np.abs(com) <= 0.5 * inst.size + 1e-9) and np.all(inertia > 0)


def test_known_instances_are_unchanged_by_the_shared_builder():
    inst = make_instance("mug", instance_seed("train", 3))
    assert inst.key.startswith("mug_train_00000006_")
    assert inst.symmetry == CATEGORIES["mug"].symmetry


def test_every_family_settles_on_the_table_and_is_seen(cache_dir):
    with TabletopScene(config=SceneConfig(), with_robot=False, cache_dir=cache_dir) as scene:
        for k, family in enumerate(OOD_FAMILIES):
            inst = make_ood_instance(family, instance_seed("test", k))
            (obj,) = scene.reset(100 + k, instances=[inst])
            assert scene.off_table() == []
            T_world_obj = scene.T_world_obj(obj.body_id)
            lowest = apply(T_world_obj, np.asarray(inst.visual.vertices))[:, 2].min()
            assert abs(lowest - TABLE_TOP_Z) < 0.004, (family, lowest)  # resting, not sunk
            target = T_world_obj[:3, 3]
            view = observe(scene, look_at(target + [0.35, 0.1, 0.35], target)).objects
            assert [v.category for v in view] == [inst.category]
            assert view[0].num_visible > 200


def test_mixed_scene_and_single_views(cache_dir):
    known = make_instance("can", instance_seed("test", 2))
    ood = make_ood_instance("toy", instance_seed("test", 2))
    with TabletopScene(config=SceneConfig(), with_robot=False, cache_dir=cache_dir) as scene:
        objects = scene.reset(5, instances=[known, ood])
        assert sorted(o.category for o in objects) == ["can", "unknown:toy"]
    clouds = render_object_points([ood, known], seed=3, cache_dir=cache_dir)
    again = render_object_points([ood, known], seed=3, cache_dir=cache_dir)
    for cloud, same in zip(clouds, again):
        assert cloud.shape == (1024, 3) and np.array_equal(cloud, same)
        assert 0.3 < np.median(cloud[:, 2]) < 1.5  # metres in front of the camera


def test_fit_only_families_are_not_the_reported_ones():
    """Outlier exposure trains on other shapes than the rejection rates are reported on:
    other names, other category names, other generator functions."""
    assert FIT_FAMILIES and not set(FIT_FAMILIES) & set(OOD_FAMILIES)
    reported = {ood_category(f) for f in OOD_FAMILIES}
    assert not {fit_category(f) for f in FIT_FAMILIES} & reported
    assert all(fit_category(f).startswith(FIT_PREFIX) for f in FIT_FAMILIES)
    fit_functions = set(ood_fit._GENERATORS.values())
    reported_functions = set(ood_shapes._GENERATORS.values())
    assert not fit_functions & reported_functions
    assert not {f.__module__ for f in fit_functions} & {f.__module__ for f in reported_functions}
    for family in FIT_FAMILIES:
        with pytest.raises(ValueError, match="unknown OOD family"):
            make_ood_instance(family, 1)
    for family in OOD_FAMILIES:
        with pytest.raises(ValueError, match="unknown fit family"):
            make_fit_instance(family, 1)


@pytest.mark.parametrize("family", FIT_FAMILIES)
def test_fit_families_are_seeded_solid_and_tabletop_sized(family):
    a, b = make_fit_instance(family, 4), make_fit_instance(family, 4)
    assert a.key == b.key and np.array_equal(a.visual.vertices, b.visual.vertices)
    assert a.key != make_fit_instance(family, 6).key and ":" not in a.key
    assert not is_known_category(a.category)
    for index in range(20):
        inst = make_fit_instance(family, instance_seed("train", index))
        lo, hi = inst.visual.bounds
        np.testing.assert_allclose(0.5 * (lo + hi), 0.0, atol=1e-9)
        assert MAX_EXTENT_RANGE[0] <= inst.size.max() <= MAX_EXTENT_RANGE[1], inst.size
        assert inst.size.min() >= MIN_EXTENT, inst.size
        assert inst.visual.is_watertight and inst.visual.volume > 0
        pieces = np.concatenate(inst.collision_pieces)
        np.testing.assert_allclose(pieces.min(0), lo, atol=1e-6)
        np.testing.assert_allclose(pieces.max(0), hi, atol=1e-6)


def test_outlier_views_are_cached_and_development_only(tmp_path, cache_dir):
    path = tmp_path / "outliers.npz"
    views = render_outlier_views(path, families=FIT_FAMILIES[:2], per_family=2, cache_dir=cache_dir)
    assert views.points_cam.shape[1:] == (1024, 3) and len(views.points_cam) >= 3
    assert set(views.family.tolist()) <= {0, 1} and np.all(views.instance_seed % 2 == 0)
    stamp = path.stat().st_mtime_ns
    again = render_outlier_views(path, families=FIT_FAMILIES[:2], per_family=2, cache_dir=cache_dir)
    assert path.stat().st_mtime_ns == stamp and np.array_equal(again.points_cam, views.points_cam)
    assert read_outlier_views(path).settings == views.settings
    with pytest.raises(ValueError, match="development"):
        render_outlier_views(path, scene_seed=HELDOUT_FIRST_SEED - 2, cache_dir=cache_dir)
