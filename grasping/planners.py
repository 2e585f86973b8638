"""Grasp planners: a pose estimate (world frame) in, a reachable grasp with its joints out.

One interface, ``planner.plan(estimate_world, scene_points_world=..., q_current=..., rng=...)``
(optionally with the object's own observed points, the observed table plane and the camera
position) returning a
``GraspPlan`` or a ``PlanFailure`` (never raising for an empty estimate or an unreachable
object). Four planners share the pipeline and differ in which poses the templates go
through, which poses the robustness is taken over, and how the grasp is chosen:

- ``robust``: templates through the fused pose and the best-weighted samples, scored over
  every sample (likelihood-rank weighted); the best reachable candidate wins.
- ``mean``: templates through the fused pose only, checked against that pose alone.
- ``oracle``: ``mean`` on an estimate built from the true pose (``oracle_estimate``).
- ``random``: a uniformly random feasible candidate of the fused pose.

A fifth, ``antipodal`` (``grasping.antipodal``), is model-free: no category, no pose, no
shape prior, only the observed points; it is registered here beside them. The composites
``robust+antipodal`` and ``mean+antipodal`` (``FallbackPlanner``) plan with the first and
hand an object to the model-free planner only where the first has nothing: no estimate
(a shape of no known category) or no grasp (an object not graspable by any template as it
lies, every template's path blocked, no IK).

Pipeline: shape prior (the category template at the estimated size, its radius profile
fitted to the object's observed points) -> templates -> ``NOT_GRASPABLE_AS_PLACED`` if every
template that fits the opening meets the table at the fused pose -> candidates ->
robustness and swept-volume collisions (observed points and the table plane) -> ranking
(robustness x template prior, a small bonus for top-down approaches) -> the best few, spread
apart, go through one batched IK solve (pre-grasp, approach waypoints, grasp, lift); the
next few only if none of those is reachable (``grasping.reach``, shared by every planner).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from geometry.rigid import invert
from grasping.antipodal import AntipodalPlanner
from grasping.cloud import voxel_thin
from grasping.kinematics import PandaKinematics, single_threaded
from grasping.plan_types import GraspPlan, PlanFailure, PlanFailureReason
from grasping.reach import PlannerConfig, beyond_reach, solve_ranked
from grasping.scoring import (
    LazyRanking,
    LazySweep,
    robustness,
    sample_weights,
    score_candidates,
)
from grasping.shapes import ShapePrior
from grasping.support import Plane, TableExtent, as_placed_refusal, support_plane
from grasping.templates import MAX_WIDTH, make_templates
from perception.estimator import PoseEstimate
from perception.symmetry import Symmetry

__all__ = [
    "PLANNERS",
    "AntipodalPlanner",
    "FallbackPlanner",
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
    "planner_class",
]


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


class GraspPlanner:
    """The shared pipeline; subclasses choose poses and the final pick."""

    name = "base"
    lazy = True
    """Score and sweep only the candidates the ranking walk reaches (False: all first)."""
    needs_estimate = True
    """Plans from a pose estimate: the pipeline plans only the objects that have one."""

    def __init__(
        self, *, kinematics: PandaKinematics | None = None, config: PlannerConfig | None = None
    ) -> None:
        self.kinematics = kinematics or PandaKinematics()
        self.config = config or PlannerConfig()

    @property
    def score_bound(self) -> float:
        """The highest score a plan of this planner can have (a template's prior is at most
        1, robustness too, and a straight-down approach adds ``top_down_bonus``): a scene's
        search for a better object can stop at a plan near it. Infinite where the planner
        scores everything first (``PlannerConfig.lazy`` False: plan every object too)."""
        return 1.0 + self.config.top_down_bonus if self.config.lazy else float("inf")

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
        viewpoint_world: np.ndarray | None = None,
        table_extent: TableExtent | None = None,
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
            viewpoint_world: (3,) the camera position, world frame, metres. Unused here
                (the shape prior needs no surface normals); the model-free planner
                (``grasping.antipodal``) orients its normals towards it.
            table_extent: where the support plane holds (the table's edges); the hand
                may go below the plane beyond them (an object overhanging the edge).
                None: the plane holds everywhere.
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
                table_extent=table_extent,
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
        table_extent: TableExtent | None = None,
    ) -> GraspPlan | PlanFailure:
        cfg = self.config
        timing: dict[str, float] = {}
        start = time.perf_counter()
        problem = _check_estimate(estimate_world)
        if problem:
            return PlanFailure(PlanFailureReason.EMPTY_ESTIMATE, problem)
        fused = np.asarray(estimate_world.T_world_obj, dtype=float)
        radius = 0.5 * float(np.linalg.norm(estimate_world.size))
        far = beyond_reach(self.kinematics, fused[:3, 3], radius)
        if far:
            return PlanFailure(PlanFailureReason.OBJECT_UNREACHABLE, far)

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
        every_kind = templates
        templates = templates.of_kinds(cfg.grasp_kinds)
        if len(templates) == 0:
            if len(every_kind):
                kinds = ", ".join(cfg.grasp_kinds)
                why = f"none of its {len(every_kind)} templates is of the kinds asked for ({kinds})"
            elif templates.too_wide:
                why = (
                    f"{templates.too_wide} template spans are all wider than the "
                    f"{100 * MAX_WIDTH:.1f} cm the gripper closes across"
                )
            else:
                why = "no template closes on its shape prior"
            return PlanFailure(
                PlanFailureReason.NO_GRASP_FOUND,
                f"no grasp fits a {category} of size {_cm(size)} cm: {why}",
            )
        plane = support_plane(table_plane_world, estimate_world)
        refusal = as_placed_refusal(
            templates, fused, plane, cfg.approach_distance, extent=table_extent
        )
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
        points = voxel_thin(np.asarray(scene_points_world, dtype=float).reshape(-1, 3), cfg.voxel)
        timing["samples"] = 1e3 * (time.perf_counter() - tick)
        lazy = self.lazy and cfg.lazy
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
            table_extent=table_extent,
            timing=timing,
            sweep=False,
            score=not lazy,
        )
        prior = templates.prior[candidates.template_index]
        offset = cfg.top_down_bonus * np.clip(-candidates.T_world_grasp[:, 2, 2], 0.0, 1.0)
        if lazy:
            # Robustness is scored only as far down the ranking as the walk below goes
            # (LazyRanking): the same order as scoring every candidate first.
            value = np.full(len(candidates), np.nan)
            order = LazyRanking(
                bound=prior + offset,
                weight=prior,
                offset=offset,
                robustness=candidates.robustness,
                value=value,
                score=lambda index: robustness(
                    templates=templates,
                    T_world_grasp=candidates.T_world_grasp[index],
                    template_index=candidates.template_index[index],
                    samples_T_world_obj=samples,
                    weights=weights,
                    shape=shape,
                    contact_tolerance=cfg.contact_tolerance,
                ),
                min_robustness=cfg.min_robustness,
                chunk=cfg.score_chunk,
            )
        else:
            robust_enough = candidates.robustness >= cfg.min_robustness
            value = np.where(robust_enough, candidates.robustness * prior + offset, -np.inf)
            order = self._pick(np.argsort(-value, kind="stable")[: int(robust_enough.sum())], rng)
        # The hand's path is checked against the observed points only as the ranking is
        # walked (LazySweep): the same pick as checking every candidate first.
        sweep = LazySweep(
            candidates,
            order=order,
            points_world=points,
            approach_distance=cfg.approach_distance,
            max_collisions=cfg.max_collisions,
            chunk=cfg.sweep_chunk,
        )
        if not any(sweep.clear(int(i)) for i in order):
            # The whole ranking was walked: every candidate is scored.
            timing["sweep"] = sweep.elapsed_ms
            if lazy:
                timing["robustness"] = order.elapsed_ms
            timing["score"] = 1e3 * (time.perf_counter() - start)
            weak = int(np.sum(candidates.robustness < cfg.min_robustness))
            blocked = int(np.sum(candidates.collisions > cfg.max_collisions))
            return PlanFailure(
                PlanFailureReason.NO_GRASP_FOUND,
                f"{len(candidates)} candidates clear of the table: {weak} below robustness "
                f"{cfg.min_robustness}, {blocked} with observed points in the hand's path",
                candidates=candidates,
                timing_ms=timing,
            )
        # The scoring and sweeps the IK batches ask for while walking the ranking count
        # in 'ik'; 'robustness' and 'sweep' are what was done before.
        timing["sweep"] = sweep.elapsed_ms
        if lazy:
            timing["robustness"] = order.elapsed_ms
        timing["score"] = 1e3 * (time.perf_counter() - start)
        plan = solve_ranked(
            planner=self.name,
            kinematics=self.kinematics,
            config=cfg,
            candidates=candidates,
            value=value,
            order=order,
            q_current=q_current,
            rng=rng,
            timing=timing,
            start=start,
            admit=sweep.clear,
        )
        value[candidates.collisions > cfg.max_collisions] = -np.inf  # (plan.candidate_scores)
        return plan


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
    lazy = False  # a random order needs every candidate scored

    def _pick(self, order: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return rng.permutation(order)


class FallbackPlanner:
    """A category-level planner first, the model-free one where it has no plan.

    An object with a pose estimate is planned by ``primary``; when that gives no plan (any
    ``PlanFailure`` but an unreachable object), and for an object with no estimate (its
    category unknown), the antipodal planner plans it from its observed points. Its plans
    carry ``fallback=True`` and are ranked after every category-level plan of the scene
    (``flowgrasp.pipeline.ranked_targets``), so a round picks what the templates can take
    first. When both fail, the primary's failure is returned (it says more), with the
    fallback's reason appended.
    """

    primary: type[GraspPlanner] = RobustPlanner
    name = "robust+antipodal"
    needs_estimate = False
    """Every object with enough points is plannable (the fallback needs no estimate)."""
    uses_estimate = True
    """It runs the primary on the estimates, so it needs a pose estimator."""

    def __init__(
        self, *, kinematics: PandaKinematics | None = None, config: PlannerConfig | None = None
    ) -> None:
        self.kinematics = kinematics or PandaKinematics()
        self.config = config or PlannerConfig()
        self.first = self.primary(kinematics=self.kinematics, config=self.config)
        self.fallback = AntipodalPlanner(kinematics=self.kinematics, config=self.config)

    @property
    def score_bound(self) -> float:
        """The primary's (the fallback's plans rank after every primary plan anyway)."""
        return self.first.score_bound

    def plan(self, estimate_world: PoseEstimate | None, **kwargs) -> GraspPlan | PlanFailure:
        """As ``GraspPlanner.plan``; ``estimate_world`` may be None (the fallback plans)."""
        failure = None
        if estimate_world is not None:
            plan = self.first.plan(estimate_world, **kwargs)
            if isinstance(plan, GraspPlan):
                return plan
            if plan.reason == PlanFailureReason.OBJECT_UNREACHABLE:
                return plan
            failure = plan
        plan = self.fallback.plan(None, **kwargs)
        if isinstance(plan, GraspPlan):
            return dataclasses.replace(plan, fallback=True)
        if failure is None:
            return plan
        return dataclasses.replace(
            failure, detail=f"{failure.detail}; the antipodal fallback: {plan.detail}"
        )


class MeanFallbackPlanner(FallbackPlanner):
    """``FallbackPlanner`` with ``mean`` first."""

    primary = MeanPlanner
    name = "mean+antipodal"


PLANNERS: dict[str, type[GraspPlanner] | type[AntipodalPlanner] | type[FallbackPlanner]] = {
    cls.name: cls
    for cls in (
        RobustPlanner,
        MeanPlanner,
        OraclePlanner,
        RandomPlanner,
        AntipodalPlanner,
        FallbackPlanner,
        MeanFallbackPlanner,
    )
}
"""Every planner by name; ``needs_estimate`` says whether it plans only objects that have
a pose estimate, ``uses_estimate`` (where defined) whether it needs a pose estimator."""


ITERATIVE = "iterative"
"""Planner-name suffix ``NAME@iterative``: the planner as it was before the closed-form IK
and the lazy ranking, pytorch-kinematics' iterative IK and every candidate scored first
(for side-by-side comparisons: the same plans, slower)."""


def planner_class(name: str):
    """The class of planner ``name`` (a key of ``PLANNERS``, optionally ``@iterative``)."""
    base, at, variant = name.partition("@")
    if base not in PLANNERS or (at and variant != ITERATIVE):
        known = sorted(PLANNERS)
        raise ValueError(
            f"unknown planner {name!r}; expected one of {known}, optionally NAME@{ITERATIVE}"
        )
    return PLANNERS[base]


def make_planner(
    name: str, *, kinematics: PandaKinematics | None = None, config: PlannerConfig | None = None
) -> GraspPlanner | AntipodalPlanner | FallbackPlanner:
    """The planner called ``name`` (``planner_class``), its kinematics solving with
    ``config.ik_solver`` unless ``kinematics`` is given."""
    cls = planner_class(name)
    config = config or PlannerConfig()
    if name.endswith("@" + ITERATIVE):
        config = dataclasses.replace(config, ik_solver="numeric", lazy=False)
    kinematics = kinematics or PandaKinematics(solver=config.ik_solver)
    return cls(kinematics=kinematics, config=config)
