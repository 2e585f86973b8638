"""Shard reading: manifests, category remapping, the batch stream, augmentation."""

from __future__ import annotations

import json
from itertools import islice

import numpy as np
import pytest
import torch

from perception.symmetry import Symmetry
from perception.training.data import (
    Augment,
    ShardStream,
    Split,
    _subsample,
    load_objects,
    merge_categories,
)


def test_split_manifest(synthetic_splits):
    train, _ = synthetic_splits
    split = Split.read(train)
    assert split.categories == ("can", "box", "mug")
    assert split.symmetries["box"] == Symmetry.box()
    assert len(split.shards) == 3 and split.num_objects == 192


def test_stream_batches(synthetic_splits):
    train, _ = synthetic_splits
    split = Split.read(train)
    # The model's category order differs from the split's: indices are remapped.
    order = ("mug", "can", "box")
    stream = ShardStream(
        [split],
        categories=order,
        batch_size=16,
        num_points=100,
        augment=Augment(),
        rng=np.random.default_rng(0),
    )
    batches = list(islice(iter(stream), 30))  # more than one pass over the 192 objects
    b = batches[0]
    assert b.points_cam.shape == (16, 100, 3) and b.points_cam.dtype == torch.float32
    assert b.R_cam_obj.shape == (16, 3, 3) and b.t_cam_obj.shape == (16, 3)
    assert b.size.shape == (16, 3) and b.category.dtype == torch.int64
    eye = torch.eye(3).expand(16, 3, 3)
    assert torch.allclose(b.R_cam_obj.transpose(-1, -2) @ b.R_cam_obj, eye, atol=1e-5)
    cats = torch.cat([x.category for x in batches])
    assert set(cats.tolist()) == {0, 1, 2}
    # Remapping: a 'can' (split index 0) has the round extents of a can (x == y).
    can = torch.cat([x.size[x.category == 1] for x in batches])
    assert torch.allclose(can[:, 0], can[:, 1])
    # Points surround the ground-truth position (the object's surface, within ~20 cm).
    dist = (b.points_cam - b.t_cam_obj[:, None]).norm(dim=-1)
    assert dist.max() < 0.2


def test_dropout_and_jitter():
    rng = np.random.default_rng(0)
    points = np.arange(2 * 50 * 3, dtype=np.float32).reshape(2, 50, 3)
    plain = _subsample(points, 50, None, rng)
    assert all(len({tuple(p) for p in obj}) == 50 for obj in plain)  # a permutation
    dropped = _subsample(points, 50, Augment(jitter=0.0, max_dropout=0.9), rng)
    assert all(len({tuple(p) for p in obj}) < 50 for obj in dropped)  # some repeated
    jittered = _subsample(points, 50, Augment(jitter=0.01, max_dropout=0.0), rng)
    assert 0 < np.abs(jittered - np.round(jittered)).max() < 0.1


def test_load_objects(synthetic_splits):
    _, val = synthetic_splits
    batch = load_objects(
        Split.read(val),
        categories=("can", "box", "mug"),
        max_objects=20,
        num_points=64,
        rng=np.random.default_rng(0),
    )
    assert batch.points_cam.shape == (20, 64, 3)


def test_merge_categories(synthetic_splits, tmp_path):
    train, val = synthetic_splits
    names, syms = merge_categories([Split.read(train), Split.read(val)])
    assert names == ("can", "box", "mug") and syms["can"] == Symmetry.continuous(flip=True)
    manifest = json.loads((val / "manifest.json").read_text())
    manifest["symmetries"]["can"] = Symmetry.none().to_dict()
    (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match="'can' has a different symmetry"):
        merge_categories([Split.read(train), Split.read(tmp_path)])


def test_missing_manifest(tmp_path):
    with pytest.raises(FileNotFoundError, match="manifest.json"):
        Split.read(tmp_path)


def test_stream_without_usable_objects_raises(synthetic_splits, tmp_path):
    train, _ = synthetic_splits
    split = Split.read(train)
    with np.load(split.shards[0]) as data:
        arrays = dict(data)
    arrays["num_visible"][:] = 5  # every object too occluded to use
    np.savez(tmp_path / "shard_00000.npz", **arrays)
    manifest = json.loads((train / "manifest.json").read_text())
    manifest["shards"] = manifest["shards"][:1]
    (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    stream = ShardStream(
        [Split.read(tmp_path)],
        categories=split.categories,
        batch_size=8,
        num_points=32,
        augment=None,
        rng=np.random.default_rng(0),
    )
    with pytest.raises(ValueError, match="no usable objects"):
        next(iter(stream))
