"""Observe, estimate, plan, execute: the pick pipeline shared by `pick`, `eval-grasp` and the UI.

One ``Pipeline`` holds what is costly to build (the estimator, the planner's kinematics) and
runs episodes on seeded tabletop scenes. Every step is a method, so the UI can run them one
at a time and the evaluation can run whole episodes; ``run_episode`` strings them together
and returns one ``Attempt`` record per pick.
"""

from __future__ import annotations

import functools
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import torch

from envs.camera import CameraIntrinsics, DepthNoise, ViewpointSampler
from envs.categories import CATEGORIES, CATEGORY_NAMES, instance_seed, make_instance
from envs.execute import ExecutionResult, Outcome, execute_plan, result_of_failure
from envs.heldout import EPISODE_INSTANCES, episode_instance_offset
from envs.observation import NothingVisibleError, Observation, observe
from envs.panda import HOME_Q
from envs.scene import OffTableError, SceneConfig, TabletopScene
from grasping.plan_types import GraspPlan, PlanFailure
from grasping.planners import make_planner, oracle_estimate
from perception.estimator import PoseEstimate
from perception.metrics import rotation_error

EstimatorName = Literal["rfm", "icp", "oracle"]
SceneKind = Literal["single", "clutter"]

DEFAULT_CHECKPOINT = (
    Path(__file__).resolve().parent.parent / "perception" / "assets" / "default.safetensors"
)
"""The shipped model: these weights and ``default.json`` beside them."""


@dataclass(frozen=True)
class PipelineConfig:
    """What the pipeline perceives with and plans with."""

    estimator: EstimatorName = "rfm"
    """'rfm' (the learned estimator), 'icp' (the classical baseline) or 'oracle' (true poses)."""
    checkpoint: Path = DEFAULT_CHECKPOINT
    """Checkpoint of the learned ('rfm') estimator, RFMPose or a trained baseline (its method
    is read from the checkpoint): a run directory or a NAME.safetensors file."""
    planner: str = "robust"
    """Grasp planner: 'robust', 'mean', 'oracle' or 'random'."""
    num_candidates: int = 50
    """Pose candidates per object."""
    depth_noise: bool = True
    """Apply the depth sensor noise model to the rendered depth."""
    max_failures: int = 2
    """Clutter: stop after this many failed picks in a row."""


@dataclass
class Attempt:
    """One pick of one object, as the evaluation records it."""

    episode_seed: int
    attempt: int
    category: str
    outcome: str
    reason: str
    rot_err_deg: float | None = None
    """Symmetry-aware rotation error of the fused pose, degrees (None: no estimate)."""
    trans_err_cm: float | None = None
    grasp: str | None = None
    """Template kind of the executed grasp."""
    robustness: float | None = None
    timing_ms: dict[str, float] = field(default_factory=dict)
    knocked_off: list[str] = field(default_factory=list)
    """Categories of the objects that left the table during this pick (taken out of the
    scene; the episode goes on without them)."""

    @property
    def success(self) -> bool:
        return self.outcome == Outcome.SUCCESS.name

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class Perceived:
    """An observation and one estimate per visible object (camera frame)."""

    observation: Observation
    estimates: dict[int, PoseEstimate]
    """body id -> estimate."""
    timing_ms: dict[str, float]


def scene_instances(seed: int, *, kind: SceneKind, num_objects: int, category: str | None):
    """The test-stream objects of episode ``seed``: one (of ``category``, or any) or a clutter
    of ``num_objects`` of mixed categories, drawn from the 100 instances per category of the
    seed's range (development or held-out, see ``envs.heldout``): shapes never trained on."""
    if category is not None and category not in CATEGORIES:
        raise ValueError(f"unknown category {category!r}; expected one of {CATEGORY_NAMES}")
    count = 1 if kind == "single" else num_objects
    if not 1 <= count <= 6:
        raise ValueError(f"a scene holds 1 to 6 objects, got {count}")
    rng = np.random.default_rng([seed, 7])
    pool = (category,) if category else CATEGORY_NAMES
    picks = [pool[int(rng.integers(len(pool)))] for _ in range(count)]
    offset = episode_instance_offset(seed)
    return [
        make_instance(c, instance_seed("test", offset + int(rng.integers(EPISODE_INSTANCES))))
        for c in picks
    ]


class Pipeline:
    """Estimator + planner + execution on a ``TabletopScene``."""

    def __init__(self, config: PipelineConfig | None = None) -> None:
        self.config = config or PipelineConfig()
        self.intrinsics = CameraIntrinsics()
        self.viewpoints = ViewpointSampler()
        self.planner = make_planner(self.config.planner)
        self._estimator = None
        self.scene: TabletopScene | None = None

    # -- the estimator ---------------------------------------------------------------------
    @property
    def estimator(self):
        """The learned or classical estimator (loaded on first use); None for 'oracle'."""
        if self._estimator is None and self.config.estimator != "oracle":
            self._estimator = _load_estimator(self.config.estimator, str(self.config.checkpoint))
        return self._estimator

    # -- steps -----------------------------------------------------------------------------
    def new_scene(
        self,
        seed: int,
        *,
        kind: SceneKind = "single",
        num_objects: int = 5,
        category: str | None = None,
    ) -> TabletopScene:
        """The pipeline's scene (one simulation, made on first use), reset to a settled
        scene of test objects drawn from ``seed``."""
        instances = scene_instances(seed, kind=kind, num_objects=num_objects, category=category)
        if self.scene is None:
            self.scene = TabletopScene(config=SceneConfig(split="test", max_objects=6))
        self.scene.reset(seed, instances=instances)
        return self.scene

    def camera_pose(self, seed: int, attempt: int) -> np.ndarray:
        """(4, 4) ``T_world_cam`` of the view before pick ``attempt`` of episode ``seed``."""
        return self.viewpoints.sample(np.random.default_rng([seed, 11, attempt]))

    def perceive(
        self, scene: TabletopScene, T_world_cam: np.ndarray, rng: np.random.Generator
    ) -> Perceived:
        """Render the scene and estimate every visible object's pose in one batch."""
        t0 = time.perf_counter()
        noise = DepthNoise() if self.config.depth_noise else None
        obs = observe(scene, T_world_cam, intrinsics=self.intrinsics, noise=noise, rng=rng)
        t1 = time.perf_counter()
        estimates: dict[int, PoseEstimate] = {}
        if self.config.estimator == "oracle":
            for o in obs.objects:
                estimates[o.body_id] = _truth(o.category, o.symmetry, o.T_cam_obj, o.size)
        else:
            visible = [o for o in obs.objects if len(o.points_cam) >= 32]
            generator = torch.Generator().manual_seed(int(rng.integers(2**31)))
            found = self.estimator.estimate_batch(
                [o.points_cam for o in visible],
                [o.category for o in visible],
                num_candidates=self.config.num_candidates,
                **({"generator": generator} if self.config.estimator == "rfm" else {}),
            )
            estimates = {o.body_id: e for o, e in zip(visible, found)}
        t2 = time.perf_counter()
        timing = {"render": 1e3 * (t1 - t0), "estimate": 1e3 * (t2 - t1)}
        return Perceived(observation=obs, estimates=estimates, timing_ms=timing)

    def plan(
        self, scene: TabletopScene, perceived: Perceived, body_id: int, rng: np.random.Generator
    ) -> GraspPlan | PlanFailure:
        """Plan a grasp of object ``body_id`` from what was perceived."""
        obs = perceived.observation
        estimate = perceived.estimates.get(body_id)
        if estimate is None:
            estimate_world = None
        elif self.config.planner == "oracle":
            obj = scene.object(body_id)
            estimate_world = oracle_estimate(
                category=obj.category,
                symmetry=obj.symmetry,
                T_frame_obj=scene.T_world_obj(body_id),
                frame="world",
                size=obj.size,
            )
        else:
            estimate_world = estimate.transformed(obs.T_world_cam)
        others = (obs.rgbd.seg != body_id) & (obs.rgbd.depth > 0)
        points_world = obs.rgbd.points_world(others)
        return self.planner.plan(
            estimate_world,
            scene_points_world=points_world,
            q_current=scene.panda.joint_positions(),
            rng=rng,
        )

    def execute(self, scene: TabletopScene, plan: GraspPlan | PlanFailure, body_id: int):
        """Run ``plan`` (or report its failure) on object ``body_id``; an ExecutionResult."""
        if isinstance(plan, PlanFailure):
            return result_of_failure(plan)
        return execute_plan(scene, plan, target_body=body_id)

    def clear_after(self, scene: TabletopScene, body_id: int, result: ExecutionResult) -> list[str]:
        """After an attempt: a picked object leaves the scene, the arm goes home, the rest
        settles (so the next view sees the table as it now is). Objects that the pick
        knocked off the table are taken out of the scene; returns their categories."""
        if result.outcome == Outcome.SUCCESS:
            scene.remove_object(body_id)
        scene.panda.open_gripper()
        scene.panda.reset_joints(HOME_Q)
        scene.settle(check=False)
        return self._remove_off_table(scene)

    @staticmethod
    def _remove_off_table(scene: TabletopScene) -> list[str]:
        """Take the objects that are off the table out of ``scene``; their categories."""
        gone = []
        for body in scene.off_table():
            gone.append(scene.object(body).category)
            scene.remove_object(body)
        return gone

    # -- whole episodes --------------------------------------------------------------------
    def run_episode(
        self,
        seed: int,
        *,
        kind: SceneKind = "single",
        num_objects: int = 5,
        category: str | None = None,
        on_attempt=None,
        observer=None,
    ) -> tuple[list[Attempt], int]:
        """Pick until the table is clear (single: one attempt) or ``max_failures`` picks in
        a row fail. Returns the attempts and the number of objects placed.

        ``on_attempt(attempt)`` is called after each pick; ``observer`` (optional) gets the
        intermediate results: ``observer.perceived(scene, perceived)``,
        ``observer.planned(scene, perceived, body_id, plan)`` and ``observer.finished(scene,
        attempt)``. An object that falls off the table while the scene first settles is
        taken out and not counted as placed."""
        try:
            scene = self.new_scene(seed, kind=kind, num_objects=num_objects, category=category)
        except OffTableError:
            # The layout is complete and settled; only the check objected. The objects
            # still on the table make the episode.
            scene = self.scene
        self._remove_off_table(scene)
        placed = len(scene.objects)
        attempts: list[Attempt] = []
        failures = 0
        while scene.objects and failures < self.config.max_failures:
            rng = np.random.default_rng([seed, 13, len(attempts)])
            record = self.attempt(scene, seed=seed, index=len(attempts), rng=rng, observer=observer)
            attempts.append(record)
            if on_attempt is not None:
                on_attempt(record)
            failures = 0 if record.success else failures + 1
            if kind == "single":
                break
        return attempts, placed

    def attempt(
        self,
        scene: TabletopScene,
        *,
        seed: int,
        index: int,
        rng: np.random.Generator,
        observer=None,
    ) -> Attempt:
        """Observe, estimate every object, plan the most robust pick, execute it."""
        try:
            perceived = self.perceive(scene, self.camera_pose(seed, index), rng)
        except NothingVisibleError as err:
            target = scene.objects[0]
            return Attempt(seed, index, target.category, Outcome.EMPTY_ESTIMATE.name, str(err))
        t0 = time.perf_counter()
        plans = {}
        for o in perceived.observation.objects:
            plans[o.body_id] = self.plan(scene, perceived, o.body_id, rng)
        plan_ms = 1e3 * (time.perf_counter() - t0) / max(len(plans), 1)
        body_id = _best_target(plans)
        plan = plans[body_id]
        if observer is not None:
            observer.perceived(scene, perceived)
            observer.planned(scene, perceived, body_id, plan)
        t1 = time.perf_counter()
        result = self.execute(scene, plan, body_id)
        execute_ms = 1e3 * (time.perf_counter() - t1)
        record = self.describe(scene, perceived, body_id, plan, result, seed=seed, index=index)
        record.timing_ms.update(perceived.timing_ms, plan=plan_ms, execute=execute_ms)
        if observer is not None:
            observer.finished(scene, record)
        record.knocked_off = self.clear_after(scene, body_id, result)
        return record

    def describe(self, scene, perceived, body_id, plan, result, *, seed: int, index: int):
        """The ``Attempt`` record of one executed (or failed) pick."""
        obj = scene.object(body_id)
        record = Attempt(seed, index, obj.category, result.outcome.name, result.reason)
        estimate = perceived.estimates.get(body_id)
        view = next(o for o in perceived.observation.objects if o.body_id == body_id)
        if estimate is not None:
            rot, trans = pose_error(estimate, view.T_cam_obj)
            record.rot_err_deg, record.trans_err_cm = rot, trans
        if isinstance(plan, GraspPlan):
            record.grasp, record.robustness = plan.name, float(plan.robustness)
        return record


def pose_error(estimate: PoseEstimate, T_cam_obj_true: np.ndarray) -> tuple[float, float]:
    """Symmetry-aware rotation error (deg) and translation error (cm) of the fused pose of a
    camera-frame estimate against the true ``T_cam_obj_true`` (4, 4)."""
    rot = rotation_error(T_cam_obj_true[:3, :3], estimate.T_cam_obj[:3, :3], estimate.symmetry)
    trans = np.linalg.norm(T_cam_obj_true[:3, 3] - estimate.T_cam_obj[:3, 3])
    return float(np.degrees(rot)), float(100.0 * trans)


def _truth(category: str, symmetry, T_cam_obj: np.ndarray, size: np.ndarray) -> PoseEstimate:
    """A one-sample camera-frame estimate at the true pose (the oracle estimator's)."""
    return oracle_estimate(
        category=category, symmetry=symmetry, T_frame_obj=T_cam_obj, frame="cam", size=size
    )


def _best_target(plans: dict[int, GraspPlan | PlanFailure]) -> int:
    """The object to pick: the planned one with the highest score, else the first."""
    planned = {b: p for b, p in plans.items() if isinstance(p, GraspPlan)}
    if planned:
        return max(planned, key=lambda b: planned[b].score)
    return next(iter(plans))


@functools.lru_cache(maxsize=4)
def _load_estimator(name: str, checkpoint: str):
    if name == "rfm":
        from perception.estimator import PoseEstimator

        return PoseEstimator.from_checkpoint(checkpoint)
    if name == "icp":
        from perception.baselines import CategoryTemplate, IcpEstimator

        templates = {
            c: CategoryTemplate.from_mesh(
                make_instance(c, instance_seed("train", 0)).visual, CATEGORIES[c].symmetry
            )
            for c in CATEGORY_NAMES
        }
        return IcpEstimator(templates)
    raise ValueError(f"unknown estimator {name!r}; expected 'rfm', 'icp' or 'oracle'")
