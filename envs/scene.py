"""The tabletop world: a table, a fixed-base Panda at the world origin, and objects on top.

World frame: z up, the table top at z = ``TABLE_TOP_Z``, the robot base at the origin facing
+x, the table in front of it. A scene is fully determined by its seed: ``reset(seed)`` clears
the table, draws the objects and their poses from the seed (``envs.placement``) and lets
them settle.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as p

from envs.categories import ObjectInstance
from envs.object_cache import ensure_object_files, resolve_cache_dir
from envs.panda import HOME_Q, Panda
from envs.placement import (
    PILE_CENTRE,
    SceneConfig,
    SceneKind,
    bbox_corners,
    draw_kind,
    draw_layout,
    pile_box_side,
)
from envs.transforms import T_from_pos_quat_xyzw, pos_quat_xyzw_from_T
from geometry.rigid import apply, invert, make_T
from perception.symmetry import Symmetry

TABLE_TOP_Z = 0.0
"""Height of the table top, metres."""
TABLE_X = (-0.2, 1.0)
"""x range of the table top, metres (the robot base sits on it at the origin)."""
TABLE_Y = (-0.45, 0.45)
"""y range of the table top, metres: 90 cm wide, so that a flat box slid to a side edge is
within the arm's reach where it overhangs (``flowgrasp.pre_grasp``; at 0.6 m no grasp of
the overhang was reachable)."""
TIME_STEP = 1.0 / 240.0
SOLVER_ITERATIONS = 150
PILE_WALL_HEIGHT = 0.3
"""Height of the walls of the box a pile is dropped into, metres."""
PILE_DROP_STEPS = 240
"""Simulation steps (1 s) each pile object is given to come to rest before the next drops."""
PILE_SPREAD_DAMPING = 2.0
"""Angular damping of a pile's objects while it spreads once the box is gone (1/s)."""
DEFAULT_DAMPING = 0.04
"""PyBullet's default angular damping, restored once the pile is still."""


class OffTableError(RuntimeError):
    """Objects left the table top while the scene settled (``body_ids``: which)."""

    def __init__(self, message: str, *, body_ids: list[int]) -> None:
        super().__init__(message)
        self.body_ids = list(body_ids)


@dataclass(frozen=True, eq=False)
class SceneObject:
    """An object in the scene: its PyBullet body and what it is."""

    body_id: int
    instance: ObjectInstance
    T_com_obj: np.ndarray
    """(4, 4) canonical frame in the body's inertial (centre of mass) frame; fixed."""

    @property
    def category(self) -> str:
        return self.instance.category

    @property
    def size(self) -> np.ndarray:
        """(3,) bbox extents, metres."""
        return self.instance.size

    @property
    def symmetry(self) -> Symmetry:
        return self.instance.symmetry


class TabletopScene:
    """A PyBullet client holding the table, the Panda and the objects of one scene."""

    def __init__(
        self,
        seed: int | None = None,
        *,
        config: SceneConfig | None = None,
        gui: bool = False,
        with_robot: bool = True,
        cache_dir: str | Path | None = None,
    ) -> None:
        """Connect (headless unless ``gui``), build the world and, if ``seed`` is given,
        populate it with ``reset(seed)``. ``cache_dir``: the object mesh cache (None: the
        cache setting, ``envs.object_cache.default_cache_dir``)."""
        self.config = config or SceneConfig()
        self.with_robot = with_robot
        self.cache_dir = resolve_cache_dir(cache_dir)
        self.client = p.connect(p.GUI if gui else p.DIRECT)
        if gui:
            p.configureDebugVisualizer(p.COV_ENABLE_GUI, 0, physicsClientId=self.client)
        self.panda: Panda | None = None
        self.table_id = -1
        self.seed: int | None = None
        self.left_out: list[str] = []
        """The objects of the last ``reset`` that found no place on the table, each as
        'NAME (CATEGORY, X x Y x Z cm): why'."""
        self._objects: dict[int, SceneObject] = {}
        self.reset(seed)

    # -- building ------------------------------------------------------------------------
    def reset(
        self,
        seed: int | None = None,
        *,
        kind: SceneKind | None = None,
        instances: list[ObjectInstance] | None = None,
        rebuild: bool = False,
    ) -> list[SceneObject]:
        """Clear the table and re-home the robot; if ``seed`` is given, place objects drawn
        from it and let them settle.

        Args:
            seed: scene seed (None: an empty table).
            kind: 'single', 'clutter', 'packed' or 'pile' (``envs.placement``); None draws
                it with the config's fractions (with ``instances``: laid out as clutter).
                A pile's objects drop one by one into a box that is then taken away.
            instances: place these objects (poses drawn from ``seed``) instead of drawing
                instances from the config's categories.
            rebuild: restart the simulation from nothing (reloading the robot, ~0.1 s)
                instead of removing the objects. The same seed gives the same scene either
                way; a rebuild guarantees it even after bodies other than objects were added.
        Returns:
            The scene's objects.
        """
        if rebuild or self.table_id < 0:
            self._build_world()
        else:
            for body in list(self._objects):
                self.remove_object(body)
            if self.panda is not None:
                self.panda.reset_joints(HOME_Q)
        self.seed = seed
        self.left_out = []
        if seed is None:
            return []
        rng = np.random.default_rng(seed)
        if kind is None and instances is None:
            kind = draw_kind(self.config, rng)  # the draw draw_layout would make
        layout = draw_layout(self.config, rng, kind=kind, instances=instances, table_z=TABLE_TOP_Z)
        laid = {id(inst) for inst, _ in layout}
        self.left_out = [_left_out(i, self.config) for i in instances or () if id(i) not in laid]
        if kind == "pile":
            self._drop_pile(layout)
        else:
            for inst, T_world_obj in layout:
                self.add_object(inst, T_world_obj)
        self.settle()
        return self.objects

    def add_object(self, instance: ObjectInstance, T_world_obj: np.ndarray) -> SceneObject:
        """Add ``instance`` with its canonical frame at ``T_world_obj`` ((4, 4)); it must be
        above the table top. No physics step is taken."""
        T_world_obj = np.asarray(T_world_obj, dtype=float)
        x, y = T_world_obj[:2, 3]
        if not (TABLE_X[0] <= x <= TABLE_X[1] and TABLE_Y[0] <= y <= TABLE_Y[1]):
            raise ValueError(
                f"object placed off the table: centre (x, y) = ({x:.3f}, {y:.3f}) m is outside "
                f"the table top x {TABLE_X}, y {TABLE_Y}"
            )
        lowest = apply(T_world_obj, bbox_corners(instance.size))[:, 2].min()
        if lowest < TABLE_TOP_Z - 0.005:
            raise ValueError(
                f"object placed inside the table: its lowest point is at z = {lowest:.3f} m, "
                f"below the table top at {TABLE_TOP_Z} m"
            )
        visual_path, collision_path = ensure_object_files(instance, self.cache_dir)
        c = self.client
        com, R_obj_inertia, inertia = instance.mass_properties
        T_obj_com = make_T(R_obj_inertia, com)
        collision = p.createCollisionShape(
            p.GEOM_MESH, fileName=str(collision_path), physicsClientId=c
        )
        visual = p.createVisualShape(
            p.GEOM_MESH, fileName=str(visual_path), rgbaColor=instance.rgba, physicsClientId=c
        )
        position, quat_xyzw = pos_quat_xyzw_from_T(T_world_obj)
        com_position, com_quat_xyzw = pos_quat_xyzw_from_T(T_obj_com)
        # The base position is the link (canonical) frame; PyBullet reports the base pose of
        # the inertial frame, which T_com_obj maps back (see T_world_obj).
        body = p.createMultiBody(
            baseMass=instance.mass,
            baseCollisionShapeIndex=collision,
            baseVisualShapeIndex=visual,
            basePosition=position,
            baseOrientation=quat_xyzw,
            baseInertialFramePosition=com_position,
            baseInertialFrameOrientation=com_quat_xyzw,
            physicsClientId=c,
        )
        p.changeDynamics(
            body,
            -1,
            lateralFriction=instance.friction,
            # A little torsional friction stops lying objects creeping about after settling.
            spinningFriction=0.01,
            rollingFriction=0.0,
            restitution=0.0,
            localInertiaDiagonal=inertia.tolist(),
            physicsClientId=c,
        )
        obj = SceneObject(body_id=body, instance=instance, T_com_obj=invert(T_obj_com))
        self._objects[body] = obj
        return obj

    def remove_object(self, body_id: int) -> None:
        """Take object ``body_id`` out of the scene."""
        self.object(body_id)
        p.removeBody(body_id, physicsClientId=self.client)
        del self._objects[body_id]

    def _drop_pile(self, layout: list[tuple[ObjectInstance, np.ndarray]]) -> None:
        """Drop ``layout``'s objects one by one into a box on the table (each raised above
        what is already in it and given ``PILE_DROP_STEPS`` to come to rest), then take the
        box away and let the pile spread, damped (``PILE_SPREAD_DAMPING``)."""
        side = pile_box_side([inst for inst, _ in layout])
        walls = self._add_box_walls(side)
        try:
            for inst, T_world_obj in layout:
                top = max(
                    (p.getAABB(b, physicsClientId=self.client)[1][2] for b in self._objects),
                    default=TABLE_TOP_Z,
                )
                T = np.array(T_world_obj, dtype=float)
                lowest = apply(T, bbox_corners(inst.size))[:, 2].min()
                T[2, 3] += max(0.0, top - lowest) + 0.01
                self.add_object(inst, T)
                self.settle(PILE_DROP_STEPS, check=False)
        finally:
            for wall in walls:
                p.removeBody(wall, physicsClientId=self.client)
        # Where the walls stood the pile spreads; heavy damping while it comes to rest keeps
        # a lying can from rolling on across the table (no rolling resistance is modelled).
        for body in self._objects:
            p.changeDynamics(
                body, -1, angularDamping=PILE_SPREAD_DAMPING, physicsClientId=self.client
            )
        self.settle(check=False)
        for body in self._objects:
            p.changeDynamics(body, -1, angularDamping=DEFAULT_DAMPING, physicsClientId=self.client)

    def _add_box_walls(self, side: float) -> list[int]:
        """Four static walls around a ``side`` x ``side`` square at ``PILE_CENTRE``."""
        c, t, h = self.client, 0.01, PILE_WALL_HEIGHT
        walls = []
        for axis in (0, 1):
            for sign in (-1.0, 1.0):
                half = (
                    [0.5 * side + t, 0.5 * t, 0.5 * h]
                    if axis
                    else [0.5 * t, 0.5 * side + t, 0.5 * h]
                )
                centre = [PILE_CENTRE[0], PILE_CENTRE[1], TABLE_TOP_Z + 0.5 * h]
                centre[axis] += sign * (0.5 * side + 0.5 * t)
                walls.append(
                    p.createMultiBody(
                        baseMass=0.0,
                        baseCollisionShapeIndex=p.createCollisionShape(
                            p.GEOM_BOX, halfExtents=half, physicsClientId=c
                        ),
                        basePosition=centre,
                        physicsClientId=c,
                    )
                )
        return walls

    # -- physics -------------------------------------------------------------------------
    def step(self, num_steps: int = 1) -> None:
        """Advance the simulation ``num_steps`` steps of 1/240 s."""
        for _ in range(num_steps):
            p.stepSimulation(physicsClientId=self.client)

    def settle(self, max_steps: int | None = None, *, check: bool = True) -> int:
        """Step until every object is still (speed < 2 mm/s and < 0.005 rad/s for 1/12 s),
        at most ``max_steps`` (default ``config.settle_steps``); returns the steps taken.
        Raises ``OffTableError`` if an object fell off the table, unless ``check`` is False
        (then ask ``off_table()`` which did)."""
        max_steps = self.config.settle_steps if max_steps is None else max_steps
        still = 0
        steps = 0
        while steps < max_steps and still < 20:
            self.step()
            steps += 1
            moving = False
            for body in self._objects:
                linear, angular = p.getBaseVelocity(body, physicsClientId=self.client)
                moving |= np.linalg.norm(linear) > 2e-3 or np.linalg.norm(angular) > 5e-3
            still = 0 if moving else still + 1
        off = self.off_table()
        if check and off:
            where = ", ".join(
                "{} (body {}) at ({:.3f}, {:.3f}, {:.3f}) m".format(
                    self.object(b).category, b, *self.T_world_obj(b)[:3, 3]
                )
                for b in off
            )
            raise OffTableError(f"fell off the table while settling: {where}", body_ids=off)
        return steps

    def off_table(self) -> list[int]:
        """Body ids of the objects whose centre is outside the table top's (x, y) range or
        below its surface, in the order they were added."""
        off = []
        for obj in self._objects.values():
            x, y, z = self.T_world_obj(obj.body_id)[:3, 3]
            inside = TABLE_X[0] <= x <= TABLE_X[1] and TABLE_Y[0] <= y <= TABLE_Y[1]
            if not inside or z < TABLE_TOP_Z:
                off.append(obj.body_id)
        return off

    # -- ground truth --------------------------------------------------------------------
    @property
    def objects(self) -> list[SceneObject]:
        """The objects, in the order they were added."""
        return list(self._objects.values())

    def object(self, body_id: int) -> SceneObject:
        """The object with PyBullet body id ``body_id``."""
        if body_id not in self._objects:
            raise KeyError(f"no object with body id {body_id}; objects: {sorted(self._objects)}")
        return self._objects[body_id]

    def T_world_obj(self, body_id: int) -> np.ndarray:
        """(4, 4) pose of object ``body_id``'s canonical frame (bbox centre) in the world."""
        obj = self.object(body_id)
        position, quat_xyzw = p.getBasePositionAndOrientation(body_id, physicsClientId=self.client)
        return T_from_pos_quat_xyzw(position, quat_xyzw) @ obj.T_com_obj

    def set_pose(self, body_id: int, T_world_obj: np.ndarray) -> None:
        """Move object ``body_id``'s canonical frame to ``T_world_obj`` (4, 4) at once, at
        rest: a kinematic move for scripted motion (tracking sequences), not physics."""
        obj = self.object(body_id)
        position, quat_xyzw = pos_quat_xyzw_from_T(
            np.asarray(T_world_obj, dtype=float) @ invert(obj.T_com_obj)
        )
        c = self.client
        p.resetBasePositionAndOrientation(body_id, position, quat_xyzw, physicsClientId=c)
        p.resetBaseVelocity(body_id, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], physicsClientId=c)

    def close(self) -> None:
        """Disconnect the PyBullet client."""
        if self.client >= 0:
            p.disconnect(physicsClientId=self.client)
            self.client = -1

    def __enter__(self) -> TabletopScene:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- helpers -------------------------------------------------------------------------
    def _build_world(self) -> None:
        c = self.client
        p.resetSimulation(physicsClientId=c)
        p.setGravity(0, 0, -9.81, physicsClientId=c)
        p.setPhysicsEngineParameter(
            fixedTimeStep=TIME_STEP,
            numSolverIterations=SOLVER_ITERATIONS,
            deterministicOverlappingPairs=1,
            physicsClientId=c,
        )
        self._objects = {}
        self.table_id = self._build_table()
        self.panda = Panda(c) if self.with_robot else None

    def _build_table(self) -> int:
        c = self.client
        half = [0.5 * (TABLE_X[1] - TABLE_X[0]), 0.5 * (TABLE_Y[1] - TABLE_Y[0]), 0.025]
        centre = [
            0.5 * (TABLE_X[0] + TABLE_X[1]),
            0.5 * (TABLE_Y[0] + TABLE_Y[1]),
            TABLE_TOP_Z - 0.025,
        ]
        table = p.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=p.createCollisionShape(
                p.GEOM_BOX, halfExtents=half, physicsClientId=c
            ),
            baseVisualShapeIndex=p.createVisualShape(
                p.GEOM_BOX, halfExtents=half, rgbaColor=[0.62, 0.5, 0.38, 1.0], physicsClientId=c
            ),
            basePosition=centre,
            physicsClientId=c,
        )
        p.changeDynamics(table, -1, lateralFriction=0.6, restitution=0.0, physicsClientId=c)
        return table


def _left_out(instance: ObjectInstance, config: SceneConfig) -> str:
    """How a report names an object the layout found no place for, and why."""
    dims = " x ".join(f"{100 * d:.1f}" for d in instance.size)
    wx, wy = (100 * (b - a) for a, b in (config.workspace_x, config.workspace_y))
    name = instance.params.get("name") or instance.category
    return (
        f"{name} ({instance.category}, {dims} cm): no free spot for it in the "
        f"{wx:.0f} x {wy:.0f} cm workspace, 1 cm clear of the other objects"
    )
