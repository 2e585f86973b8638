"""Leaving the table is an outcome the scene reports, not only an error it raises."""

from __future__ import annotations

import pybullet as p
import pytest

from envs.categories import instance_seed, make_instance
from envs.scene import TABLE_TOP_Z, OffTableError, TabletopScene


@pytest.fixture
def scene(cache_dir):
    with TabletopScene(None, cache_dir=cache_dir) as s:
        s.reset(3, instances=[make_instance(c, instance_seed("test", 1)) for c in ("can", "box")])
        yield s


def _push_off(scene: TabletopScene, body: int) -> None:
    # Past the table's far edge and below its top, as if knocked off and falling.
    p.resetBasePositionAndOrientation(
        body, [1.3, 0.0, TABLE_TOP_Z - 0.2], [0, 0, 0, 1], physicsClientId=scene.client
    )


def test_off_table_names_exactly_the_objects_that_left(scene):
    can, box = (o.body_id for o in scene.objects)
    assert scene.off_table() == []
    _push_off(scene, box)
    assert scene.off_table() == [box]
    assert can not in scene.off_table()


def test_settle_raises_a_runtime_error_naming_the_body_unless_told_not_to(scene):
    box = scene.objects[1].body_id
    _push_off(scene, box)
    with pytest.raises(OffTableError, match="box") as raised:
        scene.settle(max_steps=10)
    assert isinstance(raised.value, RuntimeError)  # datagen's `except RuntimeError` holds
    assert raised.value.body_ids == [box]
    assert scene.settle(max_steps=10, check=False) == 10  # still falling: never still
    assert scene.off_table() == [box]
