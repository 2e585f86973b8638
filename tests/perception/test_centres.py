"""The learned centre votes: their targets, training, loading and the votes' refinement."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

from geometry.pinhole import points_image
from perception.frames.boundary import BoundaryFrames
from perception.frames.centres import (
    SCALE,
    SHIPPED_CENTRES,
    CentreModel,
    CentreNet,
    TrainCentresConfig,
    refine,
    targets,
    train,
)

K = np.array([[300.0, 0, 40], [0, 300.0, 30], [0, 0, 1]])


def test_targets_point_each_pixel_at_its_objects_mean_visible_point():
    truth = np.zeros((20, 30), np.int16)
    truth[5:15, 3:12], truth[5:15, 12:25] = 1, 2
    depth = np.full((20, 30), 1.0, np.float32)
    depth[5:15, 12:25] = 0.9
    depth[5, 3] = 0.0  # no depth: not counted, not in the mean
    xyz = points_image(depth, K).astype(np.float32)
    offset, counted = targets(truth, xyz)
    assert offset.shape == (3, 20, 30) and counted.sum() == (truth > 0).sum() - 1
    assert not counted[truth == 0].any() and np.all(offset[:, truth == 0] == 0)
    votes = xyz.transpose(2, 0, 1) + offset / SCALE
    for k in (1, 2):
        m = counted & (truth == k)
        centre = xyz[m].mean(axis=0)
        np.testing.assert_allclose(votes[:, m].T, np.broadcast_to(centre, (m.sum(), 3)), atol=1e-5)
    with pytest.raises(ValueError, match="do not match"):
        targets(truth[:10], xyz)


def _points(shape):
    """(H, W, 3) points on a plane 1 m away, x from -0.03 to 0.09 m across the columns:
    columns 2..19 have their mean at x = 0, columns 20..37 at x = 0.06."""
    xyz = np.zeros(shape + (3,), np.float32)
    xyz[..., 0] = 0.06 * (np.arange(shape[1]) - 10.5) / 18
    xyz[..., 2] = 1.0
    return xyz


def _refine(labels, votes, xyz=None, **kw):
    args = dict(split_distance=0.03, split_ratio=2.0, split_share=0.15, split_valley=0.1)
    args.update(split_consistency=0.02, merge_distance=0.015, min_pixels=10)
    args.update(kw)
    xyz = _points(labels.shape) if xyz is None else xyz
    return refine(labels, votes, xyz, np.ones(labels.shape, bool), **args)


def test_refine_splits_a_group_whose_votes_gather_in_two_places():
    rng = np.random.default_rng(0)
    labels = np.zeros((20, 40), np.int32)
    labels[4:16, 2:38] = 1
    votes = np.zeros((20, 40, 3), np.float32)
    votes[..., 2] = 1.0
    votes[:, 20:, 0] = 0.06  # the right half votes for a centre 6 cm away
    votes += rng.normal(0, 0.004, votes.shape).astype(np.float32)
    out = _refine(labels, votes)
    assert out.max() == 2 and len(np.unique(out[4:16, 2:20])) == 1
    assert len(np.unique(out[4:16, 20:38])) == 1 and out[10, 5] != out[10, 30]
    # Votes 2 cm apart are one object's spread, not two objects.
    near = votes.copy()
    near[:, 20:, 0] -= 0.04
    assert _refine(labels, near).max() == 1
    # Votes smeared evenly along 10 cm are one object's.
    smear = votes.copy()
    smear[..., 0] = np.linspace(0.0, 0.1, 40)[None, :]
    assert _refine(labels, smear).max() == 1
    assert _refine(labels, smear, split_valley=1.0, split_consistency=1.0).max() == 2
    # Two places that are not the centres of their sides' points: no split.
    shifted = _points(labels.shape)
    shifted[..., 0] += 0.03
    assert _refine(labels, votes, shifted).max() == 1
    assert _refine(labels, votes, shifted, split_consistency=0.05).max() == 2


def test_refine_merges_neighbours_whose_votes_meet_and_keeps_apart_those_that_do_not():
    labels = np.zeros((20, 40), np.int32)
    labels[4:16, 2:20], labels[4:16, 21:38] = 1, 2  # one pixel between: bordering
    votes = np.zeros((20, 40, 3), np.float32)
    votes[..., 2] = 1.0
    out = _refine(labels, votes)
    assert out.max() == 1 and np.all(out[labels > 0] == 1)
    votes[:, 21:, 0] = 0.05
    out = _refine(labels, votes)
    assert out.max() == 2 and out[10, 5] != out[10, 30]
    # Groups under min_pixels are dropped; the rest are 1..K, largest first.
    labels[0, 0] = 3
    out = _refine(labels, votes)
    assert out[0, 0] == 0 and (out == 1).sum() == (labels == 1).sum()


def _two_box_frame(rng):
    """Two touching boxes of one colour, the second a little nearer and slanted."""
    h, w = 60, 80
    depth = np.full((h, w), 1.2, np.float32)
    truth = np.zeros((h, w), np.int16)
    truth[15:45, 10:40], truth[15:45, 40:70] = 1, 2
    depth[truth == 1] = 1.1
    depth[truth == 2] = 1.1 - 0.001 * np.arange(30)[None, :].repeat(30, 0).ravel()
    color = np.full((h, w, 3), 120, np.uint8)
    color[truth > 0] = (40, 90, 160)
    color = np.clip(color + rng.normal(0, 3, color.shape), 0, 255).astype(np.uint8)
    depth = depth + rng.normal(0, 0.001, depth.shape).astype(np.float32)
    return color, depth, truth


def test_training_learns_votes_that_tell_two_boxes_apart_and_the_weights_load(tmp_path):
    rng = np.random.default_rng(0)
    frames = BoundaryFrames.empty()
    for _ in range(6):
        color, depth, truth = _two_box_frame(rng)
        frames.add(color, depth, K, truth)
    cfg = TrainCentresConfig(
        steps=200, batch=4, crop=32, lr=5e-3, width=8, out=str(tmp_path / "c.safetensors")
    )
    summary = train(cfg, frames)
    written = json.loads((tmp_path / "c.json").read_text())
    assert written["steps"] == 200 and written["out"] == "c.safetensors"
    assert summary["scores"]["median_m"] < 0.02, summary
    model = CentreModel.load(tmp_path / "c.safetensors")
    color, depth, truth = _two_box_frame(np.random.default_rng(9))
    xyz = points_image(depth, K)
    votes = model.votes(color, xyz, truth > 0)
    a, b = (np.median(votes[truth == k], axis=0) for k in (1, 2))
    spread = np.median(np.linalg.norm(votes[truth == 1] - a, axis=1))
    assert np.linalg.norm(a - b) > 0.03 and spread < 0.015
    # Outside the candidates a pixel votes for itself.
    assert np.array_equal(votes[0, 0], xyz[0, 0].astype(np.float32))
    with pytest.raises(ValueError, match="differ"):
        model.votes(color[:10], xyz, truth > 0)


def test_vote_settings_that_cannot_work_are_refused():
    from perception.frames.segmentation import SegmentationConfig

    with pytest.raises(ValueError, match="merge back"):
        SegmentationConfig(grouping="votes", vote_merge_distance=0.05)
    with pytest.raises(ValueError, match="vote_split_share"):
        SegmentationConfig(grouping="votes", vote_split_share=0.7)


def test_a_missing_network_says_how_to_train_one(tmp_path):
    with pytest.raises(FileNotFoundError, match="train-centres"):
        CentreModel.load(tmp_path / "none.safetensors")
    with pytest.raises(ValueError, match="validation"):
        TrainCentresConfig(validation=0.0)


def test_the_shipped_network_loads_and_is_the_commands_recipe():
    model = CentreModel.load(SHIPPED_CENTRES)
    assert isinstance(model.net, CentreNet)
    assert sum(p.numel() for p in model.net.parameters()) < 50_000
    assert model.net(torch.zeros(1, 8, 40, 50)).shape == (1, 3, 40, 50)
    recipe = dataclasses.asdict(TrainCentresConfig())
    recipe["out"] = SHIPPED_CENTRES.name
    assert {k: model.meta[k] for k in recipe} == recipe
    assert model.meta["train_s"] < 30 * 60 and model.meta["scores"]["median_m"] < 0.02
