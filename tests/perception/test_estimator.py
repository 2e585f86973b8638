"""The estimator API: outputs, frames, seeding, batching and bad-input errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from perception.checkpoint import save_checkpoint
from perception.estimator import PoseEstimate, PoseEstimator
from perception.fusion import FusionConfig
from perception.symmetry import Symmetry


def _points(num: int = 300, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.normal(size=(num, 3)) * 0.03 + np.array([0.05, -0.02, 0.7])


def _is_rotation(R: np.ndarray) -> bool:
    eye = np.eye(3)
    return np.allclose(R @ R.T, eye, atol=1e-5) and np.isclose(np.linalg.det(R), 1.0, atol=1e-5)


@pytest.mark.parametrize("likelihood", ["hutchinson", "exact"])
def test_estimate_outputs(tiny_estimator, likelihood):
    est = tiny_estimator.estimate(_points(), "box", num_candidates=12, likelihood=likelihood)
    assert isinstance(est, PoseEstimate)
    assert est.category == "box" and est.symmetry == Symmetry.box() and est.frame == "cam"
    assert est.T_cam_obj.shape == (4, 4) and est.T_cam_obj.dtype == np.float64
    assert _is_rotation(est.T_cam_obj[:3, :3])
    np.testing.assert_array_equal(est.T_cam_obj[3], [0, 0, 0, 1])
    assert est.size.shape == (3,) and (est.size > 0).all()
    assert est.samples_T_cam_obj.shape == (12, 4, 4)
    assert all(_is_rotation(T[:3, :3]) for T in est.samples_T_cam_obj)
    assert est.log_likelihoods.shape == (12,) and np.isfinite(est.log_likelihoods).all()
    assert {"encode", "sample", "fuse", "total"} <= set(est.timing_ms)


def test_midpoint_solver(tiny_estimator):
    est = tiny_estimator.estimate(_points(), "mug", num_candidates=5, steps=3, solver="midpoint")
    assert all(_is_rotation(T[:3, :3]) for T in est.samples_T_cam_obj)


def test_without_likelihood(tiny_estimator):
    est = tiny_estimator.estimate(
        _points(), "can", num_candidates=5, likelihood="none", fusion=FusionConfig(method="cluster")
    )
    assert np.isnan(est.log_likelihoods).all()


def test_seeded_calls_repeat(tiny_estimator):
    a = tiny_estimator.estimate(
        _points(), "mug", num_candidates=8, generator=torch.Generator().manual_seed(3)
    )
    b = tiny_estimator.estimate(
        _points(), "mug", num_candidates=8, generator=torch.Generator().manual_seed(3)
    )
    np.testing.assert_array_equal(a.samples_T_cam_obj, b.samples_T_cam_obj)
    np.testing.assert_array_equal(a.log_likelihoods, b.log_likelihoods)


def test_translation_is_in_the_camera_frame(tiny_estimator):
    # The model predicts offsets from the centroid; moving the cloud moves every sample.
    points = _points()
    shift = np.array([0.3, -0.1, 0.5])
    a = tiny_estimator.estimate(
        points, "can", num_candidates=6, generator=torch.Generator().manual_seed(0)
    )
    b = tiny_estimator.estimate(
        points + shift, "can", num_candidates=6, generator=torch.Generator().manual_seed(0)
    )
    np.testing.assert_allclose(
        b.samples_T_cam_obj[:, :3, 3], a.samples_T_cam_obj[:, :3, 3] + shift, atol=1e-5
    )


def test_transformed(tiny_estimator):
    est = tiny_estimator.estimate(_points(), "box", num_candidates=4)
    T_world_cam = np.eye(4)
    T_world_cam[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    T_world_cam[:3, 3] = [0.5, 0.0, 1.2]
    world = est.transformed(T_world_cam)
    assert world.frame == "world"
    np.testing.assert_allclose(world.T_cam_obj, T_world_cam @ est.T_cam_obj)
    np.testing.assert_allclose(world.samples_T_cam_obj[2], T_world_cam @ est.samples_T_cam_obj[2])
    np.testing.assert_array_equal(world.size, est.size)
    with pytest.raises(ValueError, match=r"\(4, 4\)"):
        est.transformed(np.eye(3))


def test_batch_estimates_every_object(tiny_estimator):
    clouds = [_points(300, 0), _points(40, 1), _points(2000, 2)]
    ests = tiny_estimator.estimate_batch(clouds, ["can", "box", "mug"], num_candidates=7)
    assert [e.category for e in ests] == ["can", "box", "mug"]
    assert all(e.samples_T_cam_obj.shape == (7, 4, 4) for e in ests)
    for est, cloud in zip(ests, clouds):
        # Each object's translations stay near its own cloud.
        offset = est.T_cam_obj[:3, 3] - cloud.mean(axis=0)
        assert np.linalg.norm(offset) < 1.0


def test_from_checkpoint(tmp_path, tiny_estimator):
    save_checkpoint(tmp_path / "ckpt", model=tiny_estimator.model, meta=tiny_estimator.meta)
    loaded = PoseEstimator.from_checkpoint(tmp_path / "ckpt")
    assert loaded.categories == ("can", "box", "mug")
    gen = lambda: torch.Generator().manual_seed(1)  # noqa: E731
    a = loaded.estimate(_points(), "box", num_candidates=5, generator=gen())
    b = tiny_estimator.estimate(_points(), "box", num_candidates=5, generator=gen())
    np.testing.assert_array_equal(a.T_cam_obj, b.T_cam_obj)


@pytest.mark.parametrize(
    ("points", "category", "kwargs", "message"),
    [
        (_points(31), "can", {}, "at least 32"),
        (_points()[:, :2], "can", {}, r"shape \(N, 3\)"),
        (_points().reshape(-1), "can", {}, r"shape \(N, 3\)"),
        (
            np.where(np.arange(900).reshape(300, 3) == 7, np.nan, _points()),
            "can",
            {},
            "NaN or infinite",
        ),
        (
            np.where(np.arange(900).reshape(300, 3) == 7, np.inf, _points()),
            "can",
            {},
            "NaN or infinite",
        ),
        (_points(), "teapot", {}, "unknown category 'teapot'"),
        (_points(), "can", {"num_candidates": 0}, "num_candidates must be"),
        (_points(), "can", {"steps": 0}, "steps must be"),
        (_points(), "can", {"solver": "rk4"}, "unknown solver"),
        (_points(), "can", {"likelihood": "exactish"}, "unknown likelihood"),
        (_points(), "can", {"likelihood": "none"}, "needs likelihood"),
    ],
    ids=[
        "few",
        "2d",
        "flat",
        "nan",
        "inf",
        "category",
        "candidates",
        "steps",
        "solver",
        "likelihood",
        "fusion",
    ],
)
def test_bad_input_raises(tiny_estimator, points, category, kwargs, message):
    with pytest.raises(ValueError, match=message):
        tiny_estimator.estimate(points, category, **kwargs)


def test_bad_batch_input_raises(tiny_estimator):
    with pytest.raises(ValueError, match="2 point clouds but 1 categories"):
        tiny_estimator.estimate_batch([_points(), _points()], ["can"])
    with pytest.raises(ValueError, match="at least one object"):
        tiny_estimator.estimate_batch([], [])
    with pytest.raises(ValueError, match="object 1: 10 points"):
        tiny_estimator.estimate_batch([_points(), _points(10)], ["can", "box"])
