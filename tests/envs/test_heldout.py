"""Held-out seeds and instances: the published sets and episodes share nothing with tuning."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from envs.categories import instance_seed
from envs.heldout import (
    HELDOUT_FIRST_SEED,
    HELDOUT_INSTANCE_OFFSET,
    episode_instance_offset,
    is_heldout,
    seed_range_name,
)
from envs.placement import SceneConfig, draw_layout
from flowgrasp.eval.eval_pose import DEV_SETS, PUBLISHED_SETS
from flowgrasp.pipeline import scene_instances

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def _test_index(seed: int) -> int:
    assert seed % 2 == 1, "pick scenes draw test-stream (odd) instance seeds"
    return (seed - 1) // 2


def _pool(cfg: dict) -> range:
    offset = cfg.get("instance_offset", 0)
    return range(offset, offset + cfg["num_instances"])


@pytest.mark.parametrize("seed", [0, 7, 999_999])
def test_development_episodes_draw_development_instances(seed):
    assert not is_heldout(seed)
    for kind, n in (("single", 1), ("clutter", 6)):
        for inst in scene_instances(seed, kind=kind, num_objects=n, category=None):
            assert _test_index(inst.seed) < HELDOUT_INSTANCE_OFFSET


@pytest.mark.parametrize("seed", [HELDOUT_FIRST_SEED, HELDOUT_FIRST_SEED + 49])
def test_heldout_episodes_draw_heldout_instances(seed):
    assert is_heldout(seed) and episode_instance_offset(seed) == HELDOUT_INSTANCE_OFFSET
    for inst in scene_instances(seed, kind="clutter", num_objects=6, category=None):
        assert HELDOUT_INSTANCE_OFFSET <= _test_index(inst.seed) < HELDOUT_INSTANCE_OFFSET + 100


def test_seed_range_names():
    assert seed_range_name(range(50)) == "development"
    assert seed_range_name([HELDOUT_FIRST_SEED, HELDOUT_FIRST_SEED + 3]) == "held-out"
    assert seed_range_name([3, HELDOUT_FIRST_SEED]) == "mixed"


def test_scene_config_offset_moves_the_pool():
    cfg = SceneConfig(split="test", num_instances=3, instance_offset=HELDOUT_INSTANCE_OFFSET)
    rng = np.random.default_rng(0)
    layout = draw_layout(cfg, rng, kind="clutter")
    allowed = {instance_seed("test", HELDOUT_INSTANCE_OFFSET + k) for k in range(3)}
    assert {inst.seed for inst, _ in layout} <= allowed
    with pytest.raises(ValueError, match="instance_offset"):
        SceneConfig(instance_offset=-1)


def test_published_pose_sets_share_no_seed_or_instance_with_tuning():
    published = {
        n: yaml.safe_load((CONFIGS / f"test_{n}.yaml").read_text()) for n in PUBLISHED_SETS
    }
    tuning = {n: yaml.safe_load((CONFIGS / f"{n}.yaml").read_text()) for n in DEV_SETS}
    tuning["val"] = yaml.safe_load((CONFIGS / "data_val.yaml").read_text())
    for name, cfg in published.items():
        assert cfg["split"] == "test" and cfg["instance_offset"] >= HELDOUT_INSTANCE_OFFSET
        for other, dev in tuning.items():
            assert dev["split"] == "test"
            assert not set(_pool(cfg)) & set(_pool(dev)), (name, other)
            assert cfg["seed"] != dev["seed"], (name, other)
        assert cfg["out"] not in {dev["out"] for dev in tuning.values()}


def test_make_results_publishes_only_heldout_figures():
    makefile = (CONFIGS.parent / "Makefile").read_text()
    (heldout_seed,) = [
        int(line.split(":=")[1])
        for line in makefile.splitlines()
        if line.startswith("HELDOUT_SEED")
    ]
    assert heldout_seed == HELDOUT_FIRST_SEED
    recipe = makefile.split("\nresults:", 1)[1].split("\n\n", 1)[0]
    grasp = [line for line in recipe.splitlines() if "eval-grasp" in line]
    pose = [line for line in recipe.splitlines() if "eval-pose" in line]
    assert grasp and pose
    assert all("--seed $(HELDOUT_SEED)" in line for line in grasp)
    for line in pose:
        name = line.split("--set ", 1)[1].split()[0].replace("$$set", "clutter")
        assert name in PUBLISHED_SETS, line
