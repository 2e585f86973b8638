"""Placing a held object at a target pose: where the hand must go, and how sure it can be.

A pick's plan says where the hand closed (``GraspPlan.T_world_grasp``) and the estimate
where the object was (``PoseEstimate.T_world_obj``), so the object sits in the hand at
``T_grasp_obj = inv(T_world_grasp) @ T_world_obj``. To set it down at ``T_world_target``
(upright: the canonical z axis up, on the table) the hand must reach
``T_world_target @ inv(T_grasp_obj)``. The target fixes a position on the table and, where
the task asks for one, the yaw of the object's canonical x axis (a mug's handle, a box's
long side); a yaw the object's symmetry makes equivalent (a box turned half a turn), or any
yaw when none is asked for, is as good, so the planner tries several and keeps the first
the arm reaches (one batched IK solve, ``PandaKinematics.solve_grasps``: pre-place above the
target, the straight descent, the retreat back up), and returns the reachable ones for the
executor to check against what it observed.

The estimate's samples say how sure the placement is: under sample ``s`` the object is in
the hand at ``inv(T_world_grasp) @ T_s`` and would land at ``T_target @ inv(T_fused) @ T_s``;
``PlacePlan.confidence`` is the weighted share of samples whose landing is within the
target's tolerance (symmetry-aware). World frame, metres, radians.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from geometry.rigid import invert, make_T, rot_z
from grasping.gripper import FINGER_THICKNESS, MAX_OPENING
from grasping.kinematics import PandaKinematics
from grasping.plan_types import GraspPlan, PlanFailure, PlanFailureReason
from perception.estimator import PoseEstimate
from perception.evaluation.metrics import rotation_error
from perception.symmetry import Symmetry

__all__ = [
    "PlaceConfig",
    "PlacePlan",
    "PlaceTarget",
    "landing_errors",
    "plan_place",
    "target_poses",
]


@dataclass(frozen=True)
class PlaceTarget:
    """Where a placed object must end: upright on the table at ``xy`` (world, metres), its
    canonical x axis at ``yaw`` (rad about world z), or at any yaw when ``yaw`` is None."""

    xy: tuple[float, float]
    yaw: float | None = None
    tolerance_m: float = 0.02
    """Largest distance of the placed object's centre from ``xy`` on the table."""
    tolerance_deg: float = 10.0
    """Largest symmetry-aware angle to the target orientation (to upright alone when
    ``yaw`` is None)."""

    def __post_init__(self) -> None:
        xy = tuple(float(v) for v in self.xy)
        if len(xy) != 2 or not all(math.isfinite(v) for v in xy):
            raise ValueError(f"a place target's xy must be two finite metres, got {self.xy!r}")
        object.__setattr__(self, "xy", xy)
        if self.yaw is not None and not math.isfinite(float(self.yaw)):
            raise ValueError(f"a place target's yaw must be finite radians, got {self.yaw!r}")
        if not (self.tolerance_m > 0 and self.tolerance_deg > 0):
            raise ValueError("a place target's tolerances must be positive")


@dataclass(frozen=True)
class PlaceConfig:
    """How a place is planned."""

    preplace_height: float = 0.10
    """The hand comes down the last ``preplace_height`` metres straight (world z)."""
    clearance: float = 0.01
    """The descent's end holds the object this far above the table (the guarded descent
    of ``envs.place`` stops earlier, at contact, if the estimate's size is too small)."""
    descent_past: float = 0.02
    """The descent is planned this much below the estimated resting height, so that a
    size estimated too large still reaches the table (the contact stop ends it)."""
    yaws: int = 16
    """Yaws tried when the target leaves the yaw free."""
    keep: int = 8
    """Reachable ways down returned, nearest the current joints first (the executor takes
    the first whose path is clear)."""


@dataclass(frozen=True)
class PlacePlan:
    """Where the hand goes to set the object down, and the joints that take it there."""

    T_world_target: np.ndarray
    """(4, 4) the object's pose the plan aims at (its canonical frame upright)."""
    T_grasp_obj: np.ndarray
    """(4, 4) the object in the hand, from the estimate's fused pose."""
    T_world_place: np.ndarray
    """(4, 4) ``panda_grasptarget`` at the descent's end."""
    q_preplace: np.ndarray
    """(7,) joints above the target."""
    q_descent: np.ndarray
    """(W, 7) joints along the straight descent, pre-place first."""
    q_retreat: np.ndarray
    """(7,) joints back above the target after the release."""
    checked_share: float
    """The share of the descent (from its top) that must keep clear of the table: down to
    the object held ``clearance`` above its rest; below, the hand is meant to come near
    the table and the guarded descent stops at contact."""
    release_opening: float
    """Finger opening of the release (``release_opening``): as wide as the held object
    lets the fingers go, never narrower than the grasp's approach opening."""
    confidence: float
    """Weighted share of the estimate's samples under which the object lands within the
    target's tolerance."""
    timing_ms: dict[str, float] = field(default_factory=dict)


def target_poses(
    target: PlaceTarget, symmetry: Symmetry, height: float, cfg: PlaceConfig
) -> np.ndarray:
    """(K, 4, 4) object poses that satisfy ``target`` equally, centre ``height`` above the
    world origin's plane: the asked yaw and those the symmetry makes equivalent while the
    object stays upright, or ``cfg.yaws`` yaws around the circle when any yaw will do (and
    each of them upside down, for an object its symmetry lets be turned over: a can)."""
    if target.yaw is None or symmetry.kind == "axis":
        yaws = np.arange(cfg.yaws) * (2 * np.pi / cfg.yaws) + (target.yaw or 0.0)
        rotations = rot_z(yaws)
        if symmetry.kind == "axis" and symmetry.flip:  # upside down is as upright (a can)
            rotations = np.concatenate([rotations, rotations @ _half_turn(symmetry.flip_axis)])
    else:
        base = rot_z(float(target.yaw))
        group = symmetry.rotation_matrices() if symmetry.kind == "discrete" else np.eye(3)[None]
        rotations = np.stack([base @ g for g in group])
    T = np.stack([make_T(R, np.array([*target.xy, height])) for R in rotations])
    return T


def _half_turn(axis) -> np.ndarray:
    """(3, 3) the rotation by pi about the unit ``axis``."""
    u = np.asarray(axis, dtype=float)
    u = u / np.linalg.norm(u)
    return 2.0 * np.outer(u, u) - np.eye(3)


def landing_errors(
    estimate_world: PoseEstimate, T_world_target: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """((M,) metres on the table, (M,) degrees) from ``T_world_target`` of where the object
    lands under each of the estimate's M samples when the hand moves as the fused pose says
    (symmetry-aware angles)."""
    T_fused = estimate_world.T_world_obj
    samples = estimate_world.samples_T_world_obj
    landed = T_world_target @ invert(T_fused) @ samples
    distance = np.linalg.norm(landed[:, :2, 3] - T_world_target[:2, 3], axis=1)
    angle = np.array(
        [
            math.degrees(rotation_error(T_world_target[:3, :3], T[:3, :3], estimate_world.symmetry))
            for T in landed
        ]
    )
    return distance, angle


def _confidence(
    estimate_world: PoseEstimate, T_world_target: np.ndarray, target: PlaceTarget
) -> float:
    distance, angle = landing_errors(estimate_world, T_world_target)
    if target.yaw is None:  # only upright counts: the angle of the canonical z axis
        up = estimate_world.samples_T_world_obj[:, :3, 2]
        R = T_world_target[:3, :3] @ invert(estimate_world.T_world_obj)[:3, :3]
        tilt = np.degrees(np.arccos(np.clip((up @ R.T)[:, 2], -1.0, 1.0)))
        flip = estimate_world.symmetry.kind == "axis" and estimate_world.symmetry.flip
        angle = np.minimum(tilt, 180.0 - tilt) if flip else tilt
    ok = (distance <= target.tolerance_m) & (angle <= target.tolerance_deg)
    logw = estimate_world.log_likelihoods
    if logw is None or not np.all(np.isfinite(logw)):
        weights = np.full(len(ok), 1.0 / len(ok))
    else:
        weights = np.exp(logw - logw.max())
        weights /= weights.sum()
    return float(weights[ok].sum())


RELEASE_KEEP_OFF = 0.005
"""How far a releasing finger's back stays off the far wall of an object held by its rim,
metres."""
CLOSE_RELEASE_KINDS = ("handle",)
"""Grasp kinds released at their approach opening only: the fingers around a mug's handle
opened wide would meet its body."""


def release_opening(grasp: GraspPlan, size: np.ndarray) -> float:
    """How wide the fingers open to let go of an object held by ``grasp`` whose estimated
    extents are ``size``: fully, except where the object itself bounds the fingers. A rim
    pinch's inner finger moves towards the far wall, whose inside lies about the smaller
    horizontal extent from the hand's centre: the finger's back (``FINGER_THICKNESS``) must
    stop ``RELEASE_KEEP_OFF`` short of it. A handle grasp opens as it approached. Never less
    than the approach opening: at that width the fingers went round the object, and a
    narrower release can leave both fingers pressing it (a rim pinch whose object turned in
    the hand on landing; the retreat then lifts it)."""
    opening = float(grasp.opening)
    if grasp.name in CLOSE_RELEASE_KINDS:
        return opening
    widest = MAX_OPENING
    if grasp.name == "rim":
        inside = float(min(size[0], size[1]))
        widest = 2.0 * (inside - FINGER_THICKNESS - RELEASE_KEEP_OFF)
    return float(np.clip(widest, opening, MAX_OPENING))


def plan_place(
    estimate_world: PoseEstimate,
    grasp: GraspPlan,
    target: PlaceTarget,
    *,
    kinematics: PandaKinematics,
    q_current: np.ndarray,
    rng: np.random.Generator,
    table_z: float,
    config: PlaceConfig | None = None,
) -> list[PlacePlan] | PlanFailure:
    """The hand's ways down to set the object of ``estimate_world`` (a 'world' estimate),
    held by ``grasp``, at ``target`` on the table top at height ``table_z``: up to
    ``config.keep`` reachable ones (equivalent target orientations), nearest the current
    joints first.

    ``q_current``: (7,) joints now (the lift); ``rng`` seeds the IK's seed perturbations.
    A ``PlanFailure`` (IK_FAILED) when no equivalent target pose is reachable.
    """
    cfg = config or PlaceConfig()
    tick = time.perf_counter()
    T_grasp_obj = invert(grasp.T_world_grasp) @ estimate_world.T_world_obj
    # Upright, the canonical frame's centre stands half the height above the table.
    rest = table_z + 0.5 * float(estimate_world.size[2])
    goals = target_poses(target, estimate_world.symmetry, rest + cfg.clearance, cfg)
    T_hand = goals @ invert(T_grasp_obj)
    T_low = T_hand.copy()
    T_low[:, 2, 3] -= cfg.clearance + cfg.descent_past
    T_high = T_hand.copy()
    T_high[:, 2, 3] += cfg.preplace_height
    ik = kinematics.solve_grasps(
        T_world_pregrasp=T_high,
        T_world_grasp=T_low,
        T_world_lift=T_high,
        q_current=q_current,
        rng=rng,
    )
    timing = {"place_ik": 1e3 * (time.perf_counter() - tick), **ik.timing_ms}
    if not ik.ok.any():
        return PlanFailure(
            PlanFailureReason.IK_FAILED,
            f"no way down to the target at {target.xy} m "
            f"({len(goals)} equivalent orientations tried): out of the arm's reach as held",
            timing_ms=timing,
        )
    ok = np.flatnonzero(ik.ok)
    cost = np.linalg.norm(ik.q_pregrasp[ok] - np.asarray(q_current), axis=1)
    timing["total"] = 1e3 * (time.perf_counter() - tick)
    return [
        PlacePlan(
            T_world_target=goals[k],
            T_grasp_obj=T_grasp_obj,
            T_world_place=T_low[k],
            q_preplace=ik.q_pregrasp[k],
            q_descent=ik.q_approach[k],
            q_retreat=ik.q_lift[k],
            checked_share=cfg.preplace_height
            / (cfg.preplace_height + cfg.clearance + cfg.descent_past),
            release_opening=release_opening(grasp, estimate_world.size),
            confidence=_confidence(estimate_world, goals[k], target),
            timing_ms=timing,
        )
        for k in ok[np.argsort(cost, kind="stable")][: cfg.keep]
    ]
