"""The estimator API: outputs, frames, seeding, batching and bad-input errors."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from perception.checkpoint import save_checkpoint
from perception.estimator import PoseEstimate, PoseEstimator
from perception.evaluation.metrics import rotation_error
from perception.fusion import FusionConfig
from perception.symmetry import Symmetry

CATEGORIES = ("can", "box", "mug")
"""The synthetic objects' categories, in the order of their ``category`` index."""
SHIPPED = Path(__file__).resolve().parents[2] / "perception" / "assets" / "default.safetensors"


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


def _T_world_cam() -> np.ndarray:
    T_world_cam = np.eye(4)
    T_world_cam[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    T_world_cam[:3, 3] = [0.5, 0.0, 1.2]
    return T_world_cam


def test_transformed_moves_a_camera_estimate_to_the_world(tiny_estimator):
    est = tiny_estimator.estimate(_points(), "box", num_candidates=4)
    T_world_cam = _T_world_cam()
    world = est.transformed(T_world_cam)
    assert est.frame == "cam" and world.frame == "world"
    np.testing.assert_allclose(world.T_world_obj, T_world_cam @ est.T_cam_obj)
    np.testing.assert_allclose(world.samples_T_world_obj, T_world_cam @ est.samples_T_cam_obj)
    np.testing.assert_array_equal(world.T_frame_obj, world.T_world_obj)
    assert not np.allclose(world.T_world_obj, est.T_cam_obj)
    np.testing.assert_array_equal(world.size, est.size)
    np.testing.assert_array_equal(world.log_likelihoods, est.log_likelihoods)
    with pytest.raises(ValueError, match=r"\(4, 4\)"):
        est.transformed(np.eye(3))


def test_frame_named_accessors_refuse_another_frame(tiny_estimator):
    est = tiny_estimator.estimate(_points(), "box", num_candidates=4)
    world = est.transformed(_T_world_cam())
    world_msg = "this estimate is in the world frame; use T_world_obj or T_frame_obj"
    with pytest.raises(ValueError, match=world_msg):
        _ = world.T_cam_obj
    with pytest.raises(ValueError, match="use samples_T_world_obj or samples_T_frame_obj"):
        _ = world.samples_T_cam_obj
    with pytest.raises(ValueError, match="in the cam frame; use T_cam_obj or T_frame_obj"):
        _ = est.T_world_obj
    with pytest.raises(ValueError, match="in the cam frame"):
        _ = est.samples_T_world_obj
    # The source frame must cancel: a world estimate cannot be moved by T_world_cam again.
    with pytest.raises(ValueError, match="this one is in the world frame"):
        world.transformed(_T_world_cam())


def test_an_estimate_names_its_frame_and_shapes(tiny_estimator):
    est = tiny_estimator.estimate(_points(), "can", num_candidates=3)
    with pytest.raises(ValueError, match="frame must name a frame"):
        dataclasses.replace(est, frame="")
    with pytest.raises(ValueError, match=r"T_frame_obj must be \(4, 4\)"):
        dataclasses.replace(est, T_frame_obj=np.eye(3))
    with pytest.raises(ValueError, match=r"samples_T_frame_obj must be \(M, 4, 4\)"):
        dataclasses.replace(est, samples_T_frame_obj=np.eye(4))
    table = dataclasses.replace(est, frame="table")
    with pytest.raises(ValueError, match="in the table frame; use T_frame_obj"):
        _ = table.T_cam_obj


def test_batch_estimates_follow_their_own_clouds(tiny_estimator):
    # Moving one object's cloud moves that object's estimate by as much and leaves the
    # others untouched: the batch neither mixes objects nor mixes up their centroids.
    clouds = [_points(300, 0), _points(40, 1), _points(2000, 2)]
    names = ["can", "box", "mug"]
    shift = np.array([0.2, -0.1, 0.3])
    gen = lambda: torch.Generator().manual_seed(5)  # noqa: E731
    a = tiny_estimator.estimate_batch(clouds, names, num_candidates=7, generator=gen())
    moved = [clouds[0], clouds[1] + shift, clouds[2]]
    b = tiny_estimator.estimate_batch(moved, names, num_candidates=7, generator=gen())
    assert [e.category for e in b] == names
    assert all(e.samples_T_cam_obj.shape == (7, 4, 4) for e in b)
    for k in (0, 2):
        np.testing.assert_allclose(b[k].samples_T_cam_obj, a[k].samples_T_cam_obj, atol=1e-6)
    np.testing.assert_allclose(
        b[1].samples_T_cam_obj[:, :3, 3], a[1].samples_T_cam_obj[:, :3, 3] + shift, atol=1e-5
    )
    np.testing.assert_allclose(b[1].T_cam_obj[:3, 3], a[1].T_cam_obj[:3, 3] + shift, atol=1e-5)


def test_shipped_model_finds_seeded_objects(synthetic_objects):
    # The shipped model on analytic cans, boxes and mugs it never saw: within 1.5 cm of the
    # true centre (it reaches 1 cm; the centroid of the visible points is 1.8-2.7 cm off, so
    # a model that only recentres fails) and a few degrees on average (a model that ignores
    # the points' shape would be tens of degrees off).
    shipped = PoseEstimator.from_checkpoint(SHIPPED)
    objs = synthetic_objects(12, 5)
    names = [CATEGORIES[c] for c in objs["category"]]
    ests = shipped.estimate_batch(
        list(objs["points_cam"]),
        names,
        num_candidates=20,
        generator=torch.Generator().manual_seed(0),
    )
    T_true = objs["T_cam_obj"]
    trans_cm = [100 * np.linalg.norm(e.T_cam_obj[:3, 3] - T[:3, 3]) for e, T in zip(ests, T_true)]
    rot_deg = [
        np.degrees(rotation_error(T[:3, :3], e.T_cam_obj[:3, :3], e.symmetry))
        for e, T in zip(ests, T_true)
    ]
    assert max(trans_cm) < 1.5, trans_cm
    assert np.median(rot_deg) < 6.0, rot_deg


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
