"""`flowgrasp place`: pick one object and set it down upright at a target on the table.

The pick is the pipeline's (``Pipeline.attempt``: perceive, estimate, plan, execute). Once
it holds its object, the place is planned from what the robot knows, never the simulator's
truth: the in-hand pose from the same pose estimate the grasp was planned with, the table's
height from the perceived table plane (``grasping.place.plan_place``); the arm sets the
object down in a guarded descent (``envs.place.execute_place``). The simulator's truth
judges the result afterwards (``envs.place.judge_place``), as the evaluations do.

The target: ``--x`` / ``--y`` on the table (default: drawn from the seed, away from where
the object stood) and ``--yaw-deg``, the yaw of the object's canonical x axis (a mug's
handle, a box's long side); by default drawn from the seed for mugs and boxes, left free
for the others. Exits 0 whenever it ran (the outcome is reported, not an exit code).
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flowgrasp.options import PipelineOptions, check_output_file, check_seed
from flowgrasp.pipeline import Attempt, Perceived, Pipeline, PipelineConfig, format_attempt

__all__ = [
    "LastPlan",
    "PlaceTaskConfig",
    "look_in_hand",
    "pick_and_place",
    "place_after_pick",
    "place_target",
    "prepare_place",
    "run",
]

YAW_CATEGORIES = ("mug", "box")
"""Categories whose yaw the default target fixes (a handle, a long side)."""
TARGET_X = (0.35, 0.65)
TARGET_Y = (-0.35, 0.35)
"""Where default targets are drawn (world metres: the arm's comfortable reach)."""
MIN_MOVE = 0.12
"""A default target lies at least this far from where the object stood, metres."""


@dataclass(frozen=True)
class PlaceTaskConfig(PipelineOptions):
    """Options of `flowgrasp place` (the pipeline's, ``flowgrasp.options.PipelineOptions``,
    and these)."""

    seed: int = 0
    """Scene seed: the object, its pose, the camera and the default target."""
    category: str | None = None
    """Category of the object (default: any, drawn from the seed)."""
    x: float | None = None
    """Target position on the table, world x, metres (with --y; default: from the seed)."""
    y: float | None = None
    """Target position on the table, world y, metres."""
    yaw_deg: float | None = None
    """Yaw of the object's canonical x axis at the target, degrees (default: drawn from the
    seed for mugs and boxes, any yaw for the others)."""
    any_yaw: bool = False
    """Leave the yaw free whatever the category (upright at the position is enough)."""
    in_hand_look: bool = False
    """Look at the held object once lifted and plan the place from that estimate of it in
    the hand (``look_in_hand``); off: from the estimate the grasp was planned with."""
    json: Path | None = None
    """Also write the pick and the place as JSON to this file."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check_seed(self.seed)
        if (self.x is None) != (self.y is None):
            raise ValueError("give the target as --x and --y together (or neither)")
        for name in ("x", "y", "yaw_deg"):
            value = getattr(self, name)
            if value is not None and not math.isfinite(float(value)):
                raise ValueError(f"--{name.replace('_', '-')} must be a finite number, got {value}")
        if self.yaw_deg is not None and self.any_yaw:
            raise ValueError("--yaw-deg fixes the yaw and --any-yaw frees it: give one")
        if self.category is not None:
            from envs.categories import get_category

            get_category(self.category)
        check_output_file(self.json, flag="--json")
        PipelineConfig.of(self)  # the pipeline's own checks


def place_target(
    seed: int,
    category: str,
    xy_start: np.ndarray,
    *,
    x: float | None = None,
    y: float | None = None,
    yaw_deg: float | None = None,
    any_yaw: bool = False,
):
    """The ``grasping.place.PlaceTarget`` of episode ``seed`` for an object of ``category``
    that stood at ``xy_start`` ((2,) metres; the robot's estimate of it): at ``x``, ``y`` if
    given, else drawn from the seed at least ``MIN_MOVE`` away; the yaw ``yaw_deg`` if
    given, else drawn from the seed for ``YAW_CATEGORIES`` unless ``any_yaw``."""
    from grasping.place import PlaceTarget

    rng = np.random.default_rng([seed, 17])
    if x is None:
        for _ in range(100):
            xy = np.array([rng.uniform(*TARGET_X), rng.uniform(*TARGET_Y)])
            if np.linalg.norm(xy - xy_start) >= MIN_MOVE:
                break
    else:
        xy = np.array([x, y])
    yaw = None
    if yaw_deg is not None:
        yaw = math.radians(yaw_deg)
    elif not any_yaw and category in YAW_CATEGORIES:
        yaw = float(rng.uniform(-math.pi, math.pi))
    return PlaceTarget(xy=(float(xy[0]), float(xy[1])), yaw=yaw)


class LastPlan:
    """Keeps what the pick's last plan was made from (the pipeline's observer hooks): the
    frame, the target, the grasp and the 'world' estimate the grasp was planned with, taken
    when it was planned (the oracle planner's truth is the object's pose then, not once it
    is lifted in the hand)."""

    def __init__(self, pipeline: Pipeline) -> None:
        self.pipeline = pipeline
        self.frame: Perceived | None = None
        self.target: int | None = None
        self.plan = None
        self.estimate_world = None

    def perceived(self, scene, perceived) -> None:
        self.frame = perceived

    def sliding(self, scene, perceived, target, plan) -> None:
        pass  # the slide is no grasp: what is kept is planned after it

    def planned(self, scene, perceived, target, plan) -> None:
        self.frame, self.target, self.plan = perceived, target, plan
        self.estimate_world = self.pipeline.world_estimate(scene, perceived, target)

    def finished(self, scene, record) -> None:
        pass


IN_HAND_GATE = 0.10
"""The look after the lift takes the instance whose estimated centre lies nearest where the
first estimate puts the held object now, if within this many metres."""


def look_in_hand(pipeline: Pipeline, scene, last: LastPlan, camera_pose, rng):
    """A look at the held object once lifted, for its pose in the hand: a fresh frame from
    ``camera_pose``; the instance of the first estimate's category whose estimated centre
    lies nearest (within ``IN_HAND_GATE``) where the first estimate and the hand's pose now
    (forward kinematics of the joints) put it. Returns (its 'world' estimate, the grasp
    re-expressed at the hand's pose now, a note for the record), or (None, None, the note)
    when no such instance is seen; the first estimate then stands. The object may have
    turned in the hand since the grasp closed (a mug pinched by its rim swings on the
    pinch), which the first estimate cannot know."""
    from geometry.rigid import invert
    from perception.evaluation.metrics import rotation_error

    first, grasp = last.estimate_world, last.plan
    T_hand = pipeline.planner.kinematics.fk(scene.panda.joint_positions())
    expected = T_hand @ invert(grasp.T_world_grasp) @ first.T_world_obj
    perceived = pipeline.perceive(scene, camera_pose, rng)
    best, best_distance = None, IN_HAND_GATE
    for obj in perceived.objects:
        if obj.estimate is None or obj.estimate.category != first.category:
            continue
        seen = pipeline.world_estimate(scene, perceived, obj.id)
        if seen is None:
            continue
        distance = float(np.linalg.norm(seen.T_world_obj[:3, 3] - expected[:3, 3]))
        if distance < best_distance:
            best, best_distance = seen, distance
    if best is None:
        note = {"taken": True, "used": False, "why": f"no {first.category} seen in the hand"}
        return None, None, note
    angle = math.degrees(rotation_error(expected[:3, :3], best.T_world_obj[:3, :3], first.symmetry))
    note = {"taken": True, "used": True, "moved_cm": 100.0 * best_distance, "turned_deg": angle}
    return best, dataclasses.replace(grasp, T_world_grasp=T_hand), note


def prepare_place(pipeline: Pipeline, scene, last: LastPlan, target_of, rng, *, camera_pose=None):
    """Plan the place of the object the pick holds, to ``target_of(category, xy_start)`` (a
    ``PlaceTarget``; from the estimate the grasp was planned with), after a look in the hand
    from ``camera_pose`` (``look_in_hand``; None: no look), and check its way down against
    what was observed. Returns (target, the ``PlacePlan`` or why there is none: a
    ``PlanFailure`` or the path check's reason, the place's estimate, the look's note)."""
    from envs.place import choose_place
    from grasping.place import plan_place
    from grasping.plan_types import PlanFailure

    perceived, target_id, grasp = last.frame, last.target, last.plan
    estimate_world = last.estimate_world  # the grasp's own, as it was planned
    target = target_of(estimate_world.category, estimate_world.T_world_obj[:2, 3])
    look = {"taken": False}
    if camera_pose is not None:
        seen, regrasp, look = look_in_hand(pipeline, scene, last, camera_pose, rng)
        if seen is not None:
            estimate_world, grasp = seen, regrasp
    plane = perceived.found.plane_world
    if plane is None:
        table_z = float(estimate_world.T_world_obj[2, 3] - 0.5 * estimate_world.size[2])
    else:  # the perceived table's height under the target
        n, d = plane[:3], float(plane[3])
        table_z = -(d + n[0] * target.xy[0] + n[1] * target.xy[1]) / n[2]
    plans = plan_place(
        estimate_world,
        grasp,
        target,
        kinematics=pipeline.planner.kinematics,
        q_current=scene.panda.joint_positions(),
        rng=rng,
        table_z=table_z,
    )
    if isinstance(plans, PlanFailure):
        return target, plans, estimate_world, look
    plane_world = None if plane is None else (plane[:3], float(plane[3]))
    plan, blocked = choose_place(
        scene,
        plans,
        obstacle_points_world=perceived.obstacle_points(target_id),
        table_plane_world=plane_world,
        execution=pipeline.config.execution_config(),
    )
    return target, blocked if plan is None else plan, estimate_world, look


def place_after_pick(
    pipeline: Pipeline, scene, last: LastPlan, target_of, rng, *, camera_pose=None
):
    """``prepare_place``, then the place run. Returns (target, the plan, the execution's
    result, the look's note), or (target, why there is no plan, None, the look's note)."""
    from envs.place import execute_place
    from grasping.place import PlacePlan

    target, plan, _, look = prepare_place(
        pipeline, scene, last, target_of, rng, camera_pose=camera_pose
    )
    if not isinstance(plan, PlacePlan):
        return target, plan, None, look
    held = last.frame.object(last.target).body_id
    execution = pipeline.config.execution_config()
    result = execute_place(scene, plan, held_body=held, execution=execution)
    return target, plan, result, look


def pick_and_place(
    pipeline: Pipeline,
    seed: int,
    *,
    category: str | None,
    target_of,
    in_hand_look: bool = False,
) -> dict:
    """One episode: a single object of ``category`` (None: drawn from the seed) picked and
    set down at ``target_of(category, xy_start)``, after a look at it in the hand from the
    pick's camera (``look_in_hand``) if ``in_hand_look``. Returns {"seed",
    "category" (the truth's), "pick" (the ``Attempt`` as a dict), "place": {"target",
    "outcome" (PLACED, MISPLACED, COLLISION, NO_PLACE_PLAN, or NOT_PICKED), "reason",
    "in_hand_look" (taken, used, and how far the held object moved and turned from where
    the first estimate put it), and, once set down, "verdict", "distance_m", "angle_deg",
    "confidence", "contact"}}."""
    from envs.place import judge_place

    scene = pipeline.new_scene(seed, kind="single", num_objects=1, category=category)
    truly = scene.objects[0].category if scene.objects else ""
    last = LastPlan(pipeline)
    rng = np.random.default_rng([seed, 13, 0])
    record: Attempt = pipeline.attempt(
        scene, seed=seed, index=0, rng=rng, observer=last, keep_held=True
    )
    out = {"seed": seed, "category": truly, "pick": record.to_dict()}
    if not record.success or last.plan is None:
        out["place"] = {"outcome": "NOT_PICKED", "reason": f"the pick: {record.outcome}"}
        return out
    camera = pipeline.camera_pose(seed, 0, record.looks - 1) if in_hand_look else None
    target, plan, result, look = place_after_pick(
        pipeline, scene, last, target_of, rng, camera_pose=camera
    )
    where = {"xy": list(target.xy), "yaw": target.yaw}
    if result is None:
        why = plan if isinstance(plan, str) else plan.detail
        out["place"] = {
            "target": where,
            "outcome": "NO_PLACE_PLAN",
            "reason": why,
            "in_hand_look": look,
        }
        return out
    body = last.frame.object(last.target).body_id
    verdict = judge_place(scene, body, target, scene.object(body).symmetry)
    # An arm stopped by a collision set nothing down, wherever the object is.
    outcome = "COLLISION" if not result.placed else "PLACED" if verdict.success else "MISPLACED"
    out["place"] = {
        "target": where,
        "outcome": outcome,
        "reason": result.reason,
        "in_hand_look": look,
        "verdict": verdict.reason,
        "distance_m": verdict.distance_m,
        "angle_deg": verdict.angle_deg,
        "confidence": plan.confidence,
        "contact": result.contact,
    }
    return out


def run(cfg: PlaceTaskConfig) -> int:
    pipeline = Pipeline(PipelineConfig.of(cfg))
    _ = pipeline.estimator, pipeline.perception
    print(
        f"flowgrasp place: seed {cfg.seed}, perception {cfg.perception}, estimator "
        f"{cfg.estimator}, planner {cfg.planner}, {cfg.num_candidates} candidates"
    )

    def target_of(category, xy_start):
        return place_target(
            cfg.seed,
            category,
            xy_start,
            x=cfg.x,
            y=cfg.y,
            yaw_deg=cfg.yaw_deg,
            any_yaw=cfg.any_yaw,
        )

    out = pick_and_place(
        pipeline,
        cfg.seed,
        category=cfg.category,
        target_of=target_of,
        in_hand_look=cfg.in_hand_look,
    )
    print(format_attempt(Attempt(**out["pick"])), flush=True)
    place = out["place"]
    if place["outcome"] == "NOT_PICKED":
        print("place: not tried (the pick did not hold its object)")
    else:
        yaw = place["target"]["yaw"]
        x, y = place["target"]["xy"]
        where = f"({x:.3f}, {y:.3f}) m, " + (
            "any yaw" if yaw is None else f"yaw {math.degrees(yaw):.0f} deg"
        )
        if place["outcome"] == "NO_PLACE_PLAN":
            print(f"place at {where}: NO_PLACE_PLAN ({place['reason']})")
        else:
            print(
                f"place at {where}: {place['outcome']} | {place['reason']} | "
                f"{place['verdict']} | samples agreeing {place['confidence']:.2f}"
            )
    if cfg.json is not None:
        cfg.json.parent.mkdir(parents=True, exist_ok=True)
        cfg.json.write_text(json.dumps(out, indent=2))
    return 0
