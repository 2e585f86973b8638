"""eval-pose's unit of work: one block of one column's objects, estimated together.

A column's objects are cut into fixed blocks of ``batch_size`` consecutive indices from 0;
the learned sampler draws for a block jointly, seeded by the block's first index, so a
block is always estimated whole and its result depends on nothing else. ``Block`` carries
everything that decides it (the estimator's settings and the block's points), so
``estimate_block`` can run in a worker that shares no disk with the driver: a Ray actor of
``flowgrasp eval-pose --backend ray`` (``run_on_ray``), which keeps each estimator it loads
for the blocks that follow. Scoring stays with the driver, which holds the truth.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
import torch
from tqdm import tqdm

from flowgrasp.pipeline import _load_estimator
from perception.device import resolve_device
from perception.fusion import FusionConfig


@dataclass(frozen=True)
class Block:
    """One block of one column: its estimator's settings and its objects' points."""

    column: str
    kind: str
    """'rfm' (the learned estimator of ``checkpoint``) or 'icp'."""
    checkpoint: str
    device_name: str
    """Where its networks run (``perception.device.DeviceName``)."""
    num_candidates: int
    fusion: str
    refine_boxes: bool
    steps: int
    seed: int
    """The learned sampler's seed: the run's seed + the block's first index."""
    indices: tuple[int, ...]
    """The block's object indices in the set, consecutive."""
    points_cam: tuple[np.ndarray, ...]
    """Each object's (N, 3) observed points, metres, camera frame, as the set stores them."""
    categories: tuple[str, ...]


@dataclass(frozen=True)
class BlockEstimates:
    """What a block's estimate returns to the driver."""

    indices: tuple[int, ...]
    """The block's object indices."""
    T_cam_obj: np.ndarray
    """(B, 4, 4) each object's fused pose, camera frame, float64."""
    size: np.ndarray
    """(B, 3) each object's estimated extents, metres."""
    ms: float
    """Wall time of the block's estimate per object, milliseconds."""

    def of(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Object ``i``'s (4, 4) pose and (3,) size."""
        j = self.indices.index(i)
        return self.T_cam_obj[j], self.size[j]


def blocks(
    column, data: dict, count: int, done: set[int], cfg
) -> Iterator[tuple[Block, list[int]]]:
    """The blocks of ``column`` (a ``flowgrasp.eval.eval_pose.Column``; ``cfg``, the run's
    ``EvalPoseConfig``) over the objects below ``count`` that hold an object not ``done``,
    each with those missing indices."""
    total = len(data["category"])
    for start in range(0, count, cfg.batch_size):
        indices = tuple(range(start, min(start + cfg.batch_size, total)))
        missing = [i for i in indices if i not in done]
        if not missing:
            continue
        block = Block(
            column=column.name,
            kind=column.kind,
            checkpoint=column.checkpoint,
            device_name=cfg.device,
            num_candidates=column.num_candidates,
            fusion=column.fusion,
            refine_boxes=column.refine_boxes,
            steps=cfg.steps,
            seed=cfg.seed + start,
            indices=indices,
            points_cam=tuple(data["points_cam"][i] for i in indices),
            categories=tuple(str(data["category_name"][i]) for i in indices),
        )
        yield block, missing


def estimate(estimator, block: Block) -> BlockEstimates:
    """``block`` estimated with ``estimator`` (loaded for its kind and checkpoint)."""
    points = [p.astype(np.float64) for p in block.points_cam]
    kwargs = {}
    if block.kind == "rfm":
        kwargs["generator"] = torch.Generator().manual_seed(block.seed)
        kwargs["fusion"] = FusionConfig(method=block.fusion, refine_boxes=block.refine_boxes)
        kwargs["steps"] = block.steps
    tick = time.perf_counter()
    estimates = estimator.estimate_batch(
        points, list(block.categories), num_candidates=block.num_candidates, **kwargs
    )
    ms = 1e3 * (time.perf_counter() - tick) / len(block.indices)
    return BlockEstimates(
        indices=block.indices,
        T_cam_obj=np.stack([e.T_cam_obj for e in estimates]),
        size=np.stack([e.size for e in estimates]),
        ms=ms,
    )


_estimators: dict[tuple[str, str, str], object] = {}
"""Per worker: the estimators loaded so far, by (kind, checkpoint, device)."""


def estimate_block(block: Block) -> BlockEstimates:
    """A pool's job: ``block`` estimated with its worker's estimator, loaded on first use."""
    key = (block.kind, block.checkpoint, block.device_name)
    if key not in _estimators:
        device = resolve_device(block.device_name)
        _estimators[key] = _load_estimator(block.kind, block.checkpoint, device=device)
    return estimate(_estimators[key], block)


def run_on_ray(
    jobs: list[tuple[Block, list[int]]],
    write: Callable[[Block, int, BlockEstimates], None],
    *,
    address: str | None,
    workers: int | None,
) -> None:
    """Estimate every block of ``jobs`` on Ray actors (``workers``; None: one per CPU of the
    cluster at ``address``) and ``write(block, i, estimates)`` each missing object ``i`` as
    its block comes back, in the order blocks finish. A block that fails is reported once
    the others are done, in one ValueError (the records written stay, a rerun resumes)."""
    from flowgrasp.eval.ray_pool import RayPool, cluster_cpus, session

    if not jobs:
        return
    failed = []
    with session(address):
        count = workers or cluster_cpus()
        bar = tqdm(total=sum(len(m) for _, m in jobs), desc="eval-pose (ray)", unit="obj")
        with RayPool(estimate_block, workers=min(count, len(jobs)), describe=_describe) as pool:
            for result in pool.imap([block for block, _ in jobs]):
                block, missing = jobs[result.index]
                if not result.ok:
                    failed.append(f"{_describe(block)}: {result.error}")
                    continue
                for i in missing:
                    write(block, i, result.value)
                bar.update(len(missing))
        bar.close()
    if failed:
        raise ValueError(
            f"{len(failed)} of {len(jobs)} blocks failed (first: {failed[0]}); the other "
            "records are saved and a rerun estimates only what is missing"
        )


def _describe(block: Block) -> str:
    return f"{block.column} objects {block.indices[0]}-{block.indices[-1]}"
