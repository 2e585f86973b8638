"""Training views for the category head, cut out by the pipeline's own segmenters.

The category head learns from objects cut out by their true masks, but at run time it is
given what a segmenter found in a realistic camera's frame, whose mask edges differ. This
module renders such frames and keeps the instances as the run-time pipeline gives them to
the head: the pick's own pipeline (``flowgrasp.pipeline``) renders each frame in the
realistic camera from the pick's first viewpoint, the robot's pixels are filtered out as
``PredictedPerception`` does, each segmenter runs at its run-time settings and each
instance's points come from ``perception.frame.instance_points``, the function the head's
run-time caller uses.

The simulator's truth is the label only, never an input: an instance is kept when its
mask matches a scene body with IoU >= 0.5 (``flowgrasp.eval.truth.match_bodies``, the
matching ``flowgrasp eval-perception`` scores the category of) and has enough points for the
head to be asked (``perception.frame.MIN_POINTS``); it is labelled with that body's
category. Instances that match no body (a merge of two, a fragment, a piece of table) are
left out, as the evaluation leaves them out of the category accuracy.

Frames are of development seeds from :data:`VIEW_SEED0` on (never a held-out seed; the
development evaluations of the head use seeds from 800,000), the scene kinds mixed as
:data:`KINDS` says.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from envs.heldout import HELDOUT_FIRST_SEED
from envs.placement import MAX_OBJECTS
from flowgrasp.eval.truth import match_bodies
from flowgrasp.perceivers import camera_frame, robot_pixels
from flowgrasp.pipeline import Pipeline, PipelineConfig
from perception.category.views import CategoryViews
from perception.frame import MIN_POINTS, instance_points
from perception.frames.segmentation import GROUPINGS, Grouping, SegmentationConfig

__all__ = [
    "KINDS",
    "VIEW_SEED0",
    "CategoryViewsConfig",
    "frame_views",
    "render_category_views",
    "scene_kind",
]

VIEW_SEED0 = 700_000
"""The first episode seed of the training views (development range, clear of the boundary
network's frames at 600,000 and of the evaluations' development seeds)."""
KINDS = (("single", 0.15), ("clutter", 0.3), ("packed", 0.25), ("pile", 0.3))
"""The scene kinds of the frames and their shares (the crowded ones, where the masks are
worst, weighted up)."""
MIN_IOU = 0.5
"""Mask IoU with a body for an instance to be labelled with it."""
assert VIEW_SEED0 + 100_000 < HELDOUT_FIRST_SEED


@dataclass(frozen=True)
class CategoryViewsConfig:
    """What ``render_category_views`` renders."""

    frames: int = 400
    """Frames (scenes) to render (400: about 5,000 views, 7 min on one core)."""
    seed0: int = VIEW_SEED0
    """Frame k is the scene of episode seed ``seed0 + k`` (development seeds only)."""
    segmenters: tuple[Grouping, ...] = ("creases", "votes", "boundary")
    """The groupings each frame is segmented by (``SegmentationConfig.grouping``), each
    instance of each kept as a view: the run-time default and its options."""
    num_points: int = 1024
    """P: points stored per view."""
    min_objects: int = 4
    """Fewest objects of a multi-object frame."""
    max_objects: int = 8
    """Most objects of a multi-object frame."""

    def __post_init__(self) -> None:
        if self.frames < 1 or self.num_points < 1:
            raise ValueError("frames and num_points must be at least 1")
        if self.seed0 < 0 or self.seed0 + self.frames > HELDOUT_FIRST_SEED:
            raise ValueError(
                f"training views are of development seeds only (below {HELDOUT_FIRST_SEED}), "
                f"got {self.seed0} .. {self.seed0 + self.frames - 1}"
            )
        unknown = [g for g in self.segmenters if g not in GROUPINGS]
        if not self.segmenters or unknown:
            raise ValueError(f"segmenters must be some of {GROUPINGS}, got {self.segmenters}")
        if not 2 <= self.min_objects <= self.max_objects <= MAX_OBJECTS:
            raise ValueError(f"need 2 <= min_objects <= max_objects <= {MAX_OBJECTS}")


def scene_kind(seed: int) -> str:
    """The scene kind of frame ``seed`` (shares as :data:`KINDS`)."""
    u = np.random.default_rng([seed, 61]).random()
    edges = np.cumsum([share for _, share in KINDS])
    return KINDS[min(int(np.searchsorted(edges, u, side="right")), len(KINDS) - 1)][0]


def frame_views(pipeline: Pipeline, cfg: CategoryViewsConfig, seed: int) -> list[dict]:
    """The labelled views of frame ``seed``: one dict per kept instance and segmenter, with
    ``points_cam`` (P, 3) float32 metres, ``category`` (the body's), ``body_id``,
    ``segmenter``, ``kind``, ``iou``, ``label`` with ``labels`` (the instance's label in the
    segmenter's (H, W) labels), ``mask`` ((H, W) bool, its pixels with valid depth) and
    ``seg`` (the frame's (H, W) true body ids, for checking the label)."""
    kind = scene_kind(seed)
    rng = np.random.default_rng([seed, 67])
    objects = int(rng.integers(cfg.min_objects, cfg.max_objects + 1))
    scene = pipeline.new_scene(seed, kind=kind, num_objects=objects)
    rgbd = pipeline.observe(scene, pipeline.camera_pose(seed, 0), rng)
    frame, ignore = camera_frame(rgbd), robot_pixels(rgbd, scene)
    bodies = [o.body_id for o in scene.objects]
    out = []
    for grouping in cfg.segmenters:
        seg, instances = instance_points(
            frame, ignore=ignore, config=SegmentationConfig(grouping=grouping)
        )
        matched = match_bodies(seg.labels, rgbd.seg, bodies, min_iou=MIN_IOU)
        for label, mask, points in instances:
            body = matched.get(label)
            if body is None or len(points) < MIN_POINTS:
                continue
            union = np.count_nonzero((seg.labels == label) | (rgbd.seg == body))
            inter = np.count_nonzero((seg.labels == label) & (rgbd.seg == body))
            # The estimator's subsampling: without replacement, repeating when too few.
            pick = rng.permutation(len(points))[: cfg.num_points]
            if len(pick) < cfg.num_points:
                pick = rng.integers(len(points), size=cfg.num_points)
            out.append(
                {
                    "points_cam": points[pick].astype(np.float32),
                    "category": scene.object(body).category,
                    "body_id": body,
                    "segmenter": grouping,
                    "kind": kind,
                    "iou": inter / union,
                    "label": label,
                    "labels": seg.labels,
                    "mask": mask,
                    "seg": rgbd.seg,
                }
            )
    return out


def render_category_views(
    path: str | Path, cfg: CategoryViewsConfig | None = None, *, progress: bool = True
) -> CategoryViews:
    """Renders the views of ``cfg``'s frames and writes them to ``path`` (npz)."""
    from envs.categories import CATEGORY_NAMES

    cfg = cfg or CategoryViewsConfig()
    pipeline = Pipeline(PipelineConfig(perception="predicted", camera="realistic"))
    kinds = tuple(k for k, _ in KINDS)
    rows: list[tuple] = []
    seeds = range(cfg.seed0, cfg.seed0 + cfg.frames)
    try:
        for seed in tqdm(seeds, desc="category views", unit="frame", disable=not progress):
            for v in frame_views(pipeline, cfg, seed):
                rows.append(
                    (
                        v["points_cam"],
                        CATEGORY_NAMES.index(v["category"]),
                        seed,
                        cfg.segmenters.index(v["segmenter"]),
                        kinds.index(v["kind"]),
                        v["iou"],
                    )
                )
    finally:
        if pipeline.scene is not None:
            pipeline.scene.close()
    columns = list(zip(*rows)) if rows else [np.zeros((0, cfg.num_points, 3))] + [[]] * 5
    views = CategoryViews(
        points_cam=np.asarray(np.stack(columns[0]) if rows else columns[0], np.float32),
        category=np.asarray(columns[1], np.int64),
        frame_seed=np.asarray(columns[2], np.int64),
        segmenter=np.asarray(columns[3], np.int64),
        kind=np.asarray(columns[4], np.int64),
        iou=np.asarray(columns[5], np.float32),
        categories=tuple(CATEGORY_NAMES),
        segmenters=tuple(cfg.segmenters),
        kinds=kinds,
        settings={**asdict(cfg), "camera": "realistic", "min_iou": MIN_IOU},
    )
    views.write(path)
    return views
