"""The category head's training views (``flowgrasp.category_views``): on a seeded
realistic-camera frame, every view is a segmented instance whose label is the category of
the body its mask matches (IoU >= 0.5, each body once), with the instance's own points."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from envs.heldout import HELDOUT_FIRST_SEED
from flowgrasp.category_views import (
    MIN_IOU,
    CategoryViewsConfig,
    frame_views,
    render_category_views,
    scene_kind,
)
from flowgrasp.pipeline import Pipeline, PipelineConfig
from perception.category.views import read_category_views
from perception.frame import MIN_POINTS

SEED = 700_002
"""A development pile frame: crowded, so some instances match no body."""


@pytest.fixture(scope="module")
def pipeline():
    torch.set_num_threads(1)
    pipeline = Pipeline(PipelineConfig(perception="predicted", camera="realistic"))
    yield pipeline
    if pipeline.scene is not None:
        pipeline.scene.close()


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return np.count_nonzero(a & b) / max(np.count_nonzero(a | b), 1)


def test_each_view_is_labelled_by_the_body_its_mask_matches(pipeline):
    cfg = CategoryViewsConfig(segmenters=("creases",))
    assert scene_kind(SEED) == "pile"
    views = frame_views(pipeline, cfg, SEED)
    scene = pipeline.scene
    assert len(views) >= 3
    seg, labels = views[0]["seg"], views[0]["labels"]
    bodies = [o.body_id for o in scene.objects]
    assert len({v["body_id"] for v in views}) == len(views)  # each body matched once
    for v in views:
        instance = labels == v["label"]
        ious = {b: _iou(instance, seg == b) for b in bodies}
        assert max(ious, key=ious.get) == v["body_id"]
        assert ious[v["body_id"]] >= MIN_IOU and v["iou"] == pytest.approx(ious[v["body_id"]])
        assert v["category"] == scene.object(v["body_id"]).category
        assert v["mask"].sum() >= MIN_POINTS and not (v["mask"] & ~instance).any()
        assert v["points_cam"].shape == (cfg.num_points, 3)
    # An instance left out matches no body (or has too few points for the head).
    kept = {v["label"] for v in views}
    for label in set(np.unique(labels).tolist()) - kept - {0}:
        instance = labels == label
        best = max(_iou(instance, seg == b) for b in bodies)
        assert best < MIN_IOU or instance.sum() < MIN_POINTS
    # Seeded: the same frame gives the same views (the simulator's body ids aside).
    again = frame_views(pipeline, cfg, SEED)
    assert [v["category"] for v in again] == [v["category"] for v in views]
    for a, b in zip(again, views):
        np.testing.assert_array_equal(a["points_cam"], b["points_cam"])


def test_the_views_are_the_instances_own_points(pipeline):
    cfg = CategoryViewsConfig(segmenters=("creases",))
    views = frame_views(pipeline, cfg, SEED)
    K = pipeline.intrinsics.K
    for v in views:
        # Each point projects back onto a pixel of the instance's mask (the points are
        # its pixels deprojected, as the head's run-time caller gives them).
        x, y, z = v["points_cam"].astype(np.float64).T
        u = np.rint(K[0, 0] * x / z + K[0, 2]).astype(int)
        r = np.rint(K[1, 1] * y / z + K[1, 2]).astype(int)
        assert (z > 0).all() and v["mask"][r, u].all()
        assert len(np.unique(np.column_stack([u, r]), axis=0)) >= min(v["mask"].sum(), 32)


def test_the_file_holds_the_views_and_refuses_held_out_seeds(tmp_path):
    cfg = CategoryViewsConfig(frames=1, seed0=SEED, segmenters=("creases",))
    views = render_category_views(tmp_path / "v.npz", cfg, progress=False)
    read = read_category_views(tmp_path / "v.npz")
    assert len(read) == len(views) >= 3
    assert set(read.frame_seed.tolist()) == {SEED} and read.kinds[read.kind[0]] == "pile"
    assert read.settings["segmenters"] == ["creases"]
    with pytest.raises(ValueError, match="development seeds only"):
        CategoryViewsConfig(seed0=HELDOUT_FIRST_SEED - 10, frames=20)
