"""A synthetic controller for the viewer's tests, and its own check.

``SyntheticController`` is a stand-in pipeline for the UI's tests and for a look at the UI
(``python tests/app/test_view_synthetic.py`` serves it): ground-truth-like snapshots of
trimesh primitives with perturbed pose candidates and top-down grasps, and on request the
instances a perception found (one right, one wrong, one unknown category, in turn), and a
tracked sequence of the objects turning on a turntable. It is not the pick pipeline and
nothing in the package uses it.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Callable

import numpy as np
import trimesh

from flowgrasp.view import ViewConfig, glyphs, run
from flowgrasp.view.controller import ViewController
from flowgrasp.view.snapshot import (
    UNKNOWN_CATEGORY,
    CameraView,
    GraspCandidates,
    InstanceView,
    ObjectView,
    Panel,
    PlaceTargetView,
    PointCloud,
    PoseCandidates,
    PoseError,
    RobotView,
    Snapshot,
    TableView,
)
from flowgrasp.view.tracked import TrackedFrame, TrackedSequence, TrackView

TARGET_POINTS_RGB = (255, 140, 0)
"""Colour of the target's observed points (orange: far from viridis and magenta)."""
OTHER_POINTS_RGB = (0, 150, 160)
HOME_Q = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785, 0.04, 0.04])
CAMERA_POSITION_WORLD = np.array([1.05, 0.0, 0.55])
TABLE_TOP_Z = 0.0
TURN_DEG = 10.0
PLACE_OFFSET = np.array([0.0, 0.25, 0.0])
"""Where the synthetic place sets the target down, from where it stood, world metres."""
"""How far the synthetic sequence's turntable turns the objects a frame."""
CONFIDENCES = (0.93, 0.62, 0.41)
"""Category confidence of instance 1, 2, 3, ...: right, wrong, unknown, in turn."""


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    return trimesh.transformations.rotation_matrix(angle, axis)[:3, :3]


def _look_at_cv(position: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(4, 4) T_world_cam of an OpenCV camera at ``position`` looking at ``target``, z up."""
    forward = (target - position) / np.linalg.norm(target - position)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    T = np.eye(4)
    T[:3, :3] = np.stack([right, np.cross(forward, right), forward], axis=1)
    T[:3, 3] = position
    return T


class SyntheticController:
    """Ground-truth-like snapshots: cans and boxes in a row on a table, seen by one camera."""

    categories = ("can", "box")

    def __init__(
        self,
        *,
        execute_steps: int = 20,
        step_delay_s: float = 0.0,
        hold_after_first_step: threading.Event | None = None,
        instances: bool = False,
    ) -> None:
        """``hold_after_first_step``: if given, execution pauses after its first step until
        the event is set, so a test knows the pick is under way. ``instances``: perception
        also finds the objects' instances (predicted, the truth known)."""
        self.instances = instances
        self.execute_steps = execute_steps
        self.step_delay_s = step_delay_s
        self.hold_after_first_step = hold_after_first_step
        self.steps_done = 0
        self._points: list[np.ndarray] = []
        self.calls: list[str] = []
        self.kinds: list[str | None] = []
        """The scene kind of each new_scene call, as the UI passed it."""
        self._snapshot = Snapshot()
        self._rng = np.random.default_rng(0)

    def new_scene(
        self, *, seed: int, category: str | None, num_objects: int, kind: str | None = None
    ) -> Snapshot:
        self.calls.append("new_scene")
        self.kinds.append(kind)
        self._rng = np.random.default_rng(seed)
        objects = []
        for i in range(num_objects):
            name = category or self.categories[i % len(self.categories)]
            mesh = (
                trimesh.creation.cylinder(radius=0.035, height=0.12, sections=32)
                if name == "can"
                else trimesh.creation.box((0.06, 0.09, 0.14))
            )
            T = np.eye(4)
            T[:3, :3] = _rotation([0, 0, 1], self._rng.uniform(-np.pi, np.pi))
            T[:3, 3] = [0.55, 0.16 * (i - (num_objects - 1) / 2), TABLE_TOP_Z + mesh.extents[2] / 2]
            objects.append(
                ObjectView(f"{name}_{i}", name, mesh.vertices, mesh.faces, T, color=(150, 150, 150))
            )
        self._meshes = [trimesh.Trimesh(o.mesh_vertices, o.mesh_faces) for o in objects]
        self._snapshot = Snapshot(
            table=TableView(
                T_world_table=_translation([0.55, 0.0, TABLE_TOP_Z - 0.02]), size=[0.7, 0.9, 0.04]
            ),
            objects=tuple(objects),
            robot=RobotView(joint_positions=HOME_Q),
            camera=CameraView(
                T_world_cam=_look_at_cv(CAMERA_POSITION_WORLD, np.array([0.55, 0.0, 0.06])),
                fx=300.0,
                fy=300.0,
                width=320,
                height=240,
            ),
            point_cloud=self._observe(objects),
            target=objects[0].name,
            panel=Panel(stage="scene", notes={"seed": str(seed)}),
        )
        self._scene_start = self._snapshot
        return self._snapshot

    def run_perception(self, *, num_candidates: int) -> Snapshot:
        self.calls.append("run_perception")
        start = time.perf_counter()
        poses, errors = [], {}
        for obj, mesh in zip(self._snapshot.objects, self._meshes):
            angles = self._rng.normal(0.0, np.deg2rad(8.0), num_candidates)
            axes = self._rng.normal(size=(num_candidates, 3))
            offsets = self._rng.normal(0.0, 0.01, (num_candidates, 3))
            samples = np.repeat(obj.T_world_obj[None], num_candidates, axis=0)
            for m in range(num_candidates):
                samples[m, :3, :3] = _rotation(axes[m], angles[m]) @ obj.T_world_obj[:3, :3]
                samples[m, :3, 3] += offsets[m]
            log_lik = -0.5 * (angles / np.deg2rad(8.0)) ** 2 - 0.5 * (offsets**2).sum(1) / 1e-4
            fused = samples[np.argmax(log_lik)]
            poses.append(
                PoseCandidates(
                    obj.name, samples, log_lik, fused, mesh.extents, T_world_true=obj.T_world_obj
                )
            )
            R_err = fused[:3, :3] @ obj.T_world_obj[:3, :3].T
            errors[obj.name] = PoseError(
                float(np.rad2deg(np.arccos(np.clip((np.trace(R_err) - 1) / 2, -1, 1)))),
                float(100 * np.linalg.norm(fused[:3, 3] - obj.T_world_obj[:3, 3])),
            )
        timing = {"perception": 1000 * (time.perf_counter() - start)}
        self._replace(
            instances=self._instances() if self.instances else (),
            poses=tuple(poses),
            grasps=None,
            panel=Panel(
                stage="perception",
                pose_errors=errors,
                timings_ms=timing,
                perception="predicted" if self.instances else None,
            ),
        )
        return self._snapshot

    def _instances(self) -> tuple[InstanceView, ...]:
        """Instance k + 1 is object k, its category right, wrong or unknown as k % 3."""
        views = []
        for k, (obj, points) in enumerate(zip(self._snapshot.objects, self._points)):
            other = next(c for c in self.categories if c != obj.category)
            category = (obj.category, other, UNKNOWN_CATEGORY)[k % 3]
            views.append(
                InstanceView(
                    id=k + 1,
                    category=category,
                    confidence=CONFIDENCES[k % 3],
                    points_world=points,
                    color=glyphs.instance_color(k + 1),
                    true_category=obj.category,
                    object_name=obj.name,
                )
            )
        return tuple(views)

    def plan(self) -> Snapshot:
        self.calls.append("plan")
        target = self._snapshot.objects[0]
        fused = self._snapshot.pose_of(target.name).T_world_fused
        G = 24
        T_world_grasp = np.repeat(np.eye(4)[None], G, axis=0)
        for g, yaw in enumerate(np.linspace(0.0, np.pi, G, endpoint=False)):
            closing_y = np.array([np.cos(yaw), np.sin(yaw), 0.0])
            approach_z = np.array([0.0, 0.0, -1.0])
            T_world_grasp[g, :3, :3] = np.stack(
                [np.cross(closing_y, approach_z), closing_y, approach_z], axis=1
            )
            T_world_grasp[g, :3, 3] = fused[:3, 3] + [0.0, 0.0, 0.03]
        scores = self._rng.uniform(0.2, 0.95, G)
        grasps = GraspCandidates(T_world_grasp, np.full(G, 0.075), scores, int(np.argmax(scores)))
        panel = self._snapshot.panel
        self._replace(
            grasps=grasps,
            panel=dataclasses.replace(
                panel, stage="plan", timings_ms={**panel.timings_ms, "planning": 5.0}
            ),
        )
        return self._snapshot

    def execute(self, *, on_step: Callable[[Snapshot], None]) -> Snapshot:
        self.calls.append("execute")
        self.steps_done = 0
        reach = HOME_Q + [0.3, 0.4, 0.0, 0.3, 0.0, -0.2, 0.0, -0.01, -0.01]
        target = self._snapshot.objects[0]
        for k in range(1, self.execute_steps + 1):
            s = k / self.execute_steps
            T_lift = target.T_world_obj.copy()
            T_lift[2, 3] += 0.1 * s
            objects = (
                ObjectView(
                    target.name,
                    target.category,
                    target.mesh_vertices,
                    target.mesh_faces,
                    T_lift,
                    target.color,
                ),
                *self._snapshot.objects[1:],
            )
            self._replace(
                objects=objects, robot=RobotView(joint_positions=(1 - s) * HOME_Q + s * reach)
            )
            on_step(self._snapshot)
            self.steps_done = k
            if k == 1 and self.hold_after_first_step is not None:
                self.hold_after_first_step.wait(timeout=120.0)
            time.sleep(self.step_delay_s)
        panel = self._snapshot.panel
        self._replace(
            panel=dataclasses.replace(panel, stage="done", outcome="success", success=True)
        )
        return self._snapshot

    def place(self, *, on_step: Callable[[Snapshot], None]) -> Snapshot:
        """The held target set down PLACE_OFFSET from where it stood: the ghost first, then
        the object there."""
        self.calls.append("place")
        target = self._snapshot.objects[0]
        T_target = target.T_world_obj.copy()
        T_target[:3, 3] = self._scene_start.objects[0].T_world_obj[:3, 3] + PLACE_OFFSET
        size = np.ptp(target.mesh_vertices, axis=0)
        self._replace(place=PlaceTargetView(T_target, size, 0.9))
        on_step(self._snapshot)
        moved = dataclasses.replace(target, T_world_obj=T_target)
        panel = self._snapshot.panel
        self._replace(
            objects=(moved, *self._snapshot.objects[1:]),
            panel=dataclasses.replace(panel, stage="placed", outcome="placed", success=True),
        )
        return self._snapshot

    def track_sequence(self, *, kind: str, frames: int) -> TrackedSequence:
        """The objects turn TURN_DEG a frame about their mean position (whatever ``kind``);
        track k follows object k, its candidates scattered about the truth."""
        self.calls.append("track_sequence")
        start = self._snapshot
        pivot = np.mean([o.T_world_obj[:3, 3] for o in start.objects], axis=0)
        shown = []
        for f in range(frames):
            turn = np.eye(4)
            turn[:3, :3] = _rotation([0, 0, 1], np.deg2rad(TURN_DEG * f))
            turn[:3, 3] = pivot - turn[:3, :3] @ pivot
            objects = tuple(
                dataclasses.replace(o, T_world_obj=turn @ o.T_world_obj) for o in start.objects
            )
            tracks = []
            for k, (obj, mesh) in enumerate(zip(objects, self._meshes)):
                samples = np.repeat(obj.T_world_obj[None], 6, axis=0)
                samples[:, :3, 3] += self._rng.normal(0.0, 0.005, (6, 3))
                tracks.append(
                    TrackView(
                        track_id=k,
                        category=obj.category,
                        samples_T_world_obj=samples,
                        T_world_fused=samples[0],
                        size=mesh.extents,
                        color=glyphs.track_color(k),
                        started=f == 0,
                        object_name=obj.name,
                        T_world_true=obj.T_world_obj,
                    )
                )
            snapshot = dataclasses.replace(
                start,
                objects=objects,
                instances=(),
                poses=(),
                grasps=None,
                target=None,
                panel=Panel(stage="sequence"),
            )
            shown.append(TrackedFrame(f, snapshot, tuple(tracks)))
        return TrackedSequence(tuple(shown), kind, notes={"motion": f"{kind} (synthetic)"})

    def _observe(self, objects: list[ObjectView]) -> PointCloud:
        points, colors = [], []
        for i, (obj, mesh) in enumerate(zip(objects, self._meshes)):
            samples, faces = trimesh.sample.sample_surface(mesh, 1500, seed=i)
            normals_world = mesh.face_normals[faces] @ obj.T_world_obj[:3, :3].T
            points_world = samples @ obj.T_world_obj[:3, :3].T + obj.T_world_obj[:3, 3]
            facing = ((CAMERA_POSITION_WORLD - points_world) * normals_world).sum(1) > 0
            points.append(points_world[facing])
            rgb = TARGET_POINTS_RGB if i == 0 else OTHER_POINTS_RGB
            colors.append(np.tile(np.array(rgb, dtype=np.uint8), (int(facing.sum()), 1)))
        self._points = points
        return PointCloud(np.concatenate(points), np.concatenate(colors))

    def _replace(self, **changes: object) -> None:
        self._snapshot = dataclasses.replace(self._snapshot, **changes)


def _translation(t: list[float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = t
    return T


def ready_snapshot(controller: SyntheticController, *, num_candidates: int = 16) -> Snapshot:
    """The synthetic scene with perception and planning run."""
    controller.new_scene(seed=3, category=None, num_objects=2)
    controller.run_perception(num_candidates=num_candidates)
    return controller.plan()


def test_synthetic_controller_follows_the_protocol():
    controller = SyntheticController(execute_steps=3)
    assert isinstance(controller, ViewController)
    snapshot = ready_snapshot(controller)
    assert snapshot.grasps is not None and snapshot.grasps.chosen is not None
    steps: list[Snapshot] = []
    final = controller.execute(on_step=steps.append)
    assert len(steps) == 3 and final.panel.success
    assert final.objects[0].T_world_obj[2, 3] > snapshot.objects[0].T_world_obj[2, 3] + 0.09
    placed = controller.place(on_step=steps.append)
    assert len(steps) == 4 and steps[-1].place is not None and placed.panel.outcome == "placed"
    np.testing.assert_allclose(
        placed.objects[0].T_world_obj[:3, 3],
        snapshot.objects[0].T_world_obj[:3, 3] + PLACE_OFFSET,
    )


def test_synthetic_instances_are_right_wrong_and_unknown_in_turn():
    controller = SyntheticController(instances=True)
    controller.new_scene(seed=3, category=None, num_objects=3)
    snapshot = controller.run_perception(num_candidates=4)
    right, wrong, unknown = snapshot.instances
    assert [i.name for i in snapshot.instances] == [o.name for o in snapshot.objects]
    assert not right.wrong and right.known
    assert wrong.wrong and wrong.true_category != wrong.category
    assert not unknown.known and not unknown.wrong
    assert snapshot.panel.perception == "predicted"
    assert SyntheticController().new_scene(seed=3, category=None, num_objects=2).instances == ()


if __name__ == "__main__":
    # A look at the UI without the pick pipeline.
    run(
        ViewConfig(),
        controller_factory=lambda _: SyntheticController(step_delay_s=0.05, instances=True),
    )
