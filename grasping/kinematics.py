"""Panda arm kinematics for planning: FK and batched IK with pytorch-kinematics.

The chain runs from ``panda_link0`` (the robot base) to ``panda_grasptarget``, the point
between the finger pads 0.105 m past ``panda_hand``: its z axis is the approach direction
(palm towards fingertips) and its y axis the closing direction (the fingers travel along
+-y). Seven revolute joints; the fingers are not part of the chain.

All candidates of one plan are solved together: one batched ``PseudoInverseIK`` solve for
the pre-grasps (warm-started from the current joints), one for waypoints along every
straight approach down to the grasp (warm-started from those pre-grasps) and one for the
lifts. A candidate is kept only if our own FK of its configurations reaches every goal
within tolerance, every joint is inside its limits and the joint-space approach stays on
the straight line.
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytorch_kinematics as pk
import torch

from geometry.rigid import invert
from grasping import panda_ik
from grasping.frames import rotation_angle

ARM_DOF = 7
Q_READY = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
"""The Panda's usual ready configuration, radians (joints 1-7)."""


def panda_urdf_path() -> Path:
    """The Panda URDF shipped in the ``pybullet_data`` package.

    Found through the import system without importing ``pybullet_data`` or PyBullet, so that
    planning stays free of the simulator.
    """
    spec = importlib.util.find_spec("pybullet_data")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError("the pybullet_data package (shipped with pybullet) is missing")
    return Path(next(iter(spec.submodule_search_locations))) / "franka_panda" / "panda.urdf"


@contextlib.contextmanager
def single_threaded():
    """Run torch single-threaded for the duration. Planning works on many small tensors
    (thousands of 6x7 Jacobians, probe batches of ~1M points), where intra-op threads mostly
    add synchronisation: on a busy two-core machine one plan took seconds with two threads
    and a few hundred milliseconds with one."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def _build_chain(urdf: bytes) -> pk.SerialChain:
    # The URDF parser writes one "Unknown tag" line per tag it does not model (<material>
    # inside <collision>, <contact>); they are harmless, so drop exactly those and pass any
    # other message through.
    captured = io.StringIO()
    with contextlib.redirect_stderr(captured):
        chain = pk.build_serial_chain_from_urdf(urdf, "panda_grasptarget")
    for line in captured.getvalue().splitlines():
        if line and not line.startswith("Unknown tag"):
            print(line, file=sys.stderr)
    return chain


@dataclass(frozen=True)
class GraspIK:
    """Joint configurations for K candidate grasps, radians.

    ``q_approach``: (K, W, 7) waypoints on the straight approach, from the pre-grasp (first)
    to the grasp (last); ``q_lift``: (K, 7); ``ok``: (K,) True where every configuration
    reaches its goal within tolerance and inside the joint limits, and joint interpolation
    between the waypoints stays on the approach line; rows where ``ok`` is False are
    undefined.
    """

    q_approach: np.ndarray
    q_lift: np.ndarray
    ok: np.ndarray
    timing_ms: dict[str, float] = field(default_factory=dict)
    """Milliseconds of the stages: 'ik_pregrasp', 'ik_approach' (the waypoint solve),
    'fk_check' (the branch and straight-line checks), 'ik_lift'."""

    @property
    def q_pregrasp(self) -> np.ndarray:
        """(K, 7) joints at the pre-grasp."""
        return self.q_approach[:, 0]

    @property
    def q_grasp(self) -> np.ndarray:
        """(K, 7) joints at the grasp."""
        return self.q_approach[:, -1]


class PandaKinematics:
    """FK and batched IK of the Panda arm to ``panda_grasptarget``, in the world frame."""

    def __init__(
        self,
        *,
        T_world_base: np.ndarray | None = None,
        pos_tolerance: float = 2e-3,
        rot_tolerance: float = np.deg2rad(1.0),
        line_tolerance: float = 5e-3,
        num_seeds: int = 4,
        max_iterations: int = 30,
        solver: str = "analytic",
        num_q7: int = 12,
    ) -> None:
        """
        Args:
            T_world_base: (4, 4) pose of ``panda_link0`` in the world; identity if None.
            pos_tolerance: largest accepted FK position error of a solution, metres.
            rot_tolerance: largest accepted FK orientation error, radians.
            line_tolerance: largest accepted distance of the approach (joint interpolation
                between its IK waypoints) from its straight line, metres. The lift is not
                held to a line: once the object is held, a few millimetres do not matter.
            num_seeds: IK seeds per goal (the current joints, the ready pose, and
                perturbations of the current joints). Warm starts converge from few
                seeds; 8 seeds and 60 iterations cost ~1.6x the planning time for no
                plan more on the benchmark scenes.
            max_iterations: iterations of the damped least-squares solver.
            solver: 'analytic' (``grasping.panda_ik``: closed form, the seventh joint
                swept over ``num_q7`` values and the current one, held along the
                approach) or 'numeric' (pytorch-kinematics' ``PseudoInverseIK`` from
                ``num_seeds`` seeds, ``max_iterations`` iterations; the older solver).
            num_q7: analytic: values of the seventh joint tried per pre-grasp and lift
                (spread over its range, besides the current value).
        """
        if solver not in ("analytic", "numeric"):
            raise ValueError(f"unknown IK solver {solver!r}; expected 'analytic' or 'numeric'")
        if num_q7 < 1:
            raise ValueError(f"num_q7 must be >= 1, got {num_q7}")
        self.solver = solver
        self.num_q7 = num_q7
        self.T_world_base = np.eye(4) if T_world_base is None else np.asarray(T_world_base)
        self.pos_tolerance = pos_tolerance
        self.rot_tolerance = rot_tolerance
        self.line_tolerance = line_tolerance
        self.num_seeds = num_seeds
        self.max_iterations = max_iterations
        self.chain = _build_chain(panda_urdf_path().read_bytes()).to(dtype=torch.float64)
        self.joint_lower = self.chain.low.numpy().copy()
        self.joint_upper = self.chain.high.numpy().copy()

    def fk(self, q: np.ndarray) -> np.ndarray:
        """``T_world_grasptarget`` (..., 4, 4) for joints q (..., 7), radians (numpy, the
        URDF's transforms: ``grasping.panda_ik.fk``, the chain's FK to 1e-7 m)."""
        return self.T_world_base @ panda_ik.fk(q)

    def chain_fk(self, q: np.ndarray) -> np.ndarray:
        """``fk`` by pytorch-kinematics' chain (the reference the numpy FK is tested on)."""
        q = np.asarray(q, dtype=float)
        flat = torch.as_tensor(q.reshape(-1, ARM_DOF), dtype=torch.float64)
        T_base_grasp = self.chain.forward_kinematics(flat).get_matrix().numpy()
        return (self.T_world_base @ T_base_grasp).reshape(*q.shape[:-1], 4, 4)

    def within_limits(self, q: np.ndarray) -> np.ndarray:
        """(...) True where every joint of q (..., 7) lies inside the URDF limits."""
        eps = 1e-6
        return np.all((q >= self.joint_lower - eps) & (q <= self.joint_upper + eps), axis=-1)

    def _seeds(self, q_current: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        num_random = max(self.num_seeds - 2, 0)
        noise = rng.normal(0.0, 0.4, size=(num_random, ARM_DOF))
        seeds = np.concatenate([q_current[None], Q_READY[None], q_current + noise])
        return np.clip(seeds[: self.num_seeds], self.joint_lower, self.joint_upper)

    def _solve(self, T_world_goal: np.ndarray, seeds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One batched solve of N goals (N, 4, 4) from seeds (R, 7) shared by every goal or
        (N, R, 7) per goal -> joints (N, R, 7) and validity (N, R): FK within tolerance of
        the goal and every joint inside its limits."""
        T_base_goal = invert(self.T_world_base) @ T_world_goal
        seeds_t = torch.as_tensor(seeds, dtype=torch.float64)
        solver = pk.PseudoInverseIK(
            self.chain,
            retry_configs=seeds_t.reshape(-1, ARM_DOF)[: seeds_t.shape[-2]],
            pos_tolerance=self.pos_tolerance / 4,
            rot_tolerance=self.rot_tolerance / 4,
            max_iterations=self.max_iterations,
        )
        if seeds_t.ndim == 3:
            # solve() takes per-goal seeds (N, R, 7); only the constructor insists on the
            # shared (R, 7) form, so the per-goal warm starts are set after it.
            solver.initial_config = seeds_t
        with single_threaded():
            sol = solver.solve(pk.Transform3d(matrix=torch.as_tensor(T_base_goal)))
        q = sol.solutions.numpy().copy()
        T_world_reached = self.fk(q)
        pos_err = np.linalg.norm(
            T_world_reached[..., :3, 3] - T_world_goal[:, None, :3, 3], axis=-1
        )
        rot_err = rotation_angle(T_world_reached[..., :3, :3], T_world_goal[:, None, :3, :3])
        valid = (
            (pos_err <= self.pos_tolerance)
            & (rot_err <= self.rot_tolerance)
            & self.within_limits(q)
        )
        return q, valid

    def _analytic(
        self, T_world_goal: np.ndarray, q7: np.ndarray, q_reference: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Closed-form configurations of N goals (N, 4, 4) for seventh-joint values q7
        (N, S): joints (N, S, 7), the branch nearest ``q_reference`` (N, S, 7) of each, and
        validity (N, S): FK within tolerance and every joint inside its limits."""
        T_base_goal = invert(self.T_world_base) @ T_world_goal
        branches = panda_ik.ik_branches(T_base_goal[:, None], q7)  # (N, S, 8, 7)
        finite = np.all(np.isfinite(branches), axis=-1)
        inside = finite & self.within_limits(np.where(finite[..., None], branches, 0.0))
        cost = np.linalg.norm(branches - q_reference[:, :, None], axis=-1)
        cost = np.where(inside, cost, np.inf)
        pick = np.argmin(cost, axis=-1)
        q = np.take_along_axis(branches, pick[..., None, None], axis=-2)[..., 0, :]
        found = np.isfinite(np.take_along_axis(cost, pick[..., None], axis=-1)[..., 0])
        q = np.where(found[..., None], q, 0.0)
        T = panda_ik.fk(q)
        T_goal = T_base_goal[:, None]
        pos_err = np.linalg.norm(T[..., :3, 3] - T_goal[..., :3, 3], axis=-1)
        rot_err = rotation_angle(T[..., :3, :3], T_goal[..., :3, :3])
        valid = found & (pos_err <= self.pos_tolerance) & (rot_err <= self.rot_tolerance)
        return q, valid

    def _q7_grid(self, q7_now: np.ndarray) -> np.ndarray:
        """(N, 1 + num_q7) seventh-joint values: the given ones (N,), then a grid over the
        joint's range."""
        grid = np.linspace(self.joint_lower[6], self.joint_upper[6], self.num_q7 + 2)[1:-1]
        return np.concatenate([q7_now[:, None], np.broadcast_to(grid, (len(q7_now), len(grid)))], 1)

    def _line_deviation(self, q_path: np.ndarray, num: int = 4) -> np.ndarray:
        """(...) largest distance of FK along piecewise joint interpolation of the waypoints
        q_path (..., W, 7) from the straight segment between the path's end poses, metres."""
        s = np.linspace(0.0, 1.0, num, endpoint=False)[:, None]
        q = q_path[..., :-1, None, :] + s * (q_path[..., 1:, None, :] - q_path[..., :-1, None, :])
        q = np.concatenate([q.reshape(*q_path.shape[:-2], -1, ARM_DOF), q_path[..., -1:, :]], -2)
        p = self.fk(q)[..., :3, 3]
        p_a, p_b = p[..., :1, :], p[..., -1:, :]
        d = p_b - p_a
        u = np.sum((p - p_a) * d, -1) / np.maximum(np.sum(d * d, -1), 1e-12)
        off = p - (p_a + np.clip(u, 0.0, 1.0)[..., None] * d)
        return np.linalg.norm(off, axis=-1).max(axis=-1)

    def solve_grasps(
        self,
        *,
        T_world_pregrasp: np.ndarray,
        T_world_grasp: np.ndarray,
        T_world_lift: np.ndarray,
        q_current: np.ndarray,
        rng: np.random.Generator,
        num_waypoints: int = 4,
        num_chained: int = 3,
    ) -> GraspIK:
        """Approach waypoints and lift configurations for K candidates.

        Three batched solves, each over all K candidates, chained by warm starts:

        1. pre-grasps from shared seeds (the current joints, the ready pose, perturbations
           of the current joints);
        2. ``num_waypoints`` poses evenly along each straight approach, the grasp last, each
           seeded by the candidate's ``num_chained`` pre-grasp solutions nearest the current
           joints; a seed is kept only if its waypoints form one continuous arm branch whose
           joint interpolation stays on the approach line (checked by FK);
        3. lifts, seeded by the chosen grasp and pre-grasp solutions.

        Args:
            T_world_pregrasp, T_world_grasp, T_world_lift: (K, 4, 4) goals for
                ``panda_grasptarget``; pre-grasp and grasp differ only in position.
            q_current: (7,) current arm joints.
            rng: draws the seed perturbations.
            num_waypoints: IK waypoints after the pre-grasp along the approach.
            num_chained: pre-grasp solutions per candidate that seed the approach solve.
        """
        num = len(T_world_grasp)
        rows = np.arange(num)
        q_current = np.asarray(q_current, dtype=float)
        if num == 0:
            return GraspIK(
                np.zeros((0, num_waypoints + 1, ARM_DOF)), np.zeros((0, ARM_DOF)), np.zeros(0, bool)
            )
        timing: dict[str, float] = {}
        tick = time.perf_counter()
        if self.solver == "analytic":
            q7 = self._q7_grid(np.full(num, q_current[6]))
            reference = np.broadcast_to(q_current, q7.shape + (ARM_DOF,))
            q_pre, ok_pre = self._analytic(T_world_pregrasp, q7, reference)
        else:
            q_pre, ok_pre = self._solve(T_world_pregrasp, self._seeds(q_current, rng))
        timing["ik_pregrasp"] = 1e3 * (time.perf_counter() - tick)
        cost_pre = np.where(ok_pre, np.linalg.norm(q_pre - q_current, axis=-1), np.inf)
        best_pre = np.argsort(cost_pre, axis=1, kind="stable")[:, :num_chained]
        q_pre = q_pre[rows[:, None], best_pre]
        cost_pre = cost_pre[rows[:, None], best_pre]
        chained = q_pre.shape[1]

        fractions = np.arange(1, num_waypoints + 1) / num_waypoints
        T_way = np.repeat(T_world_grasp[:, None], num_waypoints, axis=1)
        step = T_world_grasp[:, None, :3, 3] - T_world_pregrasp[:, None, :3, 3]
        T_way[..., :3, 3] = T_world_pregrasp[:, None, :3, 3] + fractions[:, None] * step
        tick = time.perf_counter()
        if self.solver == "analytic":
            # The seventh joint held along the approach; each waypoint takes the branch
            # nearest the one before it.
            q_way, ok_way, previous = [], np.ones((num, chained), bool), q_pre
            for j in range(num_waypoints):
                q_j, ok_j = self._analytic(T_way[:, j], q_pre[..., 6], previous)
                q_way.append(q_j)
                ok_way &= ok_j
                previous = q_j
            q_way = np.stack(q_way, axis=2)  # (K, chained, W, 7)
        else:
            seeds = np.repeat(q_pre[:, None], num_waypoints, axis=1).reshape(-1, chained, ARM_DOF)
            q_way, ok_way = self._solve(T_way.reshape(-1, 4, 4), seeds)
            q_way = q_way.reshape(num, num_waypoints, chained, ARM_DOF).transpose(0, 2, 1, 3)
            ok_way = ok_way.reshape(num, num_waypoints, chained).all(axis=1)
        timing["ik_approach"] = 1e3 * (time.perf_counter() - tick)
        tick = time.perf_counter()
        q_path = np.concatenate([q_pre[:, :, None], q_way], axis=2)
        # One arm branch: no joint jumps between neighbouring waypoints.
        jump = np.abs(np.diff(q_path, axis=2)).max(axis=(2, 3))
        straight = self._line_deviation(q_path) <= self.line_tolerance
        valid = np.isfinite(cost_pre) & ok_way & straight & (jump < 0.5)
        cost = cost_pre + 2.0 * np.abs(np.diff(q_path, axis=2)).sum(axis=(2, 3))
        best = np.argmin(np.where(valid, cost, np.inf), axis=1)
        ok = valid[rows, best]
        q_path = q_path[rows, best]
        timing["fk_check"] = 1e3 * (time.perf_counter() - tick)

        tick = time.perf_counter()
        if self.solver == "analytic":
            q7 = self._q7_grid(q_path[:, -1, 6])
            reference = np.broadcast_to(q_path[:, -1:], q7.shape + (ARM_DOF,))
            q_lift, ok_lift = self._analytic(T_world_lift, q7, reference)
            cost_lift = np.where(ok_lift, np.linalg.norm(q_lift - q_path[:, -1:], axis=-1), np.inf)
            ok_lift = ok_lift & (cost_lift == cost_lift.min(axis=1, keepdims=True))
        else:
            q_lift, ok_lift = self._solve(T_world_lift, q_path[:, [-1, 0]])
        lift_best = np.argmax(ok_lift, axis=1)
        ok &= ok_lift[rows, lift_best]
        timing["ik_lift"] = 1e3 * (time.perf_counter() - tick)
        return GraspIK(q_approach=q_path, q_lift=q_lift[rows, lift_best], ok=ok, timing_ms=timing)
