"""The learned boundary between touching objects: its targets, input, training and use."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from geometry.pinhole import points_image
from perception.frames.boundary import (
    BAND,
    SHIPPED_BOUNDARY,
    BoundaryFrames,
    BoundaryModel,
    BoundaryNet,
    TrainBoundaryConfig,
    features,
    grow_into,
    targets,
    train,
)

K = np.array([[300.0, 0, 40], [0, 300.0, 30], [0, 0, 1]])


def test_targets_mark_only_object_pixels_near_another_object():
    truth = np.zeros((20, 30), np.int16)
    truth[5:15, 3:12] = 1
    truth[5:15, 12:25] = 2  # touching 1 along column 12
    boundary, counted = targets(truth)
    assert counted.sum() == (truth > 0).sum()
    cols = np.flatnonzero(boundary.any(axis=0))
    assert cols.min() == 12 - BAND and cols.max() == 11 + BAND
    # An object's edge against the background is no boundary, and neither is the background.
    assert not boundary[:, :10].any() and not boundary[truth == 0].any()
    alone = np.where(truth == 2, 0, truth)
    assert not targets(alone)[0].any()


def test_features_hold_colour_normals_relative_depth_and_validity():
    depth = np.full((60, 80), 1.0, np.float32)
    depth[:, 60:] = 0.0
    color = np.full((60, 80, 3), 255, np.uint8)
    f = features(color, points_image(depth, K))
    assert f.shape == (8, 60, 80) and f.dtype == np.float32
    np.testing.assert_allclose(f[:3, 10, 10], 0.5)
    # A plane facing the camera: normals (0, 0, -1) inside, none where depth is missing.
    np.testing.assert_allclose(f[3:6, 30, 30], [0, 0, -1], atol=1e-5)
    assert np.all(f[3:6, :, 61:] == 0) and np.all(f[7, :, 60:] == 0) and f[7, 0, 0] == 1


def test_grow_into_takes_the_nearest_neighbour_and_never_crosses_a_jump():
    labels = np.zeros((5, 9), np.int32)
    labels[:, :3], labels[:, 6:] = 1, 2
    band = np.zeros((5, 9), bool)
    band[:, 3:6] = True
    xyz = np.zeros((5, 9, 3), np.float32)
    xyz[..., 0] = np.arange(9) * 0.002
    xyz[..., 2] = 1.0
    xyz[:, 5:, 2] = 1.05  # a 5 cm step between columns 4 and 5
    out = grow_into(labels, band, xyz, distance=0.01, passes=3)
    assert np.all(out[:, 3:5] == 1) and np.all(out[:, 5] == 2)
    assert np.all(grow_into(labels, band, xyz, distance=0.001, passes=3)[:, 3:6] == 0)


def _two_box_frame(rng):
    """A frame of two touching boxes of one colour, the second a little nearer the camera,
    each with its own print: (colour, depth, truth)."""
    h, w = 60, 80
    depth = np.full((h, w), 1.2, np.float32)
    truth = np.zeros((h, w), np.int16)
    truth[15:45, 10:40], truth[15:45, 40:70] = 1, 2
    depth[truth == 1] = 1.1
    depth[truth == 2] = 1.1 - 0.001 * np.arange(30)[None, :].repeat(30, 0).ravel()
    color = np.full((h, w, 3), 120, np.uint8)
    color[truth > 0] = (40, 90, 160)
    color[15:45:4, 40:70] = (200, 200, 60)
    color = np.clip(color + rng.normal(0, 3, color.shape), 0, 255).astype(np.uint8)
    depth = depth + rng.normal(0, 0.001, depth.shape).astype(np.float32)
    return color, depth, truth


def test_training_learns_a_boundary_and_the_weights_load_back(tmp_path):
    rng = np.random.default_rng(0)
    frames = BoundaryFrames.empty()
    for _ in range(6):
        color, depth, truth = _two_box_frame(rng)
        frames.add(color, depth, K, truth)
    path = tmp_path / "frames.npz"
    frames.write(path)
    read = BoundaryFrames.read(path)
    assert len(read) == 6 and read.truth[0].dtype == np.int16
    cfg = TrainBoundaryConfig(
        steps=150, batch=4, crop=32, lr=5e-3, out=str(tmp_path / "b.safetensors"), threads=1
    )
    summary = train(cfg, read)
    written = json.loads((tmp_path / "b.json").read_text())
    assert written["steps"] == 150 and written["out"] == "b.safetensors"
    assert summary["scores"]["recall"] > 0.5, summary
    model = BoundaryModel.load(tmp_path / "b.safetensors")
    color, depth, truth = _two_box_frame(np.random.default_rng(9))
    prob = model.probability(color, points_image(depth, K), truth > 0)
    boundary, _ = targets(truth[::2, ::2])
    near = np.repeat(np.repeat(boundary, 2, 0), 2, 1)
    assert prob[near].mean() > prob[(truth > 0) & ~near].mean() + 0.2


def test_a_missing_network_says_how_to_train_one(tmp_path):
    with pytest.raises(FileNotFoundError, match="train-boundary"):
        BoundaryModel.load(tmp_path / "none.safetensors")
    with pytest.raises(ValueError, match="validation"):
        TrainBoundaryConfig(validation=1.0)


def test_the_shipped_network_is_small_and_loads():
    model = BoundaryModel.load(SHIPPED_BOUNDARY)
    params = sum(p.numel() for p in model.net.parameters())
    assert isinstance(model.net, BoundaryNet) and params < 50_000
    x = torch.zeros(1, 8, 40, 50)
    assert model.net(x).shape == (1, 1, 40, 50)
    assert model.meta["scores"]["f1"] > 0.5
