"""``flowgrasp train-boundary``: render the training frames if need be, then train.

Perception renders nothing, so the composition lives here: the frames the boundary network
(``perception.frames.boundary``) learns from are rendered by the pick's own pipeline in the
realistic camera (patterns, light, white balance, colour and depth noise), of development
seeds from a stream of their own (:data:`FRAME_SEED0` on: no evaluation, tuning or test
draws them), a mix of the scene kinds the pick meets plus the touching pairs. The truth
(which object each pixel shows) comes from the simulator's seg buffer; it is the training
target only, never an input.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from envs.heldout import HELDOUT_FIRST_SEED
from envs.touching import touching_pairs
from flowgrasp.pipeline import Pipeline, PipelineConfig, scene_instances
from perception.frames import boundary
from perception.frames.boundary import BoundaryFrames, TrainBoundaryConfig

__all__ = ["FRAME_SEED0", "KINDS", "TrainBoundaryConfig", "render_frames", "run"]

FRAME_SEED0 = 600_000
"""The first episode seed of the training frames (development range, below the held-out
seeds, far above every seed the evaluations, tuning and tests use)."""
KINDS = (("clutter", 0.3), ("packed", 0.25), ("pile", 0.2), ("touching", 0.25))
"""The scene kinds of the training frames and their shares."""
assert FRAME_SEED0 + 100_000 < HELDOUT_FIRST_SEED


def _kind(seed: int) -> str:
    u = np.random.default_rng([seed, 41]).random()
    edges = np.cumsum([share for _, share in KINDS])
    return KINDS[int(np.searchsorted(edges, u, side="right"))][0]


def render_frames(path: Path, frames: int, *, seed0: int = FRAME_SEED0) -> BoundaryFrames:
    """Render ``frames`` frames of seeds ``seed0 ..`` and write them to ``path`` (npz)."""
    pipeline = Pipeline(PipelineConfig(perception="predicted", camera="realistic"))
    out = BoundaryFrames.empty()
    try:
        for seed in tqdm(range(seed0, seed0 + frames), desc="boundary frames", unit="frame"):
            kind = _kind(seed)
            rng = np.random.default_rng([seed, 43])
            if kind == "touching":
                scene = pipeline.new_scene(seed, kind="single", instances=[])
                instances = scene_instances(seed, kind="clutter", num_objects=4, category=None)
                touching_pairs(scene, instances, rng)
            else:
                objects = int(rng.integers(4, 9))
                scene = pipeline.new_scene(seed, kind=kind, num_objects=objects)
            rgbd = pipeline.observe(scene, pipeline.camera_pose(seed, 0), rng)
            truth = np.zeros(rgbd.seg.shape, np.int32)
            for k, obj in enumerate(scene.objects, start=1):
                truth[rgbd.seg == obj.body_id] = k
            out.add(rgbd.rgb, rgbd.depth, rgbd.intrinsics.K, truth)
    finally:
        if pipeline.scene is not None:
            pipeline.scene.close()
    out.write(path)
    return out


def run(cfg: TrainBoundaryConfig) -> dict:
    """Renders the frames when their file is missing, trains; returns the summary."""
    path = Path(cfg.frames_path)
    tick = time.perf_counter()
    if not path.is_file():
        render_frames(path, cfg.frames)
    render_s = time.perf_counter() - tick
    summary = boundary.train(cfg, BoundaryFrames.read(path))
    summary["render_s"] = render_s
    return summary
