"""The slide pre-grasp with the full Panda arm in PyBullet: press a flat object's top with
the closed fingertips and drag it over the table by friction alone.

``execute_slide`` runs a ``grasping.slide.SlidePlan`` under physics: no constraint, no
teleport, no attachment; the object moves only because the fingertips press on it and
rub. Before anything moves only what the robot knows is used (its links, the observed
points, the estimated table plane); while it moves, the force the fingertips feel (the sum
of their contacts' normal forces, what a wrist force sensor or the Panda's joint torque
estimate gives) closes the loop on the pressing depth.

1. Hand straight down, fingers closed; the joints for the drag line at the nominal depth
   (fingertips on the planned top) and ``max_depth`` below it come from the closed-form IK.
   The path current -> above the contact (direct, else via the raised ready pose), the
   descent and the drag are checked against the observed points (``PATH_IN_COLLISION``).
2. Go above the contact, descend until the fingertips press with ``press_force``
   (``NO_CONTACT`` if nothing pushes back down to ``max_depth``: nothing is there).
3. Drag along the line at ``slide_speed``, the depth adjusted every step (an integral loop
   on the force error) so the press stays near ``press_force``; lift off at the end.
   Any other link meeting something with more than ``contact_force`` stops the arm
   (``COLLISION``); fingertips that lose the object for ``lost_time`` (it slipped from
   under them or tipped over the edge) stop it too (``LOST_CONTACT``).

What decides it (measured on ``tests/envs/test_slide.py``'s 20 x 12 x 3 cm box of 0.6 kg
and friction 0.4, the heaviest and most slippery the box category draws, dragged 42 cm):

- Friction combines by product: finger 1.0 x object mu_o against table 0.6 x mu_o, so
  mu_o cancels and the fingertips drag the box iff F > 0.6 (m g + F), F > 1.5 m g
  (8.8 N here). At 5 N and at 8 N the fingertips rub over the box and leave it behind
  (``LOST_CONTACT`` after 12-17 cm); at the default 15 N it follows.
- It follows with a slip: contacts chatter (about one step in eight reads no force while
  the box bounces on the table's penetration recovery), and the box lags the fingertips
  by 1-3 cm over 42 cm (3-7 %) at 0.05 m/s with its short side along the drag, 4.7 cm
  (11 %) with its long side along it, pressed 3 cm behind its centre; by 4-9 cm at
  0.1 m/s. So a slide is planned from the perceived pose, and where it falls short the
  next frame shows it and a second, shorter stroke finishes it (the test's takes two).
- The position-controlled arm is stiff: 2 mm of commanded depth past contact presses
  13 N, 3 mm 73 N, 5 mm 193 N; so the depth is regulated on the sensed force.
- A 42 cm slide takes about 2,300 steps, 1.5-2 s of wall time here.
"""

from __future__ import annotations

import collections
import functools
from dataclasses import dataclass
from enum import IntEnum

import numpy as np
import pybullet as p

from envs.arm_geometry import ObservedObstacles, panda_model
from envs.motion import READY_Q, contact_watch, follow, interpolate
from envs.panda import FINGER_JOINTS
from envs.scene import TabletopScene
from geometry.rigid import make_T, rot_z
from grasping import panda_ik
from grasping.slide import DOWN, FINGERTIP_DEPTH, HAND_YAWS, SlidePlan
from grasping.support import TableExtent

_Q7_STEP = 0.15
"""Largest turn of the seventh joint between two 1 cm waypoints of the drag, rad."""


DRAG_CHECK_LIFT = 0.015
"""The drag is checked against the observed points with the fingertips this high above
the planned top, metres."""


class SlideOutcome(IntEnum):
    """What became of one slide."""

    SLID = 0
    """Pressed and dragged the whole distance, then lifted off."""
    IK_FAILED = 1
    """Some part of the path is outside the arm's reach with the hand straight down."""
    PATH_IN_COLLISION = 2
    """The path comes too close to what was observed: refused before moving."""
    COLLISION = 3
    """A link other than the fingertips hit something: the arm stopped there."""
    NO_CONTACT = 4
    """The fingertips went down to ``max_depth`` below the planned top without pressing."""
    LOST_CONTACT = 5
    """The fingertips lost the object during the drag: the arm stopped and lifted off."""


@dataclass(frozen=True)
class SlideConfig:
    """How a slide is executed."""

    press_force: float = 15.0
    """Normal force the fingertips keep while dragging, N."""
    slide_speed: float = 0.05
    """Speed of the drag, m/s."""
    approach_height: float = 0.08
    """The hand goes first this high above the contact, metres."""
    start_above: float = 0.01
    """The force-controlled descent starts with the fingertips this high above the planned
    top, metres (the top is estimated)."""
    max_depth: float = 0.015
    """Deepest the fingertips are sent below the planned top, metres: no press by then
    is ``NO_CONTACT``, a drag held there without force ``LOST_CONTACT``. Less than the
    thinnest flat object (2 cm), so that fingertips that slipped off do not press on the
    table and take it for the object."""
    descend_speed: float = 0.01
    """Fastest the depth changes, m/s."""
    force_gain: float = 2e-7
    """Depth change per step per newton of force error, metres (the integral loop)."""
    lost_time: float = 0.25
    """Seconds the fingertips may feel under a fifth of ``press_force`` mid-drag."""
    lift_height: float = 0.08
    """Lift off after the drag, metres."""
    joint_speed: float = 1.0
    """Largest joint speed on the way above the contact, rad/s."""
    path_resolution: float = np.deg2rad(3.0)
    """Largest joint change between two collision-checked configurations, rad."""
    path_margin: float = 0.005
    """Clearance the arm keeps from the observed points and the table plane, metres."""
    contact_force: float = 20.0
    """Net force on a link other than the fingers that stops the arm, N (as
    ``envs.execute.ExecutionConfig.contact_force``)."""


@dataclass(frozen=True)
class SlideResult:
    """The outcome of one slide and what the arm felt."""

    outcome: SlideOutcome
    reason: str
    dragged: float = 0.0
    """How far the fingertips dragged while pressing, metres."""
    mean_force: float = 0.0
    """Mean fingertip normal force over the drag, N."""
    steps: int = 0
    """Simulation steps taken."""


def _line_joints(
    plan: SlidePlan, q_reference: np.ndarray, depth: float, num: int, yaw: float
) -> np.ndarray | None:
    """(num, 7) joints along the drag with the fingertips ``depth`` below the contact's
    height and the hand at ``yaw``, each solved near the previous one with the seventh joint
    moving at most ``_Q7_STEP`` (so the arm never jumps branch mid-drag); None where a
    waypoint is out of reach so."""
    R = DOWN @ rot_z(yaw)
    s = np.linspace(0.0, plan.distance, num)
    tips = plan.contact_world + s[:, None] * plan.direction_world
    targets = tips + np.array([0.0, 0.0, FINGERTIP_DEPTH - depth])
    path, q = [], q_reference
    for target in targets:
        q7 = q[6] + np.linspace(-_Q7_STEP, _Q7_STEP, 7)
        solved, ok = panda_ik.solve(make_T(R, target)[None], q, q7_values=q7)
        if not ok[0]:
            return None
        q = solved[0]
        path.append(q)
    return np.array(path)


def _joints(plan: SlidePlan, cfg: SlideConfig, num: int):
    """The joints above the contact, along the line at the nominal and the deepest depth,
    and above the end, for the hand yaw (of ``HAND_YAWS``) that moves the arm least (None
    if none reaches it all)."""
    heading = float(np.arctan2(plan.direction_world[1], plan.direction_world[0]))
    best, best_motion = None, np.inf
    for yaw in heading + HAND_YAWS:
        R = DOWN @ rot_z(yaw)
        start = plan.contact_world + np.array([0.0, 0.0, FINGERTIP_DEPTH + cfg.approach_height])
        above, ok = panda_ik.solve(make_T(R, start)[None], READY_Q)
        if not ok[0]:
            continue
        nominal = _line_joints(plan, above[0], 0.0, num, yaw)
        deep = None if nominal is None else _line_joints(plan, nominal[0], cfg.max_depth, num, yaw)
        if deep is None:
            continue
        end = SlidePlan(plan.end_world, plan.direction_world, 1e-3)
        off = _line_joints(end, nominal[-1], -cfg.lift_height, 1, yaw)
        if off is None:
            continue
        motion = float(np.abs(np.diff(nominal, axis=0)).sum())
        if motion < best_motion:
            best, best_motion = (above[0], nominal, deep, off[0]), motion
    return best


def _fingertip_force(scene: TabletopScene) -> float:
    """Upward normal force on the fingers from everything they touch, N."""
    total = 0.0
    for link in FINGER_JOINTS:
        for contact in p.getContactPoints(
            bodyA=scene.panda.body_id, linkIndexA=link, physicsClientId=scene.client
        ):
            if contact[2] != scene.panda.body_id:
                total += contact[9] * contact[7][2]
    return total


def execute_slide(
    scene: TabletopScene,
    plan: SlidePlan,
    *,
    obstacle_points_world: np.ndarray,
    table_plane_world: tuple[np.ndarray, float] | None = None,
    config: SlideConfig | None = None,
    table_extent: TableExtent | None = None,
) -> SlideResult:
    """Run a slide in ``scene``; the physics decides where the object goes.

    Args:
        scene: the scene, its Panda at rest wherever it is.
        plan: where to press, which way and how far to drag.
        obstacle_points_world: (P, 3) observed points of everything but the object slid,
            world frame, metres (points on the arm are recognised and dropped).
        table_plane_world: the estimated support plane (n (3,), d), n . x + d = 0; None:
            only the points count.
        config: slide settings.
        table_extent: where the table plane holds (None: everywhere).
    """
    cfg = config or SlideConfig()
    if not (cfg.press_force > 0 and cfg.slide_speed > 0 and cfg.max_depth > 0):
        raise ValueError("press_force, slide_speed and max_depth must be positive")
    panda = scene.panda
    num = max(int(np.ceil(plan.distance / 0.01)) + 1, 2)
    joints = _joints(plan, cfg, num)
    if joints is None:
        return SlideResult(SlideOutcome.IK_FAILED, "no hand yaw reaches the whole slide")
    q_above, nominal, deep, q_off = joints

    model = panda_model()
    here = model.panda_frames(panda, panda.joint_positions()[None], finger_width=0.0)[0]
    obstacles = ObservedObstacles(
        obstacle_points_world,
        table_plane_world=table_plane_world,
        margin=cfg.path_margin,
        arm_frames=here,
        table_extent=table_extent,
    )

    def blocked(path: np.ndarray) -> str:
        return obstacles.first_collision(model.panda_frames(panda, path, finger_width=0.0))[1]

    step = cfg.path_resolution
    path = interpolate(panda.joint_positions(), q_above, step)
    if blocked(path):
        path = np.concatenate(
            [interpolate(path[0], READY_Q, step), interpolate(READY_Q, q_above, step)]
        )
    for name, part in (
        ("path above the contact", path),
        ("descent", interpolate(q_above, nominal[0], step)),
        # The fingertips touch the object's top on purpose: the drag is checked with
        # them raised off it (its own unsegmented edge pixels lie there).
        ("drag", nominal + (nominal - deep) * DRAG_CHECK_LIFT / cfg.max_depth),
        ("lift off", interpolate(nominal[-1], q_off, step)),
    ):
        why = blocked(part)
        if why:
            return SlideResult(SlideOutcome.PATH_IN_COLLISION, f"{name}: {why}")

    watch = functools.partial(contact_watch, scene, min_force=cfg.contact_force, target_body=None)
    panda.close_gripper()
    steps = 240
    duration = float(np.abs(np.diff(path, axis=0)).sum(axis=0).max()) / cfg.joint_speed
    more, hit = follow(panda, path, max(duration, 0.5), watch=watch(allow_fingers=False))
    steps += more
    if not hit:
        depth = -cfg.start_above
        more, hit = follow(
            panda, _at_depth(nominal, deep, 0, depth, cfg), 1.0, watch=watch(allow_fingers=True)
        )
        steps += more
    if hit:
        return SlideResult(SlideOutcome.COLLISION, f"{hit}: the arm stopped there", steps=steps)
    return _press_and_drag(scene, plan, nominal, deep, q_off, depth, steps, cfg, watch)


def _at_depth(nominal, deep, s: float, depth: float, cfg: SlideConfig) -> np.ndarray:
    """(1, 7) joints at waypoint position ``s`` (fractional index) and ``depth``."""
    knots = np.arange(len(nominal))
    q_nominal = np.array([np.interp(s, knots, nominal[:, j]) for j in range(7)])
    q_deep = np.array([np.interp(s, knots, deep[:, j]) for j in range(7)])
    return (q_nominal + depth / cfg.max_depth * (q_deep - q_nominal))[None]


def _press_and_drag(scene, plan, nominal, deep, q_off, depth, steps, cfg, watch):
    panda = scene.panda
    watch_links = watch(allow_fingers=True)
    rate = cfg.descend_speed / 240.0
    lost_steps = int(round(cfg.lost_time * 240))
    drag_steps = int(np.ceil(plan.distance / cfg.slide_speed * 240))
    last = len(nominal) - 1
    forces: list[float] = []
    recent: collections.deque = collections.deque(maxlen=lost_steps)
    s, pressing, outcome, reason = 0.0, False, SlideOutcome.SLID, ""
    for _ in range(drag_steps + 10 * 240):
        force = _fingertip_force(scene)
        # Down at full rate until the first press, then the integral loop on the force.
        change = cfg.force_gain * (cfg.press_force - force) if pressing else rate
        depth = min(depth + float(np.clip(change, -rate, rate)), cfg.max_depth)
        if not pressing:
            if force >= cfg.press_force:
                pressing = True
            elif depth >= cfg.max_depth:
                top = f"{1e3 * cfg.max_depth:.0f} mm below the planned top"
                outcome, reason = SlideOutcome.NO_CONTACT, f"nothing pressed back down to {top}"
                break
        else:
            forces.append(force)
            recent.append(force < 0.2 * cfg.press_force)
            if len(recent) == lost_steps and all(recent):
                outcome = SlideOutcome.LOST_CONTACT
                reason = f"the fingertips lost the object after {s / last * plan.distance:.2f} m"
                break
            if s >= last:
                break
            s = min(s + last / drag_steps, last)
        panda.set_arm_targets(_at_depth(nominal, deep, s, depth, cfg)[0])
        panda.step()
        steps += 1
        hit = watch_links()
        if hit:
            panda.set_arm_targets(panda.joint_positions())
            outcome, reason = SlideOutcome.COLLISION, f"{hit}: the arm stopped there"
            break
    dragged = s / last * plan.distance
    mean = float(np.mean(forces)) if forces else 0.0
    # Up and off whatever happened (from where the arm is, not from the plan's end).
    q_here = panda.joint_positions()
    lift = q_off if outcome == SlideOutcome.SLID else q_here + (nominal[0] - deep[0])
    steps += follow(panda, np.stack([q_here, lift]), 1.0)[0]
    if outcome == SlideOutcome.SLID:
        reason = f"dragged {dragged:.2f} m pressing {mean:.1f} N on average"
    return SlideResult(outcome, reason, dragged, mean, steps)
