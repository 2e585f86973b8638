"""The tabletop: canonical ground truth, settling, determinism, layouts, bad placements."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from envs.categories import CATEGORY_NAMES, instance_seed, make_instance
from envs.placement import bbox_corners
from envs.scene import TABLE_TOP_Z, SceneConfig, TabletopScene
from geometry.rigid import apply, make_T, rot_x, rot_z


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    with TabletopScene(None, cache_dir=tmp_path_factory.mktemp("objects")) as s:
        yield s


def _lowest_point(scene, obj) -> float:
    return float(apply(scene.T_world_obj(obj.body_id), bbox_corners(obj.size))[:, 2].min())


@pytest.mark.parametrize("category", CATEGORY_NAMES)
def test_T_world_obj_is_the_bbox_centre_frame(scene, category):
    # The centre of mass of a mug or a bottle is centimetres from its bbox centre; if the
    # reported pose were the COM frame, the bbox would float or sink by that much.
    scene.reset(None)
    inst = make_instance(category, instance_seed("train", 2))
    T_start = make_T(rot_z(0.4), [0.5, -0.05, TABLE_TOP_Z + 0.5 * inst.size[2] + 0.002])
    obj = scene.add_object(inst, T_start)
    np.testing.assert_allclose(scene.T_world_obj(obj.body_id), T_start, atol=1e-9)
    scene.settle()
    # Resting on the table: the bbox bottom sits within the 1 mm collision margin of it.
    assert 0.0 <= _lowest_point(scene, obj) - TABLE_TOP_Z < 2e-3
    T_rest = scene.T_world_obj(obj.body_id)
    assert np.linalg.norm(T_rest[:2, 3] - T_start[:2, 3]) < 1e-3
    assert T_rest[2, 2] > 0.9999  # upright stays upright


def test_set_pose_moves_the_canonical_frame_at_rest(scene):
    # A mug's centre of mass is off its bbox centre: setting the base there instead would
    # leave the reported pose centimetres (and its handle's turn) away from the asked one.
    scene.reset(None)
    inst = make_instance("mug", instance_seed("train", 4))
    obj = scene.add_object(inst, make_T(rot_z(0.2), [0.5, 0.0, TABLE_TOP_Z + inst.size[2]]))
    p.resetBaseVelocity(obj.body_id, [0.1, 0.0, 0.0], [0.0, 0.0, 1.0], physicsClientId=scene.client)
    T_goal = make_T(rot_z(1.3), [0.45, 0.08, TABLE_TOP_Z + 0.5 * inst.size[2] + 0.001])
    scene.set_pose(obj.body_id, T_goal)
    np.testing.assert_allclose(scene.T_world_obj(obj.body_id), T_goal, atol=1e-9)
    linear, angular = p.getBaseVelocity(obj.body_id, physicsClientId=scene.client)
    assert np.allclose(linear, 0.0) and np.allclose(angular, 0.0)


@pytest.mark.parametrize("category", CATEGORY_NAMES)
def test_settled_objects_stay_put(scene, category):
    objects = scene.reset(11, instances=[make_instance(category, instance_seed("train", 9))])
    lying = category in ("bottle", "can", "box")
    if lying:  # also check a lying pose, where rolling would show
        scene.reset(None)
        inst = make_instance(category, instance_seed("train", 9))
        R = rot_z(0.7) @ rot_x(np.pi / 2) @ rot_z(np.pi / 24)
        height = apply(make_T(R, np.zeros(3)), bbox_corners(inst.size))[:, 2].max()
        objects = [scene.add_object(inst, make_T(R, [0.45, 0.1, height + 0.002]))]
        scene.settle()
    before = {o.body_id: scene.T_world_obj(o.body_id) for o in objects}
    scene.step(480)
    for body, T_before in before.items():
        T_after = scene.T_world_obj(body)
        assert np.linalg.norm(T_after[:3, 3] - T_before[:3, 3]) < 1e-3
        assert np.allclose(T_after[:3, :3], T_before[:3, :3], atol=2e-3)


def test_clutter_layout_is_on_the_table_without_overlap(scene):
    scene.config = SceneConfig(clutter_fraction=1.0, lying_fraction=0.5)
    try:
        for seed in range(4):
            objects = scene.reset(seed)
            assert 2 <= len(objects) <= 6
            centres = np.array([scene.T_world_obj(o.body_id)[:3, 3] for o in objects])
            assert np.all((centres[:, 0] > 0.3) & (centres[:, 0] < 0.7))
            assert np.all(np.abs(centres[:, 1]) < 0.25)
            for o in objects:
                # The mesh, not its bbox: a lying bottle may roll a few degrees on its
                # facets, which lowers a bbox corner below the table without sinking.
                vertices = np.asarray(o.instance.visual.vertices)
                lowest = apply(scene.T_world_obj(o.body_id), vertices)[:, 2].min()
                assert abs(lowest - TABLE_TOP_Z) < 3e-3
                # Nothing interpenetrates after settling (contacts, if any, are shallow).
                for other in objects:
                    if other.body_id > o.body_id:
                        points = p.getClosestPoints(
                            o.body_id, other.body_id, 0.0, physicsClientId=scene.client
                        )
                        assert all(c[8] > -2e-3 for c in points)
    finally:
        scene.config = SceneConfig()


def test_same_seed_same_scene(scene, cache_dir):
    cfg = SceneConfig(clutter_fraction=1.0)
    scene.config = cfg
    try:
        scene.reset(3)
        scene.reset(21)
        reused = [(o.instance.key, scene.T_world_obj(o.body_id)) for o in scene.objects]
    finally:
        scene.config = SceneConfig()
    with TabletopScene(21, config=cfg, cache_dir=cache_dir) as fresh:
        first = [(o.instance.key, fresh.T_world_obj(o.body_id)) for o in fresh.objects]
    assert [k for k, _ in first] == [k for k, _ in reused]
    for (_, a), (_, b) in zip(first, reused):
        np.testing.assert_array_equal(a, b)


def test_split_controls_the_instances(cache_dir):
    with TabletopScene(
        None,
        config=SceneConfig(split="test", clutter_fraction=1.0),
        with_robot=False,
        cache_dir=cache_dir,
    ) as s:
        for seed in range(3):
            assert all(o.instance.seed % 2 == 1 for o in s.reset(seed))


def test_bad_placements_and_configs_raise(scene):
    scene.reset(None)
    inst = make_instance("can", 0)
    with pytest.raises(ValueError, match="off the table"):
        scene.add_object(inst, make_T(np.eye(3), [1.5, 0.0, 0.1]))
    with pytest.raises(ValueError, match="off the table"):
        scene.add_object(inst, make_T(np.eye(3), [0.5, -0.9, 0.1]))
    with pytest.raises(ValueError, match="inside the table"):
        scene.add_object(inst, make_T(np.eye(3), [0.5, 0.0, 0.0]))
    with pytest.raises(ValueError, match="unknown category 'chair'"):
        SceneConfig(categories=("mug", "chair"))
    with pytest.raises(ValueError, match="unknown scene kind"):
        scene.reset(0, kind="heap")
    with pytest.raises(KeyError, match="no object with body id"):
        scene.T_world_obj(12345)
