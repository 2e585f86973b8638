"""A model-free grasp baseline: antipodal grasps sampled on the observed points.

No category, no pose estimate, no shape prior: only the target's observed depth points
(world frame, from the class-agnostic segmentation), the rest of the scene's observed
points (obstacles), the observed table plane, the camera position and the arm's
kinematics, as in GPD's and Dex-Net's samplers. It shows what the category-level pose
distribution buys.

1. Points: the object's, thinned to one per ``voxel``; normals and curvature axes by PCA
   over ``neighbours`` nearest points, turned towards the camera (``viewpoint_world``; away
   from the centroid without one), ``grasping.cloud``.
2. Frames (``grasping.antipodal_frames.sample_frames``): antipodal pairs with both contacts
   seen (the line between them inside both friction cones, half-angle atan(``friction``);
   on one view of a convex object only near the silhouette), and GPD-style frames at
   farthest-point seeds from a seed's normal and curvature axis, whose far contact may be
   unseen (one view never sees a box's two opposite faces): approaches into the surface
   with a half-turn of closing directions, and closing along the normal with a ring of
   approaches (a rim from above). Each at a few ``depths``; approaches pointing up or coming
   from the side the camera did not see dropped (no point could have shown that space
   free); each lifted back until its fingertips clear the table.
3. Each frame's closing region (``grasping.closing_region``): the part of the object it
   closes on (the run of points along the closing line that holds the frame's anchor) and
   its two ends, the contacts. ``grasping.antipodal_rules.accepted``: the part holds at
   least ``min_points`` points and spans at most ``MAX_WIDTH``; each contact lies inside
   the friction cone (a seen one by its normals, an unseen one by the boundary its wall
   leaves on the seen points); a thin part is pinched only as a rim (one view cannot tell a
   wall from a solid's face) and an unseen contact needs a boundary facing the palm. The
   opening is the span plus ``side_clearance`` a side, or the full opening with the slack on
   the unseen side when that contact lies behind along the line of sight (a rounded
   object's hidden back reaches past the seen boundary). The hand's swept volume
   (pre-grasp to grasp) holds no object point outside the closing region
   (``object_margin``) and no scene point (``scene_margin``; ``max_collisions``), and stays
   above the table plane; a part that fits but only with the hand in the table is
   ``NOT_GRASPABLE_AS_PLACED``.
4. Quality in [0, 1] (``grasping.antipodal_rules.quality``), the weighted mean of (weights
   ``weights``, in this order):

   - antipodality: the mean over the two contacts of 0.5 + 0.5 (cos - cos_cone) /
     (1 - cos_cone), clipped to [0.5, 1], cos the cosine of the seen contact's normal with
     the closing line; an unseen contact gets the same of its boundary's normal, times
     ``unseen_credit`` and 1 - ``line_of_sight`` |closing . line of sight|;
   - support: min(1, points / ``full_points``) x min(1, pad overlap / ``full_overlap``), the
     points in the closing region and how far past the first of them the pads reach;
   - centring: max(0, 1 - lever / ``lever_scale``), the lever arm of gravity about the
     closing line (the observed centroid's horizontal offset from it);
   - vertical: the downward component of the approach (1 straight down), a tie-break.

5. The best few (with each one's finger-swapped twin, another wrist angle) go through the
   same batched IK as the other planners (``grasping.reach.solve_ranked``): pre-grasp,
   approach waypoints, grasp, lift. The plan's ``robustness`` and ``score`` are the
   quality, its ``name`` 'antipodal' (both contacts seen), 'antipodal_half' (one) or
   'antipodal_extent' (none: closing across the seen extent).
"""

from __future__ import annotations

import time

import numpy as np

from grasping.antipodal_frames import sample_frames
from grasping.antipodal_rules import WIDE, AntipodalConfig, accepted, open_towards_hidden
from grasping.antipodal_rules import quality as rule_quality
from grasping.closing_region import closing_region
from grasping.cloud import surface_points, voxel_thin
from grasping.kinematics import PandaKinematics, single_threaded
from grasping.plan_types import GraspPlan, PlanFailure, PlanFailureReason
from grasping.reach import PlannerConfig, beyond_reach, solve_ranked
from grasping.scoring import GraspCandidates, swept_collisions
from grasping.support import Plane, TableExtent, meets_plane
from grasping.templates import MAX_WIDTH

KINDS = ("antipodal", "antipodal_half", "antipodal_extent")
"""Candidate names by the number of contacts seen facing their finger (2, 1, 0)."""
MIN_OBJECT_POINTS = 32
"""Fewer observed points of the object (after thinning: 8) give an EMPTY_ESTIMATE failure."""


class AntipodalPlanner:
    """Antipodal grasps on the observed points; ignores any pose estimate (a baseline)."""

    name = "antipodal"
    needs_estimate = False
    """Plans from the observed points alone: the pipeline plans every object with enough
    points, whatever its category, and needs no pose estimator."""

    def __init__(
        self,
        *,
        kinematics: PandaKinematics | None = None,
        config: PlannerConfig | None = None,
        antipodal: AntipodalConfig | None = None,
    ) -> None:
        self.kinematics = kinematics or PandaKinematics()
        self.config = config or PlannerConfig()
        self.antipodal = antipodal or AntipodalConfig()

    @property
    def score_bound(self) -> float:
        """The highest score a plan can have (its quality, in [0, 1]); infinite where the
        planner is the iterative one (``PlannerConfig.lazy`` False: plan every object)."""
        return 1.0 if self.config.lazy else float("inf")

    def plan(
        self,
        estimate_world=None,
        *,
        scene_points_world: np.ndarray,
        q_current: np.ndarray,
        rng: np.random.Generator,
        object_points_world: np.ndarray | None = None,
        table_plane_world: Plane | None = None,
        viewpoint_world: np.ndarray | None = None,
        table_extent: TableExtent | None = None,
    ) -> GraspPlan | PlanFailure:
        """Plan a grasp of one object from its observed points.

        Args:
            estimate_world: ignored (the interface of ``grasping.planners``); may be None.
            scene_points_world: (N, 3) observed points of everything except this object,
                world frame, metres.
            q_current: (7,) current arm joints, radians (IK seeds start there).
            rng: IK seed perturbations.
            object_points_world: (P, 3) the object's observed points, world frame, metres;
                None or fewer than ``MIN_OBJECT_POINTS`` give an ``EMPTY_ESTIMATE`` failure.
            table_plane_world: the observed support plane (n (3,), d), n . x + d = 0, n up.
                None: the horizontal plane through the lowest observed point.
            viewpoint_world: (3,) the camera position, world frame: normals turn towards it
                and approaches from the unseen side are dropped. None: normals turn away
                from the centroid and every side is allowed.
            table_extent: where the support plane holds (None: everywhere).
        """
        with single_threaded():
            return self._plan(
                scene_points_world,
                q_current,
                rng,
                object_points_world=object_points_world,
                table_plane_world=table_plane_world,
                viewpoint_world=viewpoint_world,
                table_extent=table_extent,
            )

    def _plan(
        self,
        scene_points_world: np.ndarray,
        q_current: np.ndarray,
        rng: np.random.Generator,
        *,
        object_points_world: np.ndarray | None,
        table_plane_world: Plane | None,
        viewpoint_world: np.ndarray | None,
        table_extent: TableExtent | None = None,
    ) -> GraspPlan | PlanFailure:
        cfg, ap = self.config, self.antipodal
        start = time.perf_counter()
        timing: dict[str, float] = {}
        raw = np.zeros((0, 3)) if object_points_world is None else object_points_world
        raw = np.asarray(raw, dtype=float).reshape(-1, 3)
        raw = raw[np.all(np.isfinite(raw), axis=1)]
        points = voxel_thin(raw, ap.voxel)
        if len(raw) < MIN_OBJECT_POINTS or len(points) < 8:
            return PlanFailure(
                PlanFailureReason.EMPTY_ESTIMATE,
                f"the object has {len(raw)} observed points ({len(points)} after thinning); "
                f"the antipodal planner needs {MIN_OBJECT_POINTS} ({8})",
            )
        centroid = points.mean(axis=0)
        radius = float(np.linalg.norm(points - centroid, axis=1).max())
        far = beyond_reach(self.kinematics, centroid, radius)
        if far:
            return PlanFailure(PlanFailureReason.OBJECT_UNREACHABLE, far)
        plane = _plane(table_plane_world, points)
        up = plane[0]
        viewpoint = None if viewpoint_world is None else np.asarray(viewpoint_world, float)
        surface = surface_points(points, neighbours=ap.neighbours, viewpoint=viewpoint)
        timing["normals"] = 1e3 * (time.perf_counter() - start)

        T, anchor = sample_frames(surface, plane=plane, viewpoint=viewpoint, config=ap)
        sampled = len(T)
        timing["sample"] = 1e3 * (time.perf_counter() - start)

        region = closing_region(T, anchor, surface, gap=ap.gap)
        fits, stats = accepted(region, top=float((points @ up).max()), up=up, config=ap)
        stats = {"sampled": sampled, **stats}
        region_sel = np.flatnonzero(fits)
        width = region.width[region_sel]
        T_grasp, opening = open_towards_hidden(
            region.T_world_grasp[region_sel],
            width,
            region.seen[region_sel],
            viewpoint=viewpoint,
            config=ap,
        )
        on_table = meets_plane(
            T_world_grasp=T_grasp,
            opening=opening,
            approach_distance=cfg.approach_distance,
            plane_world=plane,
            extent=table_extent,
        )
        scene = voxel_thin(np.asarray(scene_points_world, dtype=float).reshape(-1, 3), cfg.voxel)
        clear = ~on_table
        collisions = np.zeros(len(T_grasp), dtype=int)
        hits = swept_collisions(
            T_world_grasp=T_grasp[clear],
            opening=opening[clear],
            points_world=surface.points,
            approach_distance=cfg.approach_distance,
            margin=ap.object_margin,
        )
        hits += swept_collisions(
            T_world_grasp=T_grasp[clear],
            opening=opening[clear],
            points_world=scene,
            approach_distance=cfg.approach_distance,
            margin=ap.scene_margin,
        )
        collisions[clear] = hits
        ok = clear & (collisions <= cfg.max_collisions)
        stats["on the table"] = int(on_table.sum())
        stats["observed points in the hand's path"] = int(np.sum(clear & ~ok))
        timing["score"] = 1e3 * (time.perf_counter() - start)

        if not ok.any():
            return _failure(
                stats, fits=len(region_sel), on_table=int(on_table.sum()), timing=timing
            )
        sel = region_sel[ok]
        quality = rule_quality(
            region, sel, centroid=centroid, up=up, viewpoint=viewpoint, config=ap
        )
        seen = region.seen[sel].sum(axis=1)
        candidates = _with_twins(
            T_grasp[ok], width[ok], opening[ok], quality, collisions[ok], 2 - seen, sel
        )
        value = candidates.robustness
        order = np.argsort(-value, kind="stable")
        return solve_ranked(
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
        )


def _plane(plane: Plane | None, points: np.ndarray) -> Plane:
    """The observed plane with a unit normal, else the horizontal one through the lowest
    observed point."""
    if plane is None:
        return np.array([0.0, 0.0, 1.0]), -float(points[:, 2].min())
    normal = np.asarray(plane[0], dtype=float)
    scale = float(np.linalg.norm(normal))
    return normal / scale, float(plane[1]) / scale


def _with_twins(T, width, opening, quality, collisions, kind, source) -> GraspCandidates:
    """The candidates and, after them, each one turned 180 deg about its approach (the
    fingers swapped: the same grasp, another wrist angle for the IK)."""
    twin = T.copy()
    twin[:, :3, :2] *= -1.0
    both = np.concatenate
    kinds = both([kind, kind])
    return GraspCandidates(
        T_world_grasp=both([T, twin]),
        template_index=kinds,
        source_index=both([source, source]),
        width=both([width, width]),
        opening=both([opening, opening]),
        robustness=both([quality, quality]),
        collisions=both([collisions, collisions]),
        name=tuple(KINDS[k] for k in kinds),
    )


def _failure(stats: dict, *, fits: int, on_table: int, timing: dict) -> PlanFailure:
    """No candidate left: NOT_GRASPABLE_AS_PLACED if the table blocks every grasp that fits
    the opening, else NO_GRASP_FOUND, with the count of each rejection."""
    why = ", ".join(f"{v} {k}" for k, v in stats.items() if k != "sampled" and v)
    if fits and on_table == fits:
        return PlanFailure(
            PlanFailureReason.NOT_GRASPABLE_AS_PLACED,
            f"every one of the {fits} closing lines that fits the opening meets the table "
            f"({stats['sampled']} frames sampled: {why})",
            timing_ms=timing,
        )
    if fits == 0 and stats[WIDE]:
        what = (
            f"no closing line across the observed points spans less than the "
            f"{100 * MAX_WIDTH:.1f} cm the gripper closes across"
        )
    else:
        what = "no grasp frame passes the checks"
    return PlanFailure(
        PlanFailureReason.NO_GRASP_FOUND,
        f"{what} ({stats['sampled']} frames sampled: {why})",
        timing_ms=timing,
    )
