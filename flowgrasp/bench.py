"""`flowgrasp bench`: latency of the estimator and of grasp planning on this machine.

Medians of repeated runs, measured side by side in one process:
- ``estimate`` of one object for 10 / 30 / 50 / 100 candidates (likelihood and fusion
  included), and a batch of 5 objects;
- likelihood modes at 50 candidates (none / Hutchinson / exact), to show what each costs;
- tracking one and five objects a frame (``PoseEstimator.track_batch``) beside estimation
  from noise at the tracker's budget and at the default one;
- perception of a rendered 5-object frame: segmentation, categories and poses (the
  predicted perception, target <= 100 ms);
- perception + planning of one object on rendered test scenes (the pick's hot path).
Writes JSON and a markdown table.
"""

from __future__ import annotations

import json
import statistics
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flowgrasp.options import DeviceOptions, check_output_file
from flowgrasp.pipeline import DEFAULT_CHECKPOINT, Pipeline, PipelineConfig, TargetSearch
from grasping.plan_types import GraspPlan
from grasping.planners import ITERATIVE, planner_class


@dataclass(frozen=True)
class BenchConfig(DeviceOptions):
    """Options of `flowgrasp bench` (``--device``: where the estimator measurements run; the
    pipeline's perception and planning run on the CPU, as a pick's do)."""

    checkpoint: Path = DEFAULT_CHECKPOINT
    """Checkpoint of the estimator."""
    repeats: int = 20
    """Timed repetitions of each estimator measurement (after warm-up)."""
    threads: int = 2
    """Torch threads for the estimator."""
    scenes: int = 10
    """Rendered single-object scenes timed through perception + planning, and rendered
    5-object scenes timed through the frame's perception (the first of each untimed)."""
    planner: str = "robust"
    """Planner of the perception + planning measurement."""
    json: Path = Path("runs/bench/bench.json")
    """Where to write the figures (a .md table beside it)."""

    def __post_init__(self) -> None:
        # Checked here, not after minutes of timing: a median of nothing, 0 threads or an
        # unknown planner would only fail at the end.
        if self.repeats < 1 or self.threads < 1:
            raise ValueError(
                f"repeats and threads must be >= 1, got {self.repeats}, {self.threads}"
            )
        if self.scenes < 2:
            raise ValueError(f"scenes must be >= 2 (the first one warms up), got {self.scenes}")
        planner_class(self.planner)  # an unknown name fails here
        if Path(self.json).is_dir():
            raise ValueError(f"json {self.json} is a directory; give a file name")
        check_output_file(self.json, flag="--json")


def _pipeline_latency(cfg: BenchConfig, planner: str) -> dict:
    """Median perception, estimate, plan and perceive + plan of one object over
    ``cfg.scenes`` single-object scenes (the first untimed), and how many of the timed plans
    found a grasp ('planned'): a failed plan returns early, so its time is not that of a
    grasp."""
    pipeline = Pipeline(PipelineConfig(checkpoint=cfg.checkpoint, planner=planner))
    est, perceive, plan, total, planned = [], [], [], [], 0
    stages: dict[str, list[float]] = {stage: [] for stage in PLAN_STAGES}
    for k in range(cfg.scenes):
        seed = 10_000 + k
        scene = pipeline.new_scene(seed, kind="single")
        rng = np.random.default_rng(seed)
        perceived = pipeline.perceive(scene, pipeline.camera_pose(seed, 0), rng)
        if not perceived.estimates:
            continue
        instance = next(iter(perceived.estimates))
        tick = time.perf_counter()
        result = pipeline.plan(scene, perceived, instance, rng)
        plan_ms = 1e3 * (time.perf_counter() - tick)
        if k == 0:  # the first call pays for lazy set-up (kinematics chain, caches)
            continue
        planned += isinstance(result, GraspPlan)
        if isinstance(result, GraspPlan):  # a failure returns early: not a plan's stages
            for stage in PLAN_STAGES:
                stages[stage].append(result.timing_ms.get(stage, 0.0))
        est.append(perceived.timing_ms["estimate"])
        perceive.append(perceived.timing_ms["perceive"])
        plan.append(plan_ms)
        total.append(perceived.timing_ms["perceive"] + plan_ms)
    return {
        "estimate_ms": statistics.median(est),
        "perceive_ms": statistics.median(perceive),
        "plan_ms": statistics.median(plan),
        "perceive_plus_plan_ms": statistics.median(total),
        "scenes": len(total),
        "planned": planned,
        "plan_stages_ms": {k: statistics.median(v) for k, v in stages.items() if v},
        "planner": planner,
        "perception": "predicted",
    }


def _scene_latency(cfg: BenchConfig, planner: str) -> dict:
    """A pick's standstill in a 5-object clutter scene: the frame's perception and the
    search for its first target (``TargetSearch``, what ``Pipeline.attempt`` does before it
    moves: the iterative planner plans every object), medians over ``cfg.scenes`` scenes
    (the first untimed)."""
    pipeline = Pipeline(PipelineConfig(checkpoint=cfg.checkpoint, planner=planner))
    total, per_object, objects, plannable = [], [], [], []
    for k in range(cfg.scenes):
        seed = 30_000 + k
        scene = pipeline.new_scene(seed, kind="clutter", num_objects=5)
        rng = np.random.default_rng(seed)
        perceived = pipeline.perceive(scene, pipeline.camera_pose(seed, 0), rng)
        search = TargetSearch(pipeline, scene, perceived, rng)
        tick = time.perf_counter()
        first = next(iter(search), None)
        plan_ms = 1e3 * (time.perf_counter() - tick)
        if k == 0 or first is None:
            continue
        total.append(perceived.timing_ms["perceive"] + plan_ms)
        per_object.append(search.plan_ms)
        objects.append(len(search.plans))
        plannable.append(len(search.objects))
    return {
        "perceive_plus_plan_ms": statistics.median(total),
        "plan_per_object_ms": statistics.median(per_object),
        "objects_planned_median": statistics.median(objects),
        "objects_plannable_median": statistics.median(plannable),
        "scenes": len(total),
        "planner": planner,
    }


FRAME_STAGES = ("segment", "classify", "estimate", "perceive")
PLAN_STAGES = (
    "prior",
    "samples",
    "robustness",
    "sweep",
    "ik_pregrasp",
    "ik_approach",
    "fk_check",
    "ik_lift",
)
"""The planner's stages (``GraspPlan.timing_ms``), in the order they run."""


def _frame_perception(cfg: BenchConfig) -> dict:
    """Medians of each stage of the predicted perception of a rendered 5-object frame
    (segmentation, categories, poses; 'perceive' is their sum with the deprojection), over
    ``cfg.scenes`` clutter scenes, the first untimed; and the instances found per frame."""
    import torch

    from perception.frames.segmentation import GROUPINGS, SegmentationConfig, segment

    pipeline = Pipeline(PipelineConfig(checkpoint=cfg.checkpoint))
    times: dict[str, list[float]] = {s: [] for s in FRAME_STAGES}
    by_grouping: dict[str, list[float]] = {g: [] for g in GROUPINGS}
    found = []
    for k in range(cfg.scenes):
        seed = 20_000 + k
        scene = pipeline.new_scene(seed, kind="clutter", num_objects=5)
        rng = np.random.default_rng(seed)
        rgbd = pipeline.observe(scene, pipeline.camera_pose(seed, 0), rng)
        generator = torch.Generator().manual_seed(int(rng.integers(2**31)))
        perceived = pipeline.perceive_frame(scene, rgbd, generator)
        # Every grouping on the same frame, the first scene warming each up (the boundary
        # network's weights load on first use).
        for grouping in GROUPINGS:
            tick = time.perf_counter()
            segment(
                rgbd.rgb,
                rgbd.depth,
                rgbd.intrinsics.K,
                T_world_cam=rgbd.T_world_cam,
                ignore=perceived.found.ignore,
                config=SegmentationConfig(grouping=grouping),
            )
            by_grouping[grouping].append(1e3 * (time.perf_counter() - tick))
        if k == 0:
            by_grouping = {g: [] for g in GROUPINGS}
            continue
        for stage in FRAME_STAGES:
            times[stage].append(perceived.timing_ms[stage])
        found.append(len(perceived.objects))
    return {
        "perception": "predicted",
        **{f"{s}_ms": statistics.median(v) for s, v in times.items()},
        "segment_by_grouping_ms": {g: statistics.median(v) for g, v in by_grouping.items()},
        "frames": len(found),
        "objects_placed": 5,
        "instances_found_median": statistics.median(found),
    }


def run(cfg: BenchConfig) -> int:
    from perception.device import resolve_device
    from perception.estimator import PoseEstimator
    from perception.evaluation.latency import bench_estimator, bench_tracking

    estimator = PoseEstimator.from_checkpoint(cfg.checkpoint, device=resolve_device(cfg.device))
    common = {"num_threads": cfg.threads, "repeats": cfg.repeats}
    main = bench_estimator(estimator, **common)
    by_mode = {
        mode: bench_estimator(estimator, candidates=(50,), likelihood=mode, **common)
        for mode in ("none", "hutchinson", "exact")
    }
    modes = {mode: r["single_ms"][50] for mode, r in by_mode.items()}
    tracking = bench_tracking(estimator, **common)
    previous = f"{cfg.planner}@{ITERATIVE}"
    pipeline = _pipeline_latency(cfg, cfg.planner)
    pipeline_previous = _pipeline_latency(cfg, previous)
    scene = _scene_latency(cfg, cfg.planner)
    scene_previous = _scene_latency(cfg, previous)
    frame = _frame_perception(cfg)
    result = {
        "estimator_device": str(estimator.device),
        "frame_perception": frame,
        "estimator": main,
        "likelihood_50_ms": modes,
        "likelihood_50_output": {mode: r["single_output"][50] for mode, r in by_mode.items()},
        "tracking": tracking,
        "pipeline": pipeline,
        "pipeline_iterative": pipeline_previous,
        "scene": scene,
        "scene_iterative": scene_previous,
    }
    cfg.json.parent.mkdir(parents=True, exist_ok=True)
    cfg.json.write_text(json.dumps(result, indent=2))
    lines = [
        "| measurement | median ms |",
        "|---|---|",
        *(
            f"| estimate, 1 object, {m} candidates | {ms:.1f} |"
            for m, ms in main["single_ms"].items()
        ),
        f"| estimate_batch, {main['batch_objects']} objects x {main['batch_candidates']} "
        f"candidates | {main['batch_ms']:.1f} ({main['batch_per_object_ms']:.1f} per object) |",
        *(f"| 50 candidates, likelihood '{mode}' | {ms:.1f} |" for mode, ms in modes.items()),
        *(
            f"| track, {n} object(s), {tracking['candidates']} candidates x {tracking['steps']} "
            f"steps from {tracking['start']:g} | {r['track_ms']:.1f} ({r['track_fps']:.0f} a "
            f"second; from noise at that budget {r['per_frame_ms']:.1f}, at 50 x 10 "
            f"{r['default_ms']:.1f}) |"
            for n, r in tracking.items()
            if isinstance(n, int)
        ),
        *(
            f"| frame of 5 objects: {stage} | {frame[stage + '_ms']:.1f} |"
            for stage in ("segment", "classify", "estimate")
        ),
        f"| frame of 5 objects: perception (segment + categories + poses) "
        f"| {frame['perceive_ms']:.1f} |",
        *(
            f"| frame of 5 objects: segment, grouping '{grouping}' (same frames) | {ms:.1f} |"
            for grouping, ms in frame["segment_by_grouping_ms"].items()
        ),
        f"| pick: estimate of one object (rendered scene) | {pipeline['estimate_ms']:.1f} |",
        f"| pick: perception of the frame (segment + category + pose) "
        f"| {pipeline['perceive_ms']:.1f} |",
        *(
            f"| pick: plan stage '{stage}' (median of the plans that found a grasp) | {ms:.1f} |"
            for stage, ms in pipeline["plan_stages_ms"].items()
        ),
        *_side_by_side(
            [
                ("pick: plan one grasp (IK included)", "plan_ms", pipeline, pipeline_previous),
                (
                    "pick: perceive + plan one object",
                    "perceive_plus_plan_ms",
                    pipeline,
                    pipeline_previous,
                ),
                ("5 objects: plan per object", "plan_per_object_ms", scene, scene_previous),
                (
                    "5 objects: perceive + find the first target",
                    "perceive_plus_plan_ms",
                    scene,
                    scene_previous,
                ),
            ]
        ),
    ]
    table = "\n".join(lines)
    cfg.json.with_suffix(".md").write_text(
        f"Estimator: {main['steps']} Euler steps, {main['likelihood']} likelihood, "
        f"{cfg.threads} threads, medians of {cfg.repeats} runs.\n\n{table}\n"
    )
    print(table)
    print(f"wrote {cfg.json} and {cfg.json.with_suffix('.md')}")
    return 0


def _side_by_side(rows) -> list[str]:
    """Table rows '| what | new ms (iterative ms, ratio) |' of the two planners' medians."""
    return [
        f"| {what} ({new['planner']}) | {new[key]:.1f} (@{ITERATIVE}: {old[key]:.1f}, "
        f"{old[key] / max(new[key], 1e-9):.1f}x) |"
        for what, key, new, old in rows
    ]
