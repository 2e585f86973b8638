"""Touching pairs: two objects of one colour in contact, placed and settled."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from envs.categories import instance_seed, make_instance
from envs.scene import SceneConfig, TabletopScene
from envs.touching import MAX_GAP, touching_pairs


@pytest.fixture(scope="module")
def scene(cache_dir):
    with TabletopScene(
        None, config=SceneConfig(split="test", max_objects=4), cache_dir=cache_dir
    ) as s:
        yield s


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_each_pair_is_one_colour_and_touches(scene, seed):
    rng = np.random.default_rng(seed)
    names = ["can", "cup", "box", "mug"]
    instances = [make_instance(n, instance_seed("test", int(rng.integers(100)))) for n in names]
    pairs = touching_pairs(scene, instances, np.random.default_rng([seed, 29]))
    assert len(scene.objects) == 4 and 1 <= len(pairs) <= 2
    for a, b in pairs:
        assert scene.object(a).instance.rgba == scene.object(b).instance.rgba
        close = p.getClosestPoints(a, b, 0.05, physicsClientId=scene.client)
        assert min(q[8] for q in close) <= MAX_GAP + 1e-3
    # The two pairs stand apart: a pair's objects touch each other, not the other pair's.
    ids = [o.body_id for o in scene.objects]
    first, second = set(ids[:2]), set(ids[2:])
    for a in first:
        for b in second:
            assert not p.getClosestPoints(a, b, 0.005, physicsClientId=scene.client)


def test_four_objects_are_needed(scene):
    with pytest.raises(ValueError, match="need 4 objects"):
        touching_pairs(scene, [make_instance("can", 1)], np.random.default_rng(0))
