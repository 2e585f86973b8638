"""Training: a tiny run lowers the loss, writes a loadable checkpoint, and resumes."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from perception.estimator import PoseEstimator
from perception.training.train import TrainConfig, _lr_factor, run


def _config(train, val, out_dir, **overrides) -> TrainConfig:
    base = TrainConfig(
        train_dirs=(str(train),),
        val_dir=str(val),
        out_dir=str(out_dir),
        steps=80,
        batch_objects=16,
        draws=8,
        num_points=128,
        encoder_dims=(32, 64),
        field_hidden=96,
        field_layers=2,
        warmup_steps=10,
        val_interval=80,
        val_objects=8,
        checkpoint_interval=40,
        log_interval=10,
        num_threads=1,
        progress=False,
    )
    return replace(base, **overrides)


def _losses(out_dir) -> list[dict]:
    lines = [json.loads(x) for x in (out_dir / "log.jsonl").read_text().splitlines()]
    return [x for x in lines if "loss" in x]


def test_tiny_run_lowers_the_loss(synthetic_splits, tmp_path):
    train, val = synthetic_splits
    summary = run(_config(train, val, tmp_path))
    records = _losses(tmp_path)
    assert [r["step"] for r in records] == list(range(10, 81, 10))
    first, last = records[0], records[-1]
    assert last["loss"] < 0.7 * first["loss"]
    assert last["trans"] < 0.5 * first["trans"]
    assert last["scale"] < first["scale"]
    assert summary["steps"] == 80 and "5deg2cm" in summary["val"]
    estimator = PoseEstimator.from_checkpoint(tmp_path)
    assert estimator.meta.training["steps"] == 80
    points = np.random.default_rng(0).normal(size=(200, 3)) * 0.03 + [0, 0, 0.7]
    assert estimator.estimate(points, "can", num_candidates=4).T_cam_obj.shape == (4, 4)


def test_resume_continues_from_the_train_state(synthetic_splits, tmp_path):
    train, val = synthetic_splits
    run(_config(train, None, tmp_path, steps=20, checkpoint_interval=20, val_dir=None))
    summary = run(_config(train, None, tmp_path, steps=30, val_dir=None, resume=True))
    assert summary["steps"] == 30
    assert [r["step"] for r in _losses(tmp_path)] == [10, 20, 30]
    assert PoseEstimator.from_checkpoint(tmp_path).meta.training["steps"] == 30


def test_learning_rate_schedule():
    cfg = TrainConfig(steps=100, warmup_steps=10, decay_fraction=0.3)
    factors = [_lr_factor(step, cfg) for step in range(100)]
    assert factors[0] == 0.1 and factors[9] == 1.0
    assert all(f == 1.0 for f in factors[10:70])
    assert all(a >= b for a, b in zip(factors[70:], factors[71:])) and factors[-1] < 0.01


@pytest.mark.parametrize("method", ["euclid_fm", "score_diffusion"])
def test_baseline_trains_and_estimates(synthetic_splits, tmp_path, method):
    train, _ = synthetic_splits
    run(_config(train, None, tmp_path, val_dir=None, method=method, steps=40))
    records = _losses(tmp_path)
    assert records[-1]["loss"] < records[0]["loss"]
    estimator = PoseEstimator.from_checkpoint(tmp_path)
    assert estimator.meta.method == method and estimator.model.cfg.output_dims == (9, 3)
    points = np.random.default_rng(0).normal(size=(200, 3)) * 0.03 + [0, 0, 0.7]
    for likelihood in ("hutchinson", "exact"):
        est = estimator.estimate(points, "box", num_candidates=6, likelihood=likelihood)
        R = est.samples_T_cam_obj[:, :3, :3]
        assert np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=1e-5)
        assert np.isfinite(est.log_likelihoods).all()


def test_unknown_method_is_named(synthetic_splits, tmp_path):
    train, _ = synthetic_splits
    with pytest.raises(ValueError, match="unknown method 'score'"):
        run(_config(train, None, tmp_path, val_dir=None, method="score"))
