"""The shipped default model: it loads, and it estimates unseen test objects well."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from envs.categories import CATEGORY_NAMES
from flowgrasp.pipeline import DEFAULT_CHECKPOINT, Pipeline, PipelineConfig, pose_error
from perception.estimator import PoseEstimator


@pytest.fixture(scope="module")
def estimator() -> PoseEstimator:
    return PoseEstimator.from_checkpoint(DEFAULT_CHECKPOINT)


def test_shipped_checkpoint_knows_every_category(estimator):
    assert set(estimator.categories) == set(CATEGORY_NAMES)
    assert estimator.meta.method == "rfm"


@pytest.mark.parametrize("category", ["bowl", "bottle", "can", "box"])
def test_shipped_model_estimates_an_unseen_object(estimator, category):
    pipeline = Pipeline(PipelineConfig(estimator="oracle"))  # used here for scene + camera only
    scene = pipeline.new_scene(100 + CATEGORY_NAMES.index(category), category=category)
    rng = np.random.default_rng(0)
    view = pipeline.perceive(scene, pipeline.camera_pose(0, 0), rng).observation.objects[0]
    est = estimator.estimate(
        view.points_cam, category, num_candidates=50, generator=torch.Generator().manual_seed(0)
    )
    rot_deg, trans_cm = pose_error(est, view.T_cam_obj)
    assert rot_deg < 10.0 and trans_cm < 2.0, (rot_deg, trans_cm)
    assert est.samples_T_cam_obj.shape == (50, 4, 4)
    assert np.all(np.isfinite(est.log_likelihoods))
    size_err = np.abs(est.size - view.size) / view.size
    assert size_err.max() < 0.25, (est.size, view.size)
    scene.close()
