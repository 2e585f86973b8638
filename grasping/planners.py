"""Grasp planners: a pose estimate (world frame) in, a reachable grasp with its joints out.

One interface, ``planner.plan(estimate_world, scene_points_world=..., q_current=..., rng=...)``
(optionally with the object's own observed points and the observed table plane) returning a
``GraspPlan`` or a ``PlanFailure`` (never raising for an empty estimate or an unreachable
object). Four planners share the pipeline and differ in which poses the templates go
through, which poses the robustness is taken over, and how the grasp is chosen:

- ``robust``: templates through the fused pose and the best-weighted samples, scored over
  every sample (likelihood-rank weighted); the best reachable candidate wins.
- ``mean``: templates through the fused pose only, checked against that pose alone.
- ``oracle``: ``mean`` on an estimate built from the true pose (``oracle_estimate``).
- ``random``: a uniformly random feasible candidate of the fused pose.

Pipeline: shape prior (the category template at the estimated size, its radius profile
fitted to the object's observed points) -> templates -> ``NOT_GRASPABLE_AS_PLACED`` if every
template that fits the opening meets the table at the fused pose -> candidates ->
robustness and swept-volume collisions (observed points and the table plane) -> ranking
(robustness x template prior, a small bonus for top-down approaches) -> the best few, spread
apart, go through one batched IK solve (pre-grasp, approach waypoints, grasp, lift); the
next few only if none of those is reachable.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from grasping.frames import invert, rotation_angle
from grasping.kinematics import PandaKinematics, single_threaded
from grasping.plan_types import GraspPlan, PlanFailure, PlanFailureReason
from grasping.scoring import WeightScheme, sample_weights, score_candidates
from grasping.shapes import ShapePrior
from grasping.support import Plane, as_placed_refusal, support_plane
from grasping.templates import MAX_WIDTH, RING_STEP, make_templates
from perception.estimator import PoseEstimate
from perception.symmetry import Symmetry

__all__ = [
    "PLANNERS",
    "GraspPlan",
    "GraspPlanner",
    "MeanPlanner",
    "OraclePlanner",
    "PlanFailure",
    "PlanFailureReason",
    "PlannerConfig",
    "RandomPlanner",
    "RobustPlanner",
    "make_planner",
    "oracle_estimate",
]

SHOULDER_HEIGHT = 0.333
"""Height of the Panda's shoulder (joint 2) above its base, metres."""
MAX_REACH = 0.95
"""Farthest a grasp target can be from the shoulder, metres (0.855 m to the flange plus
the hand, at best)."""


@dataclass(frozen=True)
class PlannerConfig:
    """Settings shared by all planners."""

    approach_distance: float = 0.10
    """Pre-grasp distance back along the approach, metres (at least 0.08)."""
    lift_height: float = 0.15
    """Lift above the grasp, metres."""
    num_generators: int = 4
    """robust: best-weighted samples the templates go through, besides the fused pose."""
    weight_scheme: WeightScheme = "rank"
    """How log-likelihoods become sample weights (see ``scoring.sample_weights``)."""
    contact_tolerance: float = 0.015
    """Largest shift of a contact from the template's under another pose sample, metres."""
    max_collisions: int = 0
    """Scene points tolerated in a candidate's swept volume; more rejects it."""
    min_robustness: float = 0.05
    """Candidates below this robustness are not considered."""
    num_ik: int = 12
    """Distinct candidates (best first) that go through one batched IK solve."""
    max_ik_batches: int = 3
    """Further batches of the next-best candidates, tried only while none was reachable."""
    top_down_bonus: float = 0.05
    """Ranking bonus per unit of downward approach (0 horizontal, 1 straight down)."""
    ring_step: float = RING_STEP
    """Angular spacing of template rings, radians."""
    voxel: float = 0.01
    """Scene points are thinned to one per voxel of this edge, metres."""

    def __post_init__(self) -> None:
        if self.approach_distance < 0.08:
            raise ValueError(f"approach_distance must be >= 0.08 m, got {self.approach_distance}")
        if self.num_ik < 1 or self.max_ik_batches < 1:
            raise ValueError("num_ik and max_ik_batches must be >= 1")


def oracle_estimate(
    *,
    category: str,
    symmetry: Symmetry,
    T_frame_obj: np.ndarray,
    frame: str,
    size: np.ndarray,
) -> PoseEstimate:
    """A one-sample estimate at the true pose ``T_frame_obj`` (4, 4), expressed in
    ``frame`` ('world' for planning, 'cam' to stand in for the estimator)."""
    T_frame_obj = np.asarray(T_frame_obj, dtype=np.float64)
    return PoseEstimate(
        category=category,
        symmetry=symmetry,
        T_frame_obj=T_frame_obj,
        size=np.asarray(size, dtype=np.float64),
        samples_T_frame_obj=T_frame_obj[None],
        log_likelihoods=np.zeros(1),
        frame=frame,
    )


def _voxel_thin(points: np.ndarray, voxel: float) -> np.ndarray:
    """The first point of each occupied voxel, in input order."""
    if len(points) == 0:
        return points.reshape(0, 3)
    cell = np.floor(points / voxel).astype(np.int64)
    cell -= cell.min(axis=0)
    dims = cell.max(axis=0) + 1
    if float(np.prod(dims.astype(float))) < 2.0**62:
        # One integer per voxel: a 1-D unique is many times faster than a row-wise one.
        key = (cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2]
        _, first = np.unique(key, return_index=True)
    else:  # points spread so far that the key would overflow
        _, first = np.unique(cell, axis=0, return_index=True)
    return points[np.sort(first)]


def _spread_apart(T: np.ndarray, order: np.ndarray, count: int) -> np.ndarray:
    """Greedy pick of up to ``count`` indices from ``order`` (best first), skipping poses
    within 1 cm and 15 deg of one already picked, so one failed IK does not sink all."""
    picked: list[int] = []
    for i in order:
        if picked:
            near = np.linalg.norm(T[picked, :3, 3] - T[i, :3, 3], axis=1) < 0.01
            same = rotation_angle(T[picked, :3, :3], T[i, :3, :3]) < np.deg2rad(15)
            if np.any(near & same):
                continue
        picked.append(int(i))
        if len(picked) == count:
            break
    return np.asarray(picked, dtype=int)


class GraspPlanner:
    """The shared pipeline; subclasses choose poses and the final pick."""

    name = "base"

    def __init__(
        self, *, kinematics: PandaKinematics | None = None, config: PlannerConfig | None = None
    ) -> None:
        self.kinematics = kinematics or PandaKinematics()
        self.config = config or PlannerConfig()

    def _poses(self, estimate: PoseEstimate) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Generating poses (K, 4, 4), evaluation samples (M, 4, 4), weights (M,)."""
        fused = estimate.T_world_obj[None]
        return fused, fused, np.ones(1)

    def _pick(self, order: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Candidates for IK, best first."""
        return order

    def plan(
        self,
        estimate_world: PoseEstimate | None,
        *,
        scene_points_world: np.ndarray,
        q_current: np.ndarray,
        rng: np.random.Generator,
        object_points_world: np.ndarray | None = None,
        table_plane_world: Plane | None = None,
    ) -> GraspPlan | PlanFailure:
        """Plan a grasp of one object.

        Args:
            estimate_world: the object's pose estimate in the world frame (``frame``
                'world', e.g. ``estimate.transformed(T_world_cam)``); None gives an
                ``EMPTY_ESTIMATE`` failure, an estimate in another frame a ``ValueError``.
            scene_points_world: (N, 3) observed points of everything except this object
                (table, other objects), world frame, metres.
            q_current: (7,) current arm joints, radians (IK seeds start there).
            rng: randomness (IK seeds; the random planner's pick).
            object_points_world: (P, 3) observed points of this object, world frame,
                metres: the shape prior's radius profile is fitted to them (in the fused
                pose's frame). None: the category template at the estimated size.
            table_plane_world: the observed support plane (n (3,), d), n . x + d = 0,
                n up. None: the horizontal plane through the lowest corner of the
                estimated bbox (the object rests on something).
        """
        if estimate_world is not None and estimate_world.frame != "world":
            raise ValueError(
                f"plan needs a world-frame estimate, got one in the {estimate_world.frame} "
                "frame; move it with estimate.transformed(T_world_cam)"
            )
        with single_threaded():
            return self._plan(
                estimate_world,
                scene_points_world,
                q_current,
                rng,
                object_points_world=object_points_world,
                table_plane_world=table_plane_world,
            )

    def _plan(
        self,
        estimate_world: PoseEstimate,
        scene_points_world: np.ndarray,
        q_current: np.ndarray,
        rng: np.random.Generator,
        *,
        object_points_world: np.ndarray | None,
        table_plane_world: Plane | None,
    ) -> GraspPlan | PlanFailure:
        cfg = self.config
        timing: dict[str, float] = {}
        start = time.perf_counter()
        problem = _check_estimate(estimate_world)
        if problem:
            return PlanFailure(PlanFailureReason.EMPTY_ESTIMATE, problem)
        fused = np.asarray(estimate_world.T_world_obj, dtype=float)
        shoulder = self.kinematics.T_world_base[:3, 3] + [0.0, 0.0, SHOULDER_HEIGHT]
        distance = float(np.linalg.norm(fused[:3, 3] - shoulder))
        if distance > MAX_REACH + 0.5 * float(np.linalg.norm(estimate_world.size)):
            return PlanFailure(
                PlanFailureReason.OBJECT_UNREACHABLE,
                f"object centre {distance:.2f} m from the shoulder; the arm reaches {MAX_REACH} m",
            )

        size = np.asarray(estimate_world.size, dtype=float)
        category = estimate_world.category
        shape = _shape_prior(estimate_world, object_points_world)
        templates = make_templates(
            category=category,
            size=size,
            symmetry=estimate_world.symmetry,
            ring_step=cfg.ring_step,
            shape=shape,
        )
        if len(templates) == 0:
            why = (
                f"{templates.too_wide} template spans are all wider than the "
                f"{100 * MAX_WIDTH:.1f} cm the gripper closes across"
                if templates.too_wide
                else "no template closes on its shape prior"
            )
            return PlanFailure(
                PlanFailureReason.NO_GRASP_FOUND,
                f"no grasp fits a {category} of size {_cm(size)} cm: {why}",
            )
        plane = support_plane(table_plane_world, estimate_world)
        refusal = as_placed_refusal(templates, fused, plane, cfg.approach_distance)
        timing["prior"] = 1e3 * (time.perf_counter() - start)
        if refusal:
            timing["score"] = 1e3 * (time.perf_counter() - start)
            return PlanFailure(
                PlanFailureReason.NOT_GRASPABLE_AS_PLACED,
                f"the {category} ({_cm(size)} cm) cannot be grasped as it lies: {refusal}",
                timing_ms=timing,
            )
        tick = time.perf_counter()
        generators, samples, weights = self._poses(estimate_world)
        points = _voxel_thin(np.asarray(scene_points_world, dtype=float).reshape(-1, 3), cfg.voxel)
        timing["samples"] = 1e3 * (time.perf_counter() - tick)
        candidates = score_candidates(
            templates=templates,
            shape=shape,
            generators_T_world_obj=generators,
            samples_T_world_obj=samples,
            weights=weights,
            scene_points_world=points,
            approach_distance=cfg.approach_distance,
            contact_tolerance=cfg.contact_tolerance,
            table_plane_world=plane,
            timing=timing,
        )
        timing["score"] = 1e3 * (time.perf_counter() - start)
        downward = np.clip(-candidates.T_world_grasp[:, 2, 2], 0.0, 1.0)
        value = (
            candidates.robustness * templates.prior[candidates.template_index]
            + cfg.top_down_bonus * downward
        )
        ok = (candidates.robustness >= cfg.min_robustness) & (
            candidates.collisions <= cfg.max_collisions
        )
        value = np.where(ok, value, -np.inf)
        if not ok.any():
            weak = int(np.sum(candidates.robustness < cfg.min_robustness))
            blocked = int(np.sum(candidates.collisions > cfg.max_collisions))
            return PlanFailure(
                PlanFailureReason.NO_GRASP_FOUND,
                f"{len(candidates)} candidates clear of the table: {weak} below robustness "
                f"{cfg.min_robustness}, {blocked} with observed points in the hand's path",
                candidates=candidates,
                timing_ms=timing,
            )
        order = self._pick(np.argsort(-value, kind="stable")[: int(ok.sum())], rng)
        ik_start = time.perf_counter()
        reachable = np.zeros(len(candidates), dtype=bool)
        tried_all = 0
        # The best few distinct candidates go through one batched solve; only if none of
        # them is reachable (say every top-down grasp of a far object) does the next batch.
        for _ in range(cfg.max_ik_batches):
            tried = _spread_apart(candidates.T_world_grasp, order, cfg.num_ik)
            if len(tried) == 0:
                break
            order = order[~np.isin(order, tried)]
            tried_all += len(tried)
            T_world_grasp = candidates.T_world_grasp[tried]
            T_world_pregrasp = T_world_grasp.copy()
            T_world_pregrasp[:, :3, 3] -= cfg.approach_distance * T_world_grasp[:, :3, 2]
            T_world_lift = T_world_grasp.copy()
            T_world_lift[:, 2, 3] += cfg.lift_height
            ik = self.kinematics.solve_grasps(
                T_world_pregrasp=T_world_pregrasp,
                T_world_grasp=T_world_grasp,
                T_world_lift=T_world_lift,
                q_current=q_current,
                rng=rng,
            )
            reachable[tried] = ik.ok
            for stage, ms in ik.timing_ms.items():  # summed over the batches solved
                timing[stage] = timing.get(stage, 0.0) + ms
            if ik.ok.any():
                break
        timing["ik"] = 1e3 * (time.perf_counter() - ik_start)
        timing["total"] = 1e3 * (time.perf_counter() - start)
        if not reachable.any():
            return PlanFailure(
                PlanFailureReason.IK_FAILED,
                f"none of the {tried_all} best candidates has a valid pre-grasp, grasp and lift",
                candidates=candidates,
                timing_ms=timing,
            )
        k = int(np.flatnonzero(ik.ok)[0])
        chosen = int(tried[k])
        return GraspPlan(
            planner=self.name,
            T_world_grasp=T_world_grasp[k],
            T_world_pregrasp=T_world_pregrasp[k],
            T_world_lift=T_world_lift[k],
            width=float(candidates.width[chosen]),
            opening=float(candidates.opening[chosen]),
            score=float(value[chosen]),
            robustness=float(candidates.robustness[chosen]),
            name=candidates.name[chosen],
            q_pregrasp=ik.q_pregrasp[k],
            q_grasp=ik.q_grasp[k],
            q_approach=ik.q_approach[k],
            q_lift=ik.q_lift[k],
            candidates=candidates,
            candidate_scores=value,
            reachable=reachable,
            chosen=chosen,
            timing_ms=timing,
        )


def _cm(size: np.ndarray) -> str:
    return " x ".join(f"{100 * v:.1f}" for v in size)


def _shape_prior(estimate: PoseEstimate, object_points_world: np.ndarray | None) -> ShapePrior:
    """The category template at the estimated size, its profile fitted to the object's
    observed points (moved into the fused pose's canonical frame) where there are any."""
    if object_points_world is None:
        return ShapePrior(estimate.category, estimate.size)
    T_obj_world = invert(np.asarray(estimate.T_world_obj, dtype=float))
    points = np.asarray(object_points_world, dtype=float).reshape(-1, 3)
    points_obj = points @ T_obj_world[:3, :3].T + T_obj_world[:3, 3]
    return ShapePrior.from_points(estimate.category, estimate.size, points_obj)


def _check_estimate(estimate: PoseEstimate | None) -> str:
    """Why the estimate cannot be planned on ('' if it can)."""
    if estimate is None:
        return "no estimate"
    if len(estimate.samples_T_world_obj) == 0:
        return "the estimate holds no pose samples"
    size = np.asarray(estimate.size, dtype=float)
    if size.shape != (3,) or not np.all(np.isfinite(size)) or np.any(size <= 0):
        return f"invalid size {size}"
    if not np.all(np.isfinite(estimate.T_world_obj)):
        return "the fused pose is not finite"
    return ""


class MeanPlanner(GraspPlanner):
    """Templates through the fused pose only; ignores the spread of the samples."""

    name = "mean"


class OraclePlanner(MeanPlanner):
    """``mean`` on a one-sample estimate at the true pose (see ``oracle_estimate``)."""

    name = "oracle"


class RobustPlanner(GraspPlanner):
    """Templates through the fused pose and the best-weighted samples, each candidate
    scored by its weighted fraction of all samples under which it holds."""

    name = "robust"

    def _poses(self, estimate: PoseEstimate) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        samples = np.asarray(estimate.samples_T_world_obj, dtype=float)
        finite = np.all(np.isfinite(samples), axis=(1, 2))
        samples = samples[finite]
        log_likelihoods = np.asarray(estimate.log_likelihoods, dtype=float).reshape(-1)[finite]
        fused = np.asarray(estimate.T_world_obj, dtype=float)[None]
        if len(samples) == 0:
            return fused, fused, np.ones(1)
        weights = sample_weights(log_likelihoods, scheme=self.config.weight_scheme)
        best = np.argsort(-weights, kind="stable")[: self.config.num_generators]
        return np.concatenate([fused, samples[best]]), samples, weights


class RandomPlanner(MeanPlanner):
    """A uniformly random feasible candidate of the fused pose (a baseline)."""

    name = "random"

    def _pick(self, order: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return rng.permutation(order)


PLANNERS: dict[str, type[GraspPlanner]] = {
    cls.name: cls for cls in (RobustPlanner, MeanPlanner, OraclePlanner, RandomPlanner)
}


def make_planner(
    name: str, *, kinematics: PandaKinematics | None = None, config: PlannerConfig | None = None
) -> GraspPlanner:
    """The planner called ``name`` ('robust', 'mean', 'oracle' or 'random')."""
    if name not in PLANNERS:
        raise ValueError(f"unknown planner {name!r}; expected one of {sorted(PLANNERS)}")
    return PLANNERS[name](kinematics=kinematics, config=config)
