"""The shipped category head: it names rendered known objects and rejects unknown shapes.

No data split is needed (CI has none): the test renders its own seeded single-object views,
as the validation split's objects are rendered (random viewpoint, depth noise), from
development-range instances (``envs.heldout``: nothing held out is looked at here).
"""

from __future__ import annotations

import json

import pytest
import torch

from envs.categories import CATEGORY_NAMES, instance_seed, make_instance
from envs.object_views import render_object_points
from envs.ood_shapes import make_ood_instance
from flowgrasp.eval import fingerprint
from flowgrasp.pipeline import DEFAULT_CHECKPOINT
from perception.category.head import UNKNOWN, category_head_paths, checkpoint_sha256
from perception.estimator import PoseEstimator

# Families the shipped head rejects most of the time, 78-84% of the development renders of
# `flowgrasp eval-category --stream dev` (it gives every family's rate; tori, 36%, taken
# for bowls and boxes, are the hard ones, and cones, 74%, for bottles).
REJECTED_FAMILIES = ("blob", "toy", "bracket", "pyramid")


@pytest.fixture(scope="module")
def estimator() -> PoseEstimator:
    torch.set_num_threads(1)
    return PoseEstimator.from_checkpoint(DEFAULT_CHECKPOINT)


def test_the_head_ships_beside_the_model_it_was_fitted_on(estimator):
    assert estimator.has_category_head
    assert set(estimator.category_head.categories) == set(CATEGORY_NAMES)
    weights, config = category_head_paths(DEFAULT_CHECKPOINT)
    assert weights.stat().st_size + config.stat().st_size < 1_000_000
    stored = json.loads(config.read_text())
    assert stored["pose_checkpoint_sha256"] == checkpoint_sha256(DEFAULT_CHECKPOINT)
    # The same hash as the evaluations' fingerprints record for the checkpoint.
    assert stored["pose_checkpoint_sha256"] == fingerprint.checkpoint_sha256(DEFAULT_CHECKPOINT)


def test_the_shipped_head_names_known_objects_and_rejects_unknown_ones(estimator, tmp_path):
    known = [make_instance(c, instance_seed("test", i)) for c in CATEGORY_NAMES for i in range(4)]
    strange = [
        make_ood_instance(f, instance_seed("train", i)) for f in REJECTED_FAMILIES for i in range(3)
    ]
    clouds = render_object_points(known + strange, seed=11, cache_dir=tmp_path)
    assert all(c is not None for c in clouds)
    preds = estimator.classify_batch(clouds, generator=torch.Generator().manual_seed(0))
    named = [p.category == inst.category for p, inst in zip(preds, known)]
    assert sum(named) >= 0.9 * len(known), [p.category for p in preds[: len(known)]]
    rejected = [p.category == UNKNOWN and not p.known for p in preds[len(known) :]]
    assert sum(rejected) >= 0.6 * len(strange), [p.category for p in preds[len(known) :]]
