"""The seeded push: it moves the object along the table by what it says, and no further."""

from __future__ import annotations

import numpy as np
import pytest

from envs.categories import instance_seed, make_instance
from envs.disturb import PushConfig, push_object
from envs.scene import TABLE_TOP_Z, TabletopScene
from geometry.rigid import make_T, rot_z


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    with TabletopScene(None, cache_dir=tmp_path_factory.mktemp("objects")) as s:
        yield s


def _can(scene, x=0.5, y=0.0):
    scene.reset(None)
    inst = make_instance("can", instance_seed("train", 3))
    obj = scene.add_object(
        inst, make_T(rot_z(0.3), [x, y, TABLE_TOP_Z + 0.5 * inst.size[2] + 0.001])
    )
    scene.settle()
    return obj


def test_a_push_moves_the_object_along_the_table_within_its_range(scene):
    obj = _can(scene)
    before = scene.T_world_obj(obj.body_id)
    push = push_object(scene, obj.body_id, np.random.default_rng(7))
    after = scene.T_world_obj(obj.body_id)
    assert 0.04 <= np.linalg.norm(push.shift_m) <= 0.08
    assert 15.0 <= abs(push.turn_deg) <= 40.0
    # It slid and stayed upright on the table (the settle moves it by less than a mm).
    assert push.moved_m == pytest.approx(np.linalg.norm(push.shift_m), abs=2e-3)
    assert after[2, 2] > 0.999 and abs(after[2, 3] - before[2, 3]) < 2e-3
    # Seeded: the same draw again gives the same push.
    obj = _can(scene)
    again = push_object(scene, obj.body_id, np.random.default_rng(7))
    np.testing.assert_allclose(again.shift_m, push.shift_m)


def test_a_push_keeps_the_object_inside_the_table(scene):
    # Near the table's far edge, a push outward is shortened to keep the margin.
    obj = _can(scene, x=0.89)
    config = PushConfig(distance_m=(0.2, 0.2), margin_m=0.1)
    for seed in range(4):
        push_object(scene, obj.body_id, np.random.default_rng(seed), config)
        assert scene.T_world_obj(obj.body_id)[0, 3] <= 0.9 + 1e-3
