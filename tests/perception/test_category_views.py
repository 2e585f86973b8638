"""The category head's segmented views: the file's reader, the sampler, and training with
them mixed into the batches (seeded, and it changes the head)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from perception.category.head import category_head_paths
from perception.category.train import TrainCategoryConfig, run
from perception.category.views import CategoryViews, ViewSampler, read_category_views
from perception.checkpoint import save_checkpoint
from perception.training.data import Augment

CATEGORIES = ("can", "box", "mug")
"""The synthetic splits' categories (``tests/perception/conftest.py``), the model's order."""
STORED = ("mug", "can", "box")
"""The views' own order, so the labels must be mapped."""


def _views(make_objects, num: int = 48, seed: int = 5) -> CategoryViews:
    """``num`` synthetic views, 4 a frame: objects whose top tenth (a cut-off rim, as a
    segmenter's mask can leave) is gone."""
    objects = make_objects(num, seed)
    points = objects["points_cam"].astype(np.float32)
    # Replace the points nearest the camera by others of the object: a mask's lost edge.
    cut = points[..., 2] < np.quantile(points[..., 2], 0.1, axis=1, keepdims=True)
    points = np.where(cut[..., None], points[:, :1], points)
    category = np.array([STORED.index(CATEGORIES[c]) for c in objects["category"]], np.int64)
    return CategoryViews(
        points_cam=points,
        category=category,
        frame_seed=700_000 + np.arange(num, dtype=np.int64) // 4,
        segmenter=np.arange(num, dtype=np.int64) % 2,
        kind=np.zeros(num, np.int64),
        iou=np.full(num, 0.9, np.float32),
        categories=STORED,
        segmenters=("creases", "votes"),
        kinds=("clutter",),
        settings={"synthetic": True},
    )


def test_views_round_trip_and_map_their_labels(tmp_path, synthetic_objects):
    views = _views(synthetic_objects)
    read = read_category_views(views.write(tmp_path / "v.npz"))
    np.testing.assert_array_equal(read.points_cam, views.points_cam)
    assert read.categories == STORED and read.settings == {"synthetic": True}
    labels = read.labels(CATEGORIES)
    assert [CATEGORIES[k] for k in labels] == [STORED[c] for c in views.category]
    with pytest.raises(ValueError, match=r"categories \['mug'\] the model does not know"):
        read.labels(("can", "box"))


def test_held_apart_views_are_whole_frames_and_seeded(synthetic_objects):
    views = _views(synthetic_objects)
    apart = views.held_apart(0.25, seed=0)
    assert np.array_equal(apart, views.held_apart(0.25, seed=0))
    assert not np.array_equal(apart, views.held_apart(0.25, seed=1))
    frames = set(views.frame_seed[apart].tolist())
    assert len(frames) == 3  # a quarter of the 12 frames
    assert not frames & set(views.frame_seed[~apart].tolist())
    assert views.subset(apart).points_cam.shape == (12, 1024, 3)


def test_the_sampler_is_seeded_and_labels_what_it_draws(synthetic_objects):
    views = _views(synthetic_objects)

    def draw(seed: int):
        rng = np.random.default_rng(seed)
        sampler = ViewSampler(views, CATEGORIES, num_points=128, augment=Augment(), rng=rng)
        return sampler.sample(16)

    points, labels = draw(0)
    assert points.shape == (16, 128, 3) and points.dtype == torch.float32
    assert labels.dtype == torch.int64 and set(labels.tolist()) <= set(range(len(CATEGORIES)))
    again, same = draw(0)
    assert torch.equal(points, again) and torch.equal(labels, same)
    assert not torch.equal(points, draw(1)[0])


@pytest.mark.parametrize(
    ("arrays", "message"),
    [
        ({"points_cam": np.zeros((4, 8, 3), np.float32)}, "missing category, frame_seed"),
        ("points_cam", r"points_cam must be 3-D float32, got 2-D"),
        ("category", r"category must hold 48 entries, got 47"),
        ("names", r"category indices must lie in \[0, 3\)"),
    ],
)
def test_a_bad_views_file_is_one_clear_error_line(tmp_path, synthetic_objects, arrays, message):
    path = tmp_path / "bad.npz"
    good = dict(np.load(_views(synthetic_objects).write(tmp_path / "good.npz")))
    if arrays == "points_cam":
        good["points_cam"] = good["points_cam"][:, 0]
    elif arrays == "category":
        good["category"] = good["category"][1:]
    elif arrays == "names":
        good["categories"] = np.array('["mug", "can", "box"]')
        good["category"] = good["category"] + 1
    else:
        good = arrays
    np.savez(path, **good)
    with pytest.raises(ValueError, match=message) as err:
        read_category_views(path)
    assert "\n" not in str(err.value) and str(path) in str(err.value)
    (tmp_path / "text.npz").write_text("not views")
    with pytest.raises(ValueError, match="not a category-view file"):
        read_category_views(tmp_path / "text.npz")
    with pytest.raises(FileNotFoundError, match="category views not found"):
        read_category_views(tmp_path / "missing.npz")


def test_training_with_views_mixed_in_changes_the_head_and_is_seeded(
    tmp_path, synthetic_splits, tiny_estimator, synthetic_objects
):
    train, val = synthetic_splits
    assert tiny_estimator.categories == CATEGORIES
    views = str(_views(synthetic_objects).write(tmp_path / "views.npz"))
    heads, summaries = {}, {}
    for name, path in (("plain", None), ("views", views), ("again", views)):
        ckpt = tmp_path / name
        save_checkpoint(ckpt, model=tiny_estimator.model, meta=tiny_estimator.meta)
        cfg = TrainCategoryConfig(
            checkpoint=str(ckpt), train_dir=str(train), val_dir=str(val), steps=40, batch=32,
            stats_batches=2, hidden=(16,), outliers=None, views=path, view_fraction=0.25,
            view_calibration=0.25, num_threads=1, progress=False,
        )  # fmt: skip
        summaries[name] = run(cfg)
        heads[name] = category_head_paths(ckpt)[0].read_bytes()
    assert heads["views"] == heads["again"]
    assert summaries["views"]["calibration"] == summaries["again"]["calibration"]
    assert heads["views"] != heads["plain"]
    assert summaries["views"]["calibration"] != summaries["plain"]["calibration"]
    counts = summaries["views"]["category_views"]
    assert counts == {"trained": 36, "calibration": 12, "per_batch": 8}
    assert summaries["plain"]["category_views"]["trained"] == 0
    # The held-apart views join the validation fit half in the calibration.
    assert summaries["views"]["fit_objects"] == summaries["plain"]["fit_objects"] + 12
    with pytest.raises(ValueError, match="view_fraction must be in"):
        TrainCategoryConfig(view_fraction=1.0)
