"""Scenes and plans the execution tests share (this folder is on ``sys.path`` in tests)."""

from __future__ import annotations

import numpy as np
import pybullet as p

from envs.execute import scene_points_world
from envs.scene import TABLE_TOP_Z, SceneConfig, TabletopScene
from grasping.planners import GraspPlan, make_planner, oracle_estimate

TABLE_PLANE = (np.array([0.0, 0.0, 1.0]), -TABLE_TOP_Z)
"""The true table top as (n, d), n . x + d = 0."""
NO_POINTS = np.zeros((0, 3))


def single_scene(category: str, cache_dir) -> TabletopScene:
    """A scene of single objects of ``category``."""
    config = SceneConfig(categories=(category,), clutter_fraction=0.0)
    return TabletopScene(config=config, cache_dir=cache_dir)


def oracle_plan(scene: TabletopScene, kinematics, obj, rng) -> tuple[GraspPlan, np.ndarray]:
    """An oracle plan for ``obj`` and the points it was planned with (everything else)."""
    plan, points = plan_oracle(scene, kinematics, obj, rng)
    assert isinstance(plan, GraspPlan), plan
    return plan, points


def plan_oracle(scene: TabletopScene, kinematics, obj, rng, table_plane_world=None):
    """The oracle planner's result for ``obj`` (a plan or a failure) and the points it was
    planned with (everything else); ``table_plane_world`` as the planner takes it."""
    estimate = oracle_estimate(
        category=obj.category,
        symmetry=obj.symmetry,
        T_frame_obj=scene.T_world_obj(obj.body_id),
        frame="world",
        size=obj.size,
    )
    points = scene_points_world(scene, target_body=obj.body_id, rng=rng)
    plan = make_planner("oracle", kinematics=kinematics).plan(
        estimate,
        scene_points_world=points,
        q_current=scene.panda.joint_positions(),
        rng=rng,
        table_plane_world=table_plane_world,
    )
    return plan, points


def static_box(scene: TabletopScene, centre: np.ndarray, half: float) -> int:
    """A fixed cube of half-size ``half`` at ``centre``: something no camera saw."""
    shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=[half] * 3, physicsClientId=scene.client)
    return p.createMultiBody(0.0, shape, basePosition=centre.tolist(), physicsClientId=scene.client)


def sim_state(scene: TabletopScene) -> tuple[np.ndarray, list[np.ndarray]]:
    """The arm's joints and every object's pose."""
    return scene.panda.joint_positions(), [scene.T_world_obj(o.body_id) for o in scene.objects]
