"""The shipped default model: it loads, and it estimates unseen test objects well."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from envs.categories import CATEGORY_NAMES
from flowgrasp.eval.truth import pose_error, true_T_cam_obj
from flowgrasp.pipeline import DEFAULT_CHECKPOINT, Pipeline, PipelineConfig
from perception.estimator import PoseEstimator


@pytest.fixture(scope="module")
def estimator() -> PoseEstimator:
    return PoseEstimator.from_checkpoint(DEFAULT_CHECKPOINT)


def test_shipped_checkpoint_knows_every_category(estimator):
    assert set(estimator.categories) == set(CATEGORY_NAMES)
    assert estimator.meta.method == "rfm"


@pytest.mark.parametrize("category", ["bowl", "bottle", "can", "box"])
def test_shipped_model_estimates_an_unseen_object(estimator, category):
    # The oracle pipeline is used here for the scene, the camera and the true mask only.
    pipeline = Pipeline(PipelineConfig(perception="oracle", estimator="oracle"))
    scene = pipeline.new_scene(100 + CATEGORY_NAMES.index(category), category=category)
    rng = np.random.default_rng(0)
    T_world_cam = pipeline.camera_pose(0, 0)
    (view,) = pipeline.perceive(scene, T_world_cam, rng).objects
    est = estimator.estimate(
        view.points_cam, category, num_candidates=50, generator=torch.Generator().manual_seed(0)
    )
    rot_deg, trans_cm = pose_error(est, true_T_cam_obj(scene, view.body_id, T_world_cam))
    assert rot_deg < 10.0 and trans_cm < 2.0, (rot_deg, trans_cm)
    assert est.samples_T_cam_obj.shape == (50, 4, 4)
    assert np.all(np.isfinite(est.log_likelihoods))
    true_size = scene.object(view.body_id).size
    size_err = np.abs(est.size - true_size) / true_size
    assert size_err.max() < 0.25, (est.size, true_size)
    scene.close()
