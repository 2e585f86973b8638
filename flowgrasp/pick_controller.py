"""The pick pipeline behind the web UI: snapshots of the real scene, estimates and grasps.

``make_controller(cfg)`` gives the ``ViewController`` that `flowgrasp view`'s buttons drive
(its "Track sequence" plays ``flowgrasp.sequence_play`` on the scene); ``live_viewer(pipeline)``
shows a `flowgrasp pick --view` run as it happens.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Callable

import numpy as np

from envs.categories import CATEGORY_NAMES
from envs.scene import TABLE_TOP_Z, TABLE_X, TABLE_Y, TabletopScene
from flowgrasp.eval.truth import pose_error
from flowgrasp.pipeline import (
    Attempt,
    Perceived,
    Pipeline,
    PipelineConfig,
    best_target,
    nothing_to_pick,
)
from flowgrasp.pre_grasp import slide_then_grasp
from flowgrasp.sequence_play import PlayedFrame, play_tracked
from flowgrasp.view import glyphs
from flowgrasp.view.config import scene_kind
from flowgrasp.view.snapshot import (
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
    SlideView,
    Snapshot,
    TableView,
)
from flowgrasp.view.tracked import TrackedFrame, TrackedSequence, TrackView
from grasping.plan_types import GraspPlan, PlanFailure, PlanFailureReason
from grasping.slide import SlidePlan
from perception.tracking import DEFAULT_TRACK, TrackConfig

MAX_CLOUD_POINTS = 20_000
"""The point cloud sent to browsers is thinned to at most this many points."""
STREAM_EVERY = 8
"""During execution, a snapshot every this many simulation steps (30 per simulated second)."""


def _name(scene: TabletopScene, body_id: int) -> str:
    index = [o.body_id for o in scene.objects].index(body_id)
    return f"{scene.object(body_id).category}_{index}"


def _target_name(parts: dict, instance_id: int | None) -> str | None:
    """The UI name of the target instance (its object's, if it matches one)."""
    views = parts.get("instances", ())
    return next((v.name for v in views if v.id == instance_id), None)


def _why_none(perceived: Perceived, *, needs_estimate: bool = True) -> str:
    refusal = nothing_to_pick(perceived, needs_estimate=needs_estimate)
    return "nothing to plan for" if refusal is None else f"{refusal[0]}: {refusal[1]}"


def scene_snapshot(scene: TabletopScene, **parts) -> Snapshot:
    """The table, the objects at their true poses and the robot's joints, plus ``parts``."""
    x0, x1 = TABLE_X
    y0, y1 = TABLE_Y
    T_world_table = np.eye(4)
    T_world_table[:3, 3] = [(x0 + x1) / 2, (y0 + y1) / 2, TABLE_TOP_Z - 0.025]
    objects = tuple(
        ObjectView(
            name=_name(scene, o.body_id),
            category=o.category,
            mesh_vertices=np.asarray(o.instance.visual.vertices),
            mesh_faces=np.asarray(o.instance.visual.faces),
            T_world_obj=scene.T_world_obj(o.body_id),
            color=tuple(int(255 * c) for c in o.instance.rgba[:3]),
        )
        for o in scene.objects
    )
    robot = RobotView.from_arm(
        q_arm=scene.panda.joint_positions(), finger_width=scene.panda.finger_width()
    )
    table = TableView(T_world_table=T_world_table, size=np.array([x1 - x0, y1 - y0, 0.05]))
    return Snapshot(table=table, objects=objects, robot=robot, **parts)


def _thinned(count: int) -> np.ndarray:
    """Indices of at most MAX_CLOUD_POINTS of ``count`` points, evenly spread."""
    if count <= MAX_CLOUD_POINTS:
        return np.arange(count)
    return np.linspace(0, count - 1, MAX_CLOUD_POINTS).astype(int)


def _instance_views(scene: TabletopScene, perceived: Perceived) -> tuple[InstanceView, ...]:
    """Every instance perception found, with its points (all of them, thinned together like
    the cloud), and for the evaluation the object it matches and that object's category."""
    rgbd = perceived.rgbd
    # The instances are a small part of the frame: thinned apart from the cloud, their masks
    # keep every point of most frames and show solid.
    found = (rgbd.depth > 0) & (perceived.found.labels > 0)
    keep = _thinned(int(found.sum()))
    points, labels = rgbd.points_world(found)[keep], perceived.found.labels[found][keep]
    present = {o.body_id for o in scene.objects}
    views = []
    for o in perceived.objects:
        matched = o.body_id in present
        views.append(
            InstanceView(
                id=o.id,
                category=o.category,
                confidence=o.instance.confidence,
                points_world=points[labels == o.id],
                color=glyphs.instance_color(o.id),
                true_category=scene.object(o.body_id).category if matched else None,
                object_name=_name(scene, o.body_id) if matched else None,
            )
        )
    return tuple(views)


def perception_parts(pipeline: Pipeline, scene: TabletopScene, perceived: Perceived) -> dict:
    """Snapshot parts of an observation: camera, coloured cloud, the instances found, pose
    distributions and errors."""
    rgbd = perceived.rgbd
    valid = rgbd.depth > 0
    keep = _thinned(int(valid.sum()))
    points, colors = rgbd.points_world(valid)[keep], rgbd.rgb[valid][keep]
    instances = _instance_views(scene, perceived)
    K = pipeline.intrinsics
    poses, errors = [], {}
    for o, view in zip(perceived.objects, instances):
        if o.estimate is None:
            continue
        world = o.estimate.transformed(perceived.T_world_cam)
        # The truth is known for an instance that matches an object (evaluation only).
        known = view.object_name is not None
        poses.append(
            PoseCandidates(
                object_name=view.name,
                samples_T_world_obj=world.samples_T_world_obj,
                log_likelihoods=world.log_likelihoods,
                T_world_fused=world.T_world_obj,
                size=world.size,
                T_world_true=perceived.T_world_cam @ o.T_cam_obj_true if known else None,
            )
        )
        if known:
            rot, trans = pose_error(o.estimate, o.T_cam_obj_true, scene.object(o.body_id).symmetry)
            errors[view.name] = PoseError(rotation_deg=rot, translation_cm=trans)
    return {
        "camera": CameraView(
            T_world_cam=perceived.T_world_cam, fx=K.fx, fy=K.fy, width=K.width, height=K.height
        ),
        "point_cloud": PointCloud(points_world=points, colors=colors),
        "instances": instances,
        "poses": tuple(poses),
        "errors": errors,
    }


def tracked_frame(pipeline: Pipeline, scene: TabletopScene, played: PlayedFrame) -> TrackedFrame:
    """A played frame as the UI draws it, while ``scene`` is at that frame: the objects
    there, the camera and the observed points, and each track in its colour with the
    truth of the object it is (where known) and its error against it."""
    perceived = played.perceived
    parts = perception_parts(pipeline, scene, perceived)
    names = {v.id: v.object_name for v in parts["instances"]}
    T_world_cam = perceived.T_world_cam
    tracks, errors = [], {}
    for o, t in played.tracked:
        world = t.estimate.transformed(T_world_cam)
        name = names[o.id]
        tracks.append(
            TrackView(
                track_id=t.track_id,
                category=o.category,
                samples_T_world_obj=world.samples_T_world_obj,
                T_world_fused=world.T_world_obj,
                size=world.size,
                color=glyphs.track_color(t.track_id),
                started=t.started,
                restarted=t.restarted,
                object_name=name,
                T_world_true=None if name is None else T_world_cam @ o.T_cam_obj_true,
            )
        )
        if name is not None:
            symmetry = scene.object(o.body_id).symmetry
            rot, trans = pose_error(t.estimate, o.T_cam_obj_true, symmetry)
            errors[name] = PoseError(rotation_deg=rot, translation_cm=trans)
    panel = Panel(stage="sequence", pose_errors=errors, timings_ms=perceived.timing_ms)
    snapshot = scene_snapshot(
        scene, camera=parts["camera"], point_cloud=parts["point_cloud"], panel=panel
    )
    return TrackedFrame(played.index, snapshot, tuple(tracks))


def slide_view(plan: SlidePlan) -> SlideView:
    """The viewer's glyph of a slide pre-grasp: where it presses and where the drag ends."""
    return SlideView(contact_world=plan.contact_world, end_world=plan.end_world)


def grasp_parts(plan: GraspPlan | PlanFailure) -> tuple[GraspCandidates | None, dict]:
    """The scored grasp candidates (chosen one marked) and panel notes of a plan."""
    cands = plan.candidates
    notes = {}
    if isinstance(plan, PlanFailure):
        notes["plan"] = f"{plan.reason.name}: {plan.detail}"
    else:
        notes["grasp"] = (
            f"{plan.name}, robustness {plan.robustness:.2f}, width {100 * plan.width:.1f} cm"
        )
    if cands is not None:
        # The candidates the planner scored (its ranking walk stops at the first reachable
        # grasp and leaves the rest unscored, NaN).
        cands = cands.select(np.isfinite(cands.robustness))
    if cands is None or len(cands) == 0:
        return None, notes
    chosen = None
    if isinstance(plan, GraspPlan):
        gap = np.abs(cands.T_world_grasp - plan.T_world_grasp).reshape(len(cands), -1).max(axis=1)
        chosen = int(np.argmin(gap))
    grasps = GraspCandidates(
        T_world_grasp=cands.T_world_grasp,
        widths=np.clip(cands.opening, 0.0, 0.08),
        scores=cands.robustness,
        chosen=chosen,
    )
    return grasps, notes


class PickController:
    """`flowgrasp view`'s buttons on a real pipeline (one scene, one worker thread).

    With ``instances`` (an object set's objects) every new scene holds some of them
    (``set_scene``) instead of generated test objects, and the category list is theirs.
    A sequence is tracked with ``track`` and ``gate`` (``flowgrasp.options.TrackOptions``)
    and moves ``rate`` degrees (or centimetres) a frame.
    """

    categories = CATEGORY_NAMES

    def __init__(
        self,
        pipeline: Pipeline,
        *,
        instances: list | None = None,
        track: TrackConfig = DEFAULT_TRACK,
        gate: float = 0.08,
        rate: float = 3.0,
    ) -> None:
        self.pipeline = pipeline
        self.instances = instances
        self.track, self.gate, self.rate = track, gate, rate
        if instances:
            self.categories = tuple(
                c for c in CATEGORY_NAMES if c in {i.category for i in instances}
            )
        self.seed = 0
        self._perceived: Perceived | None = None
        self._plan: GraspPlan | PlanFailure | None = None
        self._target: int | None = None
        self._estimate_world = None  # the plan's 'world' estimate, as it was planned
        self._held = False  # the last execution ended holding its object
        self._parts: dict = {}
        self._panel = Panel()

    @property
    def scene(self) -> TabletopScene:
        if self.pipeline.scene is None:
            raise RuntimeError("no scene yet: press 'New scene' first")
        return self.pipeline.scene

    def _snapshot(self) -> Snapshot:
        parts = {k: v for k, v in self._parts.items() if k != "errors"}
        target = _target_name(self._parts, self._target)
        return scene_snapshot(self.scene, target=target, panel=self._panel, **parts)

    def new_scene(
        self, *, seed: int, category: str | None, num_objects: int, kind: str | None = None
    ) -> Snapshot:
        kind = scene_kind(kind, num_objects)
        self.seed = seed
        placed = None
        if self.instances:
            placed = set_scene(self.instances, seed=seed, category=category, count=num_objects)
        self.pipeline.new_scene(
            seed, kind=kind, num_objects=num_objects, category=category, instances=placed
        )
        self._perceived, self._plan, self._target, self._parts = None, None, None, {}
        self._held = False
        self._panel = Panel(stage="scene", notes={"seed": str(seed)})
        return self._snapshot()

    def run_perception(self, *, num_candidates: int) -> Snapshot:
        self.pipeline.config = dataclasses.replace(
            self.pipeline.config, num_candidates=num_candidates
        )
        rng = np.random.default_rng([self.seed, 13, 0])
        perceived = self.pipeline.perceive(self.scene, self.pipeline.camera_pose(self.seed, 0), rng)
        self._perceived, self._plan, self._target = perceived, None, None
        self._held = False
        self._parts = perception_parts(self.pipeline, self.scene, perceived)
        self._panel = Panel(
            stage="perception",
            pose_errors=self._parts["errors"],
            timings_ms=perceived.timing_ms,
            notes={"seed": str(self.seed), "candidates": str(num_candidates)},
            perception=perceived.perception,
        )
        return self._snapshot()

    def plan(self) -> Snapshot:
        if self._perceived is None:
            self.run_perception(num_candidates=self.pipeline.config.num_candidates)
        rng = np.random.default_rng([self.seed, 17])
        tick = time.perf_counter()
        plans = {
            o.id: self.pipeline.plan(self.scene, self._perceived, o.id, rng)
            for o in self._perceived.objects
            if self.pipeline.plannable(o)
        }
        plan_ms = 1e3 * (time.perf_counter() - tick)
        if not plans:
            self._panel = dataclasses.replace(
                self._panel,
                stage="plan",
                notes={
                    **self._panel.notes,
                    "plan": _why_none(
                        self._perceived, needs_estimate=self.pipeline.planner.needs_estimate
                    ),
                },
            )
            return self._snapshot()
        self._target = best_target(plans)
        self._plan = plans[self._target]
        self._estimate_world = self.pipeline.world_estimate(
            self.scene, self._perceived, self._target
        )
        grasps, notes = grasp_parts(self._plan)
        self._parts["grasps"] = grasps
        self._panel = dataclasses.replace(
            self._panel,
            stage="plan",
            timings_ms={**self._panel.timings_ms, "plan": plan_ms},
            notes={**self._panel.notes, **notes},
        )
        return self._snapshot()

    def execute(self, *, on_step: Callable[[Snapshot], None]) -> Snapshot:
        if self._plan is None:
            self.plan()
        if self._plan is None:  # nothing could be planned for: nothing to execute
            return self._snapshot()
        counter = {"n": 0}

        def stream() -> None:
            counter["n"] += 1
            if counter["n"] % STREAM_EVERY == 0:
                on_step(self._snapshot())

        panda = self.scene.panda
        panda.on_step = stream
        tick = time.perf_counter()
        try:
            if self._slides():
                result = self._slide_then_grasp(on_step)
            else:
                result = self.pipeline.execute(
                    self.scene, self._perceived, self._plan, self._target
                )
        finally:
            panda.on_step = None
        self._held = result.outcome.name == "SUCCESS" and isinstance(self._plan, GraspPlan)
        self._panel = dataclasses.replace(
            self._panel,
            stage="done",
            outcome=result.outcome.name.lower(),
            success=result.outcome.name == "SUCCESS",
            timings_ms={**self._panel.timings_ms, "execute": 1e3 * (time.perf_counter() - tick)},
            notes={**self._panel.notes, "result": result.reason},
        )
        return self._snapshot()

    def _slides(self) -> bool:
        """Whether Execute slides the target first: refused as it lies, with the slide
        pre-grasp configured (``view --pre-grasp slide``)."""
        return (
            self.pipeline.config.pre_grasp == "slide"
            and isinstance(self._plan, PlanFailure)
            and self._plan.reason == PlanFailureReason.NOT_GRASPABLE_AS_PLACED
        )

    def _slide_then_grasp(self, on_step: Callable[[Snapshot], None]):
        """Slide the target, look again, plan and grasp as a pick does
        (``flowgrasp.pre_grasp``); the slide's arrow, the fresh frame and the grasp are
        shown as they come."""
        controller = self

        class _Shown:
            def sliding(self, scene, perceived, target, plan) -> None:
                controller._parts["slide"] = slide_view(plan)
                controller._target = target
                controller._panel = dataclasses.replace(controller._panel, stage="slide")
                on_step(controller._snapshot())

            def perceived(self, scene, perceived) -> None:
                slide = controller._parts.get("slide")
                controller._parts = perception_parts(controller.pipeline, scene, perceived)
                controller._parts["slide"] = slide

            def planned(self, scene, perceived, target, plan) -> None:
                controller._parts["grasps"] = grasp_parts(plan)[0]
                controller._perceived, controller._target = perceived, target
                on_step(controller._snapshot())

        slid = slide_then_grasp(
            self.pipeline,
            self.scene,
            self._perceived,
            self._target,
            self._plan,
            rng=np.random.default_rng([self.seed, 17]),
            camera_pose=self.pipeline.camera_pose(self.seed, 0),
            observer=_Shown(),
        )
        self._perceived, self._target, self._plan = slid.perceived, slid.target, slid.plan
        self._panel = dataclasses.replace(
            self._panel, notes={**self._panel.notes, "slides": str(slid.strokes)}
        )
        return slid.result

    def place(self, *, on_step: Callable[[Snapshot], None]) -> Snapshot:
        """`flowgrasp place`'s place on the held object (``flowgrasp.place``): the target
        drawn from the seed, the way down planned from the estimate the grasp was planned
        with and checked against what was observed, shown as a ghost of the estimated box,
        then run; the simulator's truth judges the result for the panel (as the pick's
        outcome)."""
        from envs.place import execute_place, judge_place
        from flowgrasp.place import LastPlan, place_target, prepare_place
        from grasping.place import PlacePlan

        if not self._held:
            self._panel = dataclasses.replace(
                self._panel,
                stage="place",
                notes={**self._panel.notes, "place": "nothing held: execute a pick first"},
            )
            return self._snapshot()
        last = LastPlan(self.pipeline)
        last.frame, last.target, last.plan = self._perceived, self._target, self._plan
        last.estimate_world = self._estimate_world
        rng = np.random.default_rng([self.seed, 13, 1])
        tick = time.perf_counter()
        target, plan, estimate, _ = prepare_place(
            self.pipeline,
            self.scene,
            last,
            lambda category, xy: place_target(self.seed, category, xy),
            rng,
        )
        plan_ms = 1e3 * (time.perf_counter() - tick)
        where = f"({target.xy[0]:.2f}, {target.xy[1]:.2f}) m" + (
            "" if target.yaw is None else f", yaw {np.degrees(target.yaw):.0f} deg"
        )
        timings = {**self._panel.timings_ms, "place plan": plan_ms}
        if not isinstance(plan, PlacePlan):
            why = plan if isinstance(plan, str) else plan.detail
            self._panel = dataclasses.replace(
                self._panel,
                stage="place",
                timings_ms=timings,
                notes={**self._panel.notes, "place": f"no way down to {where}: {why}"},
            )
            return self._snapshot()
        self._parts["place"] = PlaceTargetView(
            T_world_target=plan.T_world_target, size=estimate.size, confidence=plan.confidence
        )
        self._panel = dataclasses.replace(
            self._panel,
            stage="place",
            outcome=None,
            success=None,
            timings_ms=timings,
            notes={
                **self._panel.notes,
                "place": f"to {where}, samples agreeing {plan.confidence:.2f}",
            },
        )
        on_step(self._snapshot())
        counter = {"n": 0}

        def stream() -> None:
            counter["n"] += 1
            if counter["n"] % STREAM_EVERY == 0:
                on_step(self._snapshot())

        body = self._perceived.object(self._target).body_id
        panda = self.scene.panda
        panda.on_step = stream
        tick = time.perf_counter()
        try:
            result = execute_place(
                self.scene,
                plan,
                held_body=body,
                execution=self.pipeline.config.execution_config(),
            )
        finally:
            panda.on_step = None
        self._held = False
        # The simulator's truth judges where it ended (for the panel, as the pick's outcome).
        verdict = judge_place(self.scene, body, target, self.scene.object(body).symmetry)
        success = result.placed and verdict.success
        self._panel = dataclasses.replace(
            self._panel,
            stage="placed",
            outcome="placed" if success else "misplaced" if result.placed else "collision",
            success=success,
            timings_ms={**timings, "place": 1e3 * (time.perf_counter() - tick)},
            notes={**self._panel.notes, "result": f"{result.reason}; {verdict.reason}"},
        )
        return self._snapshot()

    def track_sequence(self, *, kind: str, frames: int) -> TrackedSequence:
        scene = self.scene
        played = play_tracked(
            self.pipeline,
            self.seed,
            kind=kind,
            frames=frames,
            rate=self.rate,
            config=self.track,
            gate=self.gate,
        )
        shown = tuple(tracked_frame(self.pipeline, scene, p) for p in played)
        unit = "cm" if kind in ("slide", "pushed", "held") else "deg"
        started = len({t.track_id for f in shown for t in f.tracks})
        restarts = sum(t.restarted for f in shown for t in f.tracks)
        notes = {
            "seed": str(self.seed),
            "motion": f"{kind}, {self.rate:g} {unit} a frame",
            "tracks": f"{started} started, {restarts} restart(s)",
            "perception": self.pipeline.config.perception,
        }
        return TrackedSequence(shown, kind, notes=notes)


def set_scene(instances: list, *, seed: int, category: str | None, count: int) -> list:
    """The objects of an object set a view's scene holds: ``count`` of those of
    ``category`` (any if None), drawn by ``seed``, all of them when there are no more."""
    from envs.object_sets import draw_indices

    pool = [i for i in instances if category is None or i.category == category]
    if not pool:
        held = sorted({i.category for i in instances})
        raise ValueError(f"the object set holds no {category!r}; its categories: {held}")
    if len(pool) <= count:
        return pool
    return [pool[k] for k in draw_indices(len(pool), count, np.random.default_rng([seed, 23]))]


def make_controller(cfg) -> PickController:
    """The controller `flowgrasp view` serves (see ``flowgrasp.view.run``): the pipeline,
    and the object set's objects when ``cfg.object_set`` names one."""
    config = PipelineConfig.of(cfg)
    instances = None
    if cfg.object_set is not None:
        from envs.object_sets import load_object_set

        instances = load_object_set(cfg.object_set, cache_dir=cfg.cache_dir)
        # The first scene's choice is checked now, not after the server is up.
        set_scene(instances, seed=cfg.seed, category=cfg.category, count=cfg.objects)
    return PickController(
        Pipeline(config),
        instances=instances,
        track=cfg.track_config(),
        gate=cfg.gate,
        rate=cfg.rate,
    )


class LiveViewer:
    """A viewer that follows a `flowgrasp pick` run: the pipeline's ``observer``."""

    def __init__(self, pipeline: Pipeline, *, host: str, port: int) -> None:
        from flowgrasp.view.app import ViewerApp
        from flowgrasp.view.config import ViewConfig

        self.pipeline = pipeline
        self.app = ViewerApp(None, cfg=ViewConfig(host=host, port=port))
        self._parts: dict = {}
        self._panel = Panel()
        self._lock = threading.Lock()

    @property
    def url(self) -> str:
        return self.app.url

    @property
    def observer(self) -> LiveViewer:
        return self

    def _show(self, scene: TabletopScene, target: str | None = None) -> None:
        parts = {k: v for k, v in self._parts.items() if k != "errors"}
        self.app.show(scene_snapshot(scene, target=target, panel=self._panel, **parts))

    def perceived(self, scene: TabletopScene, perceived: Perceived) -> None:
        slide = self._parts.get("slide")  # a frame after a slide still shows it
        self._parts = perception_parts(self.pipeline, scene, perceived)
        if slide is not None:
            self._parts["slide"] = slide
        self._panel = Panel(
            stage="perception",
            pose_errors=self._parts["errors"],
            timings_ms=perceived.timing_ms,
            perception=perceived.perception,
        )
        self._show(scene)

    def sliding(self, scene: TabletopScene, perceived: Perceived, instance_id: int, plan) -> None:
        self._parts["slide"] = slide_view(plan)
        self._panel = dataclasses.replace(self._panel, stage="slide")
        target = _target_name(self._parts, instance_id)
        self._show(scene, target)
        self._stream(scene, target)

    def planned(self, scene: TabletopScene, perceived: Perceived, instance_id: int, plan) -> None:
        grasps, notes = grasp_parts(plan)
        self._parts["grasps"] = grasps
        self._panel = dataclasses.replace(self._panel, stage="plan", notes=notes)
        target = _target_name(self._parts, instance_id)
        self._show(scene, target)
        self._stream(scene, target)

    def _stream(self, scene: TabletopScene, target: str | None) -> None:
        """Show the scene every ``STREAM_EVERY`` simulation steps of the arm's motion."""
        counter = {"n": 0}

        def stream() -> None:
            counter["n"] += 1
            if counter["n"] % STREAM_EVERY == 0:
                self._show(scene, target)

        scene.panda.on_step = stream

    def finished(self, scene: TabletopScene, attempt: Attempt) -> None:
        scene.panda.on_step = None
        self._panel = dataclasses.replace(
            self._panel, stage="done", outcome=attempt.outcome.lower(), success=attempt.success
        )
        self._show(scene)

    def hold(self) -> None:
        """Keep serving the last state until interrupted (Ctrl-C)."""
        self.app.serve_until_interrupted(f"serving the result on {self.url}; Ctrl-C to stop")


def live_viewer(pipeline: Pipeline, *, host: str, port: int) -> LiveViewer:
    return LiveViewer(pipeline, host=host, port=port)
