"""eval-pose's unit of work: one block of one column's objects, estimated together.

A column's objects are cut into fixed blocks of ``batch_size`` consecutive indices from 0;
the learned sampler draws for a block jointly, seeded by the block's first index, so a
block is always estimated whole and its result depends on nothing else. ``Block`` carries
everything that decides it (the estimator's settings and the block's points), so
``estimate_block`` can run in a worker that shares no disk with the driver: a Ray actor of
``flowgrasp eval-pose --backend ray`` (``run_on_ray``), which keeps each estimator it loads
for the blocks that follow. The block also carries its objects' truth, so the worker scores
them too and sends back their records: the driver only writes them (scoring an object
costs about a quarter of estimating it, enough to make a driver that scored the bottleneck
of four actors).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
import torch
from tqdm import tqdm

from flowgrasp.eval.ray_pool import RayPool, cluster_cpus, session
from flowgrasp.pipeline import _load_estimator
from perception.device import resolve_device
from perception.evaluation.metrics import score_object
from perception.fusion import FusionConfig
from perception.symmetry import Symmetry


@dataclass(frozen=True)
class Block:
    """One block of one column: its estimator's settings, its objects' points and their
    truth."""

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
    T_cam_obj_true: tuple[np.ndarray, ...]
    """Each object's (4, 4) true pose, camera frame, as the set stores it."""
    size_true: tuple[np.ndarray, ...]
    """Each object's (3,) true extents, metres."""
    symmetries: tuple[Symmetry, ...]
    """Each object's own symmetry group, which it is scored with."""
    nocs_mug_convention: bool


@dataclass(frozen=True)
class BlockEstimates:
    """A block's estimate, before it is scored."""

    T_cam_obj: np.ndarray
    """(B, 4, 4) each object's fused pose, camera frame, float64."""
    size: np.ndarray
    """(B, 3) each object's estimated extents, metres."""
    ms: float
    """Wall time of the block's estimate per object, milliseconds."""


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
            T_cam_obj_true=tuple(data["T_cam_obj"][i] for i in indices),
            size_true=tuple(data["size"][i] for i in indices),
            symmetries=tuple(data["groups"][int(data["symmetry"][i])] for i in indices),
            nocs_mug_convention=cfg.nocs_mug_convention,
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
        T_cam_obj=np.stack([e.T_cam_obj for e in estimates]),
        size=np.stack([e.size for e in estimates]),
        ms=ms,
    )


_estimators: dict[tuple[str, str, str], object] = {}
"""Per worker: the estimators loaded so far, by (kind, checkpoint, device)."""


def estimate_block(block: Block) -> list[dict]:
    """A pool's job: the records of ``block`` (``score``), estimated with its worker's
    estimator, loaded on first use."""
    key = (block.kind, block.checkpoint, block.device_name)
    if key not in _estimators:
        device = resolve_device(block.device_name)
        _estimators[key] = _load_estimator(block.kind, block.checkpoint, device=device)
    return score(block, estimate(_estimators[key], block))


def score(block: Block, estimates: BlockEstimates) -> list[dict]:
    """The record of every object of ``block``, in order: its estimate, scored against
    its truth (``perception.evaluation.metrics.score_object``)."""
    return [_record(block, j, estimates) for j in range(len(block.indices))]


def _record(block: Block, j: int, estimates: BlockEstimates) -> dict:
    T_pred, size_pred = estimates.T_cam_obj[j], estimates.size[j]
    T_true = block.T_cam_obj_true[j].astype(np.float64)
    size_true = block.size_true[j].astype(np.float64)
    category = block.categories[j]
    handle = True
    if category == "mug":
        T_obj_cam = np.linalg.inv(T_true)
        pts = block.points_cam[j] @ T_obj_cam[:3, :3].T + T_obj_cam[:3, 3]
        handle = _handle_visible(pts, size_true)
    result = score_object(
        category=category,
        T_cam_obj_true=T_true,
        size_true=size_true,
        T_cam_obj_pred=T_pred,
        size_pred=size_pred,
        symmetry=block.symmetries[j],
        handle_visible=handle,
        nocs_mug_convention=block.nocs_mug_convention,
    )
    return {
        "column": block.column,
        "index": block.indices[j],
        "ms": estimates.ms,
        "num_candidates": block.num_candidates,
        "steps": block.steps,
        "handle_visible": handle,
        # The prediction itself, so that the metrics can be recomputed from the records.
        "T_cam_obj_pred": np.round(T_pred, 7).tolist(),
        "size_pred": np.round(size_pred, 7).tolist(),
        **result.to_dict(),
    }


def _handle_visible(points_obj: np.ndarray, size: np.ndarray) -> bool:
    """A mug's handle is seen when points lie beyond its body (body diameter = y extent)."""
    body_end = -0.5 * size[0] + size[1]
    return int((points_obj[:, 0] > body_end + 0.004).sum()) >= 10


def run_on_ray(
    jobs: list[tuple[Block, list[int]]],
    write: Callable[[dict], None],
    *,
    address: str | None,
    workers: int | None,
) -> None:
    """Estimate and score every block of ``jobs`` on Ray actors (``workers``; None: one per
    CPU of the cluster at ``address``) and ``write`` the record of each missing object as
    its block comes back, in the order blocks finish. A block that fails is reported once
    the others are done, in one ValueError (the records written stay, a rerun resumes)."""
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
                for record in result.value:
                    if record["index"] in missing:
                        write(record)
                bar.update(len(missing))
        bar.close()
    if failed:
        raise ValueError(
            f"{len(failed)} of {len(jobs)} blocks failed (first: {failed[0]}); the other "
            "records are saved and a rerun estimates only what is missing"
        )


def _describe(block: Block) -> str:
    return f"{block.column} objects {block.indices[0]}-{block.indices[-1]}"
