"""The slide pre-grasp in a pick: when the planner refuses an object as it lies
(``NOT_GRASPABLE_AS_PLACED``), press it towards a table edge (``grasping.slide`` plans it
from the pose estimate, ``envs.slide`` executes it under physics), perceive a fresh frame
and plan the grasp again, the table's edges now known to the planner; at most
``MAX_SLIDES`` strokes (a slide falls short by the slip, the next frame shows by how much).

The table's extent is the workcell's (the robot knows the table it stands on as it knows
its own base); everything about the object comes from the frames perceived.

Measured before this workcell (single boxes, development seeds 1-60, predicted perception,
robust planner, side edges 0.6 m from the base): 34 / 60 picked with or without the slide;
the 3 boxes slid found no reachable grasp: from outside the table the flange was beyond
the arm's reach, along the edge the forearm met the table's plane, and the 6 cm overhang
that a grasp along the edge needs left most boxes too short to slide.

Now the side edges lie 0.45 m from the base (``envs.scene.TABLE_Y``), the slide may slant
towards the base (``grasping.slide.HEADINGS``) and asks for 3.5 cm of overhang, which a
box's edge pinch takes (``grasping.templates``). On the refused boxes of development seeds
1-30 (single, predicted perception, robust planner): 3 of 8 are picked after the slide;
3 are too short for any drag (an 11 x 11 cm box cannot reach 3.5 cm past an edge with its
centre 1.5 cm inside), 2 are slid and then find no reachable grasp, or a path to it that
keeps the forearm off the table.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np

from envs.camera import look_at
from envs.execute import ExecutionResult, result_of_failure
from envs.panda import HOME_Q
from envs.scene import TABLE_X, TABLE_Y, TabletopScene
from envs.slide import execute_slide
from grasping.plan_types import GraspPlan, PlanFailure, PlanFailureReason
from grasping.slide import SlideRefusal, plan_slide
from grasping.support import TableExtent

if TYPE_CHECKING:
    from flowgrasp.pipeline import Perceived, Pipeline

MAX_SLIDES = 2
"""Strokes one pick may take before the object is given up as it then lies."""
TABLE_EXTENT = TableExtent(x=TABLE_X, y=TABLE_Y)
"""The table top's edges, world frame."""


def _plane(perceived: Perceived):
    plane = perceived.found.plane_world
    return None if plane is None else (plane[:3], float(plane[3]))


def _centre_world(perceived: Perceived, instance_id: int) -> np.ndarray:
    o = perceived.object(instance_id)
    T = perceived.T_world_cam
    return (o.points_cam @ T[:3, :3].T + T[:3, 3]).mean(axis=0)


@dataclasses.dataclass(frozen=True)
class SlideOutcome:
    """What the slides and the grasp after them came to."""

    result: ExecutionResult
    """The pick's result; its reason starts with what the slides did."""
    strokes: int
    """Slide strokes taken."""
    plan: GraspPlan | PlanFailure
    """The last plan: the grasp executed after the slides, or the last refusal."""
    perceived: Perceived
    """The last frame perceived (the first if nothing was slid)."""
    target: int
    """The object's instance id in ``perceived``."""


def slide_then_grasp(
    pipeline: Pipeline,
    scene: TabletopScene,
    perceived: Perceived,
    target: int,
    refused: PlanFailure,
    *,
    rng: np.random.Generator,
    camera_pose: np.ndarray,
    observer=None,
) -> SlideOutcome:
    """Slide instance ``target`` of ``perceived`` (refused as it lies with ``refused``) and
    grasp it from the frame perceived after (the camera at ``camera_pose``'s position (4,
    4), turned to where the object should be).

    The result's reason starts with what the slides did; a slide that cannot be planned
    leaves the refusal, its reason extended by why. ``observer`` (optional, the pick's) is
    told ``sliding(scene, perceived, target, plan)`` before each stroke (a
    ``grasping.slide.SlidePlan``), ``perceived(scene, perceived)`` of the frame after it and
    ``planned(scene, perceived, target, plan)`` of the grasp planned from that frame."""
    notes: list[str] = []
    strokes = 0
    failure: PlanFailure = refused
    while strokes < MAX_SLIDES:
        obj = perceived.object(target)
        if obj.estimate is None:
            notes.append("no pose estimate to plan a slide from")
            break
        points = perceived.obstacle_points(target)
        plan = plan_slide(
            obj.estimate.transformed(perceived.T_world_cam),
            table_extent=TABLE_EXTENT,
            scene_points_world=points,
            table_plane_world=_plane(perceived),
        )
        if isinstance(plan, SlideRefusal):
            notes.append(plan.detail)
            break
        if observer is not None:
            observer.sliding(scene, perceived, target, plan)
        slid = execute_slide(
            scene,
            plan,
            obstacle_points_world=points,
            table_plane_world=_plane(perceived),
            table_extent=TABLE_EXTENT,
        )
        notes.append(
            f"slide {strokes + 1} {plan.distance:.2f} m: {slid.outcome.name} ({slid.reason})"
        )
        if slid.dragged <= 0.0:
            break  # nothing was dragged: the frame would show the same
        strokes += 1
        expected = _centre_world(perceived, target) + plan.distance * plan.direction_world
        scene.panda.open_gripper()
        scene.panda.reset_joints(HOME_Q)
        scene.settle(check=False)
        # The camera turns to where the object should now be (the edge may lie outside
        # the view the pick began with).
        perceived = pipeline.perceive(scene, look_at(camera_pose[:3, 3], expected), rng)
        if not perceived.objects:
            notes.append("nothing seen after the slide")
            break
        target = min(
            (o.id for o in perceived.objects),
            key=lambda i: float(np.linalg.norm(_centre_world(perceived, i) - expected)),
        )
        grasp = pipeline.plan(
            scene, perceived, target, rng, table_extent=TABLE_EXTENT, resting=True
        )
        if observer is not None:
            observer.perceived(scene, perceived)
            observer.planned(scene, perceived, target, grasp)
        if isinstance(grasp, GraspPlan):
            result = pipeline.execute(scene, perceived, grasp, target, table_extent=TABLE_EXTENT)
            return SlideOutcome(_noted(result, notes), strokes, grasp, perceived, target)
        failure = grasp
        if grasp.reason != PlanFailureReason.NOT_GRASPABLE_AS_PLACED:
            break
    result = _noted(result_of_failure(failure), notes)
    return SlideOutcome(result, strokes, failure, perceived, target)


def _noted(result: ExecutionResult, notes: list[str]) -> ExecutionResult:
    """``result`` with what the slides did before it in its reason."""
    if not notes:
        return result
    return dataclasses.replace(result, reason="; ".join(notes) + "; then " + result.reason)
