"""Observe, perceive, estimate, plan, execute: the pick pipeline of `pick`, `eval-grasp`, the UI.

One ``Pipeline`` holds what is costly to build (the estimator, the perception, the planner's
kinematics) and runs episodes on seeded tabletop scenes. Every step is a method, so the UI
can run them one at a time and the evaluation can run whole episodes; ``run_episode``
strings them together and returns one ``Attempt`` record per pick.

At run time the pipeline reads the rendered frame and the robot's own state only: instances
and categories come from ``flowgrasp.perceivers`` (predicted by default, the simulator's
under ``perception='oracle'``), planning and the pre-move path check use the observed depth
points, and the physics judges the pick. The scene's truth (which body an instance is, its
true pose, what the records say of a pick) comes from ``flowgrasp.eval.truth``, read for
the records after perception is done and by the explicit oracles behind their flags.
"""

from __future__ import annotations

import functools
import itertools
import time
from dataclasses import asdict, dataclass, field, fields

import numpy as np
import torch

from envs.appearance import make_camera_model, paint
from envs.camera import RGBD, CameraIntrinsics, ViewpointSampler, render
from envs.categories import CATEGORIES, CATEGORY_NAMES, instance_seed, make_instance
from envs.colour_sensor import ColourNoise, ColourNoiseName, make_colour_noise
from envs.execute import (
    ExecutionConfig,
    ExecutionResult,
    Outcome,
    execute_plan,
    result_of_failure,
)
from envs.heldout import EPISODE_INSTANCES, episode_instance_offset
from envs.panda import HOME_Q
from envs.placement import MAX_OBJECTS, SceneKind
from envs.scene import OffTableError, SceneConfig, TabletopScene
from envs.sensor import DEFAULT_SENSOR, SensorName, make_depth_model
from flowgrasp.eval import truth
from flowgrasp.options import PipelineOptions
from flowgrasp.perceivers import Found, FoundInstance, make_perception
from flowgrasp.pre_grasp import slide_then_grasp
from grasping.cloud import VoxelIndex
from grasping.plan_types import GraspPlan, PlanFailure, PlanFailureReason
from grasping.planners import PLANNERS, make_planner, planner_class
from grasping.reach import PlannerConfig
from grasping.support import TableExtent, rest_on_plane
from perception.estimator import Classifier, Estimator, PoseEstimate
from perception.evaluation.metrics import rotation_error
from perception.frames.depth_filter import flying_pixels
from perception.shipped import SHIPPED_CHECKPOINT

REFUSALS = frozenset(
    o.name
    for o in (
        Outcome.NO_GRASP_FOUND,
        Outcome.IK_FAILED,
        Outcome.PATH_IN_COLLISION,
        Outcome.EMPTY_ESTIMATE,
        Outcome.OBJECT_UNREACHABLE,
        Outcome.UNKNOWN_OBJECT,
        Outcome.NOT_GRASPABLE_AS_PLACED,
    )
)
"""Outcomes of an attempt in which nothing moved: perception or the planner found no grasp
to execute (the protocol's "no grasp found": the round ends, and it is no grasp attempt)."""

DEFAULT_CHECKPOINT = SHIPPED_CHECKPOINT
"""The shipped model (``perception.shipped``)."""
MIN_POINTS = 32
CONTINUE_GATE_M = 0.15
"""The closed loop's second look continues the target with an instance of its category
whose centroid is within this of the target's estimated centre (a push moves it <= 8 cm)."""
REPLAN_SHIFT_M = 0.005
REPLAN_TURN_DEG = 3.0
"""The closed loop plans again when the tracked pose moved this far or turned this much."""
"""An instance with fewer valid depth points gets no pose estimate."""


@dataclass(frozen=True)
class PipelineConfig(PipelineOptions):
    """What the pipeline perceives with and plans with: the options pick, eval-grasp and view
    share (``flowgrasp.options.PipelineOptions``: perception, estimator, checkpoint, planner,
    candidates, grasp kinds, robustness, camera, segmenter, contact force, mesh cache) and
    the pipeline's own below."""

    depth_noise: bool = True
    """Apply the depth sensor model to the rendered depth."""
    colour_noise: ColourNoiseName = "none"
    """The colour camera's noise (``envs.colour_sensor``): 'none' (the exact render, or
    'indoor' with the realistic camera), 'indoor' or 'dim'."""
    sensor: SensorName = DEFAULT_SENSOR
    """Depth model: 'd435', 'd415' (``envs.sensor.DepthSensor``) or 'simple' (the older
    ``envs.camera.DepthNoise``); see docs/sensor.md."""
    plan_slack: float = 0.02
    """A pick stops planning further objects once it has a category-level plan within this
    of the highest score a plan can have (``TargetSearch``); 0: plan every object, unless
    one reaches that score exactly."""
    max_failures: int = 2
    """Multi-object rounds: stop after this many failed grasps in a row."""
    looks: int = 2
    """Views a pick may take: when nothing can be planned for from one, the camera looks
    again from another viewpoint before the pick is given up as no grasp found."""
    stop_on_refusal: bool = True
    """Multi-object rounds: stop when no grasp is found (an outcome in ``REFUSALS``), as the
    VGN / GIGA protocol does; otherwise a refusal counts as a failed grasp."""
    disturb: bool = False
    """An episode's first pick has its target pushed along the table after it was
    estimated and planned for (``envs.disturb``, seeded): the grasp planned from that look
    misses unless the robot looks again (``closed_loop``)."""
    closed_loop: bool = False
    """Before the arm moves, look again from the same viewpoint, track the target from its
    estimate (``PoseEstimator.track`` / ``IcpEstimator.track``) and plan again from the
    tracked pose when it moved (the closed loop; ``disturb`` shows what it buys)."""

    @classmethod
    def of(cls, options: PipelineOptions, **overrides) -> PipelineConfig:
        """The pipeline a command's options give (every ``PipelineOptions`` field of
        ``options``; its own checks run: the oracle rule, the planner's name);
        ``overrides`` replace fields (a column's planner, estimator or perception) or set
        the pipeline's others."""
        shared = {f.name: getattr(options, f.name) for f in fields(PipelineOptions)}
        return cls(**{**shared, **overrides})

    def execution_config(self) -> ExecutionConfig:
        """How this pipeline's plans are executed and judged."""
        return ExecutionConfig(contact_force=self.contact_force)

    def __post_init__(self) -> None:
        super().__post_init__()  # the shared options' own checks
        # Bad kinds or thresholds fail when the config is made.
        PlannerConfig(grasp_kinds=self.grasp_kinds, min_robustness=self.min_robustness)
        if self.plan_slack < 0:
            raise ValueError(f"plan_slack must be >= 0, got {self.plan_slack}")
        if self.looks < 1 or self.max_failures < 1:
            raise ValueError(
                f"looks and max_failures must be >= 1, got {self.looks} and {self.max_failures}"
            )
        make_depth_model(self.sensor)  # an unknown name fails when the config is made
        make_colour_noise(self.colour_noise)
        if self.closed_loop and self.estimator not in ("rfm", "icp"):
            raise ValueError(
                f"the closed loop tracks the target with the pose estimator; estimator "
                f"{self.estimator!r} has no tracker (use 'rfm' or 'icp')"
            )
        if self.estimator == "oracle" and self.perception != "oracle":
            raise ValueError(
                "the oracle estimator reads the true poses of the scene's objects, so it "
                "needs the true masks too: use perception 'oracle' with it"
            )
        try:
            planner = planner_class(self.planner)
        except ValueError:
            planner = None  # make_planner names the known ones when the pipeline is built
        uses_estimate = planner is not None and getattr(
            planner, "uses_estimate", planner.needs_estimate
        )
        if self.estimator == "none" and uses_estimate:
            no_estimate = sorted(
                n for n, c in PLANNERS.items() if not getattr(c, "uses_estimate", c.needs_estimate)
            )
            raise ValueError(
                f"estimator 'none' runs no pose estimator, but planner {self.planner!r} plans "
                f"from a pose estimate; use a planner that needs none ({no_estimate})"
            )


@dataclass
class Attempt:
    """One pick of one object, as the evaluation records it."""

    episode_seed: int
    attempt: int
    category: str
    """True category of the object the target instance is ('' if it is none, or no
    target was chosen)."""
    outcome: str
    reason: str
    rot_err_deg: float | None = None
    """Symmetry-aware rotation error of the fused pose, degrees (None: no estimate)."""
    trans_err_cm: float | None = None
    grasp: str | None = None
    """Template kind of the executed grasp."""
    robustness: float | None = None
    predicted_category: str | None = None
    """The category perception gave the target ('unknown' if none; the truth under the
    oracle perception)."""
    category_confidence: float | None = None
    """Its calibrated confidence."""
    timing_ms: dict[str, float] = field(default_factory=dict)
    looks: int = 1
    """Views taken for this pick (``PipelineConfig.looks``)."""
    knocked_off: list[str] = field(default_factory=list)
    """Categories of the objects that left the table during this pick (taken out of the
    scene; the episode goes on without them)."""
    tipped: list[str] = field(default_factory=list)
    """Categories of the other objects this pick knocked over (their up axis tilted past
    ``ExecutionConfig.tipped_angle``; they stay in the scene as they now lie)."""
    slides: int = 0
    """Slide strokes this pick took before its grasp (``PipelineConfig.pre_grasp``)."""
    pushed_cm: float | None = None
    """How far the disturbance moved the target before the arm moved, cm
    (``PipelineConfig.disturb``; None: no push)."""
    relooked: bool = False
    """Whether the closed loop looked again before the arm moved."""
    replanned: bool = False
    """Whether it planned again, from the tracked pose (the target had moved)."""

    @property
    def success(self) -> bool:
        return self.outcome == Outcome.SUCCESS.name

    @property
    def refused(self) -> bool:
        """Whether nothing moved (no grasp found, unreachable, unknown, ...): a pick that
        slid the object and then found no grasp moved it, and counts as tried."""
        return self.outcome in REFUSALS and self.slides == 0

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class PerceivedObject:
    """One instance of a frame: what perception found, and its pose estimate."""

    instance: FoundInstance
    points_cam: np.ndarray
    """(N, 3) its valid depth points, camera frame, metres."""
    estimate: PoseEstimate | None
    """Camera-frame pose distribution; None for an unknown category or too few points."""
    body_id: int | None = None
    """Evaluation only (never read by planning but the explicit oracles'): the scene body
    this instance matches (mask IoU >= 0.5, ``flowgrasp.eval.truth.match_objects``), None
    if it matches none."""
    T_cam_obj_true: np.ndarray | None = None
    """Evaluation only: (4, 4) that body's true pose when the frame was taken."""

    @property
    def id(self) -> int:
        return self.instance.id

    @property
    def category(self) -> str:
        return self.instance.category


@dataclass
class Perceived:
    """A frame, what perception found in it and one estimate per known object."""

    rgbd: RGBD
    found: Found
    objects: list[PerceivedObject]
    perception: str
    """'predicted' or 'oracle' (the masks' and categories' source)."""
    timing_ms: dict[str, float]

    @property
    def T_world_cam(self) -> np.ndarray:
        return self.rgbd.T_world_cam

    def object(self, instance_id: int) -> PerceivedObject:
        return next(o for o in self.objects if o.id == instance_id)

    @property
    def estimates(self) -> dict[int, PoseEstimate]:
        """instance id -> estimate, for the objects that have one."""
        return {o.id: o.estimate for o in self.objects if o.estimate is not None}

    @functools.cached_property
    def flying(self) -> np.ndarray:
        """(H, W) bool: the frame's flying pixels (``perception.frames.depth_filter``), found once
        for every object's plan and path check."""
        return flying_pixels(self.rgbd.depth)

    @functools.cached_property
    def _obstacles(self) -> tuple[np.ndarray, np.ndarray]:
        """World points of ``obstacle_mask()`` (every instance included), row-major pixel
        order, and the instance label of each: deprojected once for every object."""
        mask = self.obstacle_mask()
        return self.rgbd.points_world(mask), self.found.labels[mask]

    @functools.cached_property
    def _voxel_indexes(self) -> dict[float, VoxelIndex]:
        return {}

    def _voxel_index(self, voxel: float) -> VoxelIndex:
        if voxel not in self._voxel_indexes:
            self._voxel_indexes[voxel] = VoxelIndex(self._obstacles[0], voxel)
        return self._voxel_indexes[voxel]

    def obstacle_points(self, instance_id: int, voxel: float | None = None) -> np.ndarray:
        """(N, 3) world points of ``obstacle_mask(instance_id)``, the same as
        ``rgbd.points_world(obstacle_mask(instance_id))``; with ``voxel``, thinned to the
        first point of each voxel (``grasping.cloud.voxel_thin``), the frame sorted by voxel
        once for all its objects."""
        points, labels = self._obstacles
        keep = labels != instance_id
        if voxel is None:
            return points[keep]
        return self._voxel_index(voxel).thin(keep)

    def obstacle_mask(self, instance_id: int | None = None) -> np.ndarray:
        """(H, W) bool: valid depth pixels of everything observed but instance
        ``instance_id``, the robot itself and the flying pixels beside depth edges
        (``perception.frames.depth_filter``): the planner's and the path check's obstacles."""
        mask = (self.rgbd.depth > 0) & ~self.found.ignore & ~self.flying
        if instance_id is not None:
            mask &= self.found.labels != instance_id
        return mask


def scene_instances(seed: int, *, kind: SceneKind, num_objects: int, category: str | None):
    """The test-stream objects of episode ``seed``: one (of ``category``, or any), or
    ``num_objects`` of mixed categories (clutter, packed, pile), drawn from the 100 instances
    per category of the seed's range (development or held-out, see ``envs.heldout``):
    shapes never trained on."""
    if category is not None and category not in CATEGORIES:
        raise ValueError(f"unknown category {category!r}; expected one of {CATEGORY_NAMES}")
    count = 1 if kind == "single" else num_objects
    if not 1 <= count <= MAX_OBJECTS:
        raise ValueError(f"a scene holds 1 to {MAX_OBJECTS} objects, got {count}")
    rng = np.random.default_rng([seed, 7])
    pool = (category,) if category else CATEGORY_NAMES
    picks = [pool[int(rng.integers(len(pool)))] for _ in range(count)]
    offset = episode_instance_offset(seed)
    return [
        make_instance(c, instance_seed("test", offset + int(rng.integers(EPISODE_INSTANCES))))
        for c in picks
    ]


class Pipeline:
    """Perception + estimator + planner + execution on a ``TabletopScene``."""

    def __init__(self, config: PipelineConfig | None = None) -> None:
        self.config = config or PipelineConfig()
        self.intrinsics = CameraIntrinsics()
        self.viewpoints = ViewpointSampler()
        self.planner = make_planner(
            self.config.planner,
            config=PlannerConfig(
                grasp_kinds=self.config.grasp_kinds, min_robustness=self.config.min_robustness
            ),
        )
        self._estimator = None
        self._perception = None
        self.scene: TabletopScene | None = None

    # -- what is costly to build (on first use) ---------------------------------------------
    @property
    def estimator(self) -> Estimator | None:
        """The learned or classical estimator (loaded on first use), whose one interface
        (``perception.estimator.Estimator``) the pipeline calls; None for 'oracle' and
        'none'."""
        if self._estimator is None and self.config.estimator not in ("oracle", "none"):
            self._estimator = _load_estimator(self.config.estimator, str(self.config.checkpoint))
        return self._estimator

    @property
    def perception(self):
        """The configured perception (``flowgrasp.perceivers``), built on first use."""
        if self._perception is None:
            self._perception = make_perception(
                self.config.perception, self._classifier, self.config.segmenter
            )
        return self._perception

    def _classifier(self):
        # The category head sits on the learned estimator's encoder; an estimator without
        # one (classical, oracle, none) still classifies with the shipped model's head.
        if isinstance(self.estimator, Classifier):
            return self.estimator
        return _load_estimator("rfm", str(DEFAULT_CHECKPOINT))

    # -- steps -----------------------------------------------------------------------------
    def new_scene(
        self,
        seed: int,
        *,
        kind: SceneKind = "single",
        num_objects: int = 5,
        category: str | None = None,
        instances: list | None = None,
    ) -> TabletopScene:
        """The pipeline's scene (one simulation, made on first use), reset to a settled
        scene of ``kind`` of test objects drawn from ``seed`` (or of the given ``instances``,
        e.g. an object set's meshes, placed by ``seed``)."""
        if instances is None:
            instances = scene_instances(seed, kind=kind, num_objects=num_objects, category=category)
        if self.scene is None:
            self.scene = TabletopScene(
                config=SceneConfig(split="test", max_objects=MAX_OBJECTS),
                cache_dir=self.config.cache_dir,
            )
        self.scene.reset(seed, kind=kind, instances=instances)
        return self.scene

    def camera_pose(self, seed: int, attempt: int, look: int = 0) -> np.ndarray:
        """(4, 4) ``T_world_cam`` of view ``look`` (0: the first) before pick ``attempt`` of
        episode ``seed``."""
        key = [seed, 11, attempt] if look == 0 else [seed, 11, attempt, look]
        return self.viewpoints.sample(np.random.default_rng(key))

    def observe(
        self, scene: TabletopScene, T_world_cam: np.ndarray, rng: np.random.Generator
    ) -> RGBD:
        """Render the camera's frame: its colour through the camera model and the colour
        noise, its depth through the depth sensor model, as configured."""
        camera = make_camera_model(self.config.camera)
        colour = make_colour_noise(self.config.colour_noise)
        if camera is not None and colour is None:
            colour = ColourNoise.indoor()
        # A stream of its own (spawned, not drawn from ``rng``): the depth noise and every
        # later draw stay what they are whatever the colour side draws.
        look = None
        if colour is not None:
            look = np.random.default_rng(rng.bit_generator.seed_seq.spawn(1)[0])
        lighting = camera.lighting(look) if camera is not None else None
        rgbd = render(scene.client, self.intrinsics, T_world_cam, lighting=lighting)
        if camera is not None:
            rgbd.rgb = paint(rgbd, scene, camera, look)
        if colour is not None:
            rgbd.rgb = colour.apply(rgbd.rgb, look)
        if self.config.depth_noise:
            model = make_depth_model(self.config.sensor)
            rgbd.depth = model.apply(rgbd.depth, rng, intrinsics=self.intrinsics)
        return rgbd

    def perceive(
        self, scene: TabletopScene, T_world_cam: np.ndarray, rng: np.random.Generator
    ) -> Perceived:
        """Render the scene, find its instances and categories, and estimate every known
        object's pose in one batch."""
        t0 = time.perf_counter()
        rgbd = self.observe(scene, T_world_cam, rng)
        render_ms = 1e3 * (time.perf_counter() - t0)
        generator = torch.Generator().manual_seed(int(rng.integers(2**31)))
        perceived = self.perceive_frame(scene, rgbd, generator)
        perceived.timing_ms = {"render": render_ms, **perceived.timing_ms}
        return perceived

    def perceive_frame(
        self, scene: TabletopScene, rgbd: RGBD, generator: torch.Generator
    ) -> Perceived:
        """Instances, categories and pose estimates of one rendered frame. ``scene`` is read
        only by the oracle perception and, afterwards, to match instances to bodies for the
        records."""
        t1 = time.perf_counter()
        found = self.perception.find(rgbd, scene, generator=generator)
        t2 = time.perf_counter()
        objects = [
            PerceivedObject(instance=inst, points_cam=inst.points_cam, estimate=None)
            for inst in found.instances
        ]
        self._estimate(scene, rgbd, objects, generator)
        t3 = time.perf_counter()
        # Evaluation only, after perception is done: which scene body each instance is (the
        # records and the oracle columns read it; planning does not).
        truth.match_objects(scene, rgbd, found.labels, objects)
        if self.config.estimator == "oracle":
            truth.oracle_estimates(scene, objects, min_points=MIN_POINTS)
        timing = {
            **found.timing_ms,
            "estimate": 1e3 * (t3 - t2),
            "perceive": 1e3 * (t3 - t1),
        }
        return Perceived(
            rgbd=rgbd,
            found=found,
            objects=objects,
            perception=self.config.perception,
            timing_ms=timing,
        )

    def _estimate(self, scene, rgbd, objects: list[PerceivedObject], generator) -> None:
        """Pose distributions of the known instances with enough points, in one batch."""
        known = [o for o in objects if o.instance.known and len(o.points_cam) >= MIN_POINTS]
        estimator = self.estimator  # any perception.estimator.Estimator; None: no poses
        if estimator is None or not known:
            return
        found = estimator.estimate_batch(
            [o.points_cam for o in known],
            [o.category for o in known],
            num_candidates=self.config.num_candidates,
            generator=generator,
        )
        for o, estimate in zip(known, found):
            o.estimate = estimate

    def _before_moving(self, scene, perceived, target, plan, *, index, seed, look, rng):
        """Between the plan and the arm's first move: the seeded push (``disturb``, the
        episode's first pick only) and the closed loop's second look (``closed_loop``).
        Returns the frame, target instance and plan to execute, and what happened."""
        from envs.disturb import push_object

        loop: dict = {"done": True}
        body = perceived.object(target).body_id
        if self.config.disturb and index == 0 and body is not None:
            # A move of the world, as a hand would make; perception never reads it.
            push = push_object(scene, body, np.random.default_rng([seed, 31, index]))
            loop["pushed_cm"] = round(100.0 * push.moved_m, 3)
        if not self.config.closed_loop or not isinstance(plan, GraspPlan):
            return perceived, target, plan, loop
        previous = perceived.object(target)
        again = self.perceive(scene, self.camera_pose(seed, index, look), rng)
        loop["relooked"] = True
        found = _continued(previous, perceived.T_world_cam, again)
        if found is None:
            return perceived, target, plan, loop  # not seen again: the first plan stands
        moved = previous.estimate.transformed(perceived.T_world_cam).in_camera(again.T_world_cam)
        if self.config.estimator == "rfm":
            tracked = self.estimator.track(
                found.points_cam,
                found.category,
                moved,
                generator=torch.Generator().manual_seed(int(rng.integers(2**31))),
            ).estimate
        else:
            tracked = self.estimator.track(found.points_cam, found.category, moved)
        found.estimate = tracked
        shift = np.linalg.norm(tracked.T_cam_obj[:3, 3] - moved.T_cam_obj[:3, 3])
        turn = rotation_error(moved.T_cam_obj[:3, :3], tracked.T_cam_obj[:3, :3], tracked.symmetry)
        if shift < REPLAN_SHIFT_M and turn < np.radians(REPLAN_TURN_DEG):
            return perceived, target, plan, loop  # it has not moved: the plan stands
        loop["replanned"] = True
        return again, found.id, self.plan(scene, again, found.id, rng), loop

    def plannable(self, o: PerceivedObject) -> bool:
        """Whether the planner can plan for ``o``: it has an estimate, or (a planner that
        needs none) enough observed points."""
        if self.planner.needs_estimate:
            return o.estimate is not None
        return len(o.points_cam) >= MIN_POINTS

    def world_estimate(
        self, scene: TabletopScene, perceived: Perceived, instance_id: int
    ) -> PoseEstimate | None:
        """The 'world' estimate the planner plans instance ``instance_id`` from: its
        perceived estimate in the world frame, or (the explicit oracle planner) the truth's;
        None without one."""
        target = perceived.object(instance_id)
        if self.config.planner == "oracle":
            return truth.true_world_estimate(scene, target.body_id)
        if target.estimate is None:
            return None
        return target.estimate.transformed(perceived.T_world_cam)

    def plan(
        self,
        scene: TabletopScene,
        perceived: Perceived,
        instance_id: int,
        rng: np.random.Generator,
        table_extent: TableExtent | None = None,
        resting: bool = False,
    ) -> GraspPlan | PlanFailure:
        """Plan a grasp of instance ``instance_id`` from what was perceived: its estimate,
        its own observed points (the shape prior's profile is fitted to them), the observed
        table plane, the camera position, and the observed depth points of everything else
        as obstacles. ``resting``: the object is known to lie on the table (it was just
        slid along it), so its estimate is extended down to the observed plane
        (``grasping.support.rest_on_plane``)."""
        target = perceived.object(instance_id)
        if self.config.planner == "oracle" and target.body_id is None:
            return PlanFailure(
                PlanFailureReason.EMPTY_ESTIMATE,
                "the oracle planner's instance matches no object of the scene",
            )
        estimate_world = self.world_estimate(scene, perceived, instance_id)
        # Thinned as the planner thins them (it thins again, which changes nothing).
        points_world = perceived.obstacle_points(instance_id, voxel=self.planner.config.voxel)
        T_world_cam = perceived.T_world_cam
        object_points_world = target.points_cam @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]
        plane = perceived.found.plane_world
        if resting and estimate_world is not None and plane is not None:
            estimate_world = rest_on_plane(estimate_world, (plane[:3], float(plane[3])))
        return self.planner.plan(
            estimate_world,
            scene_points_world=points_world,
            q_current=scene.panda.joint_positions(),
            rng=rng,
            object_points_world=object_points_world,
            table_plane_world=None if plane is None else (plane[:3], float(plane[3])),
            viewpoint_world=T_world_cam[:3, 3],
            **({} if table_extent is None else {"table_extent": table_extent}),
        )

    def execute(
        self,
        scene: TabletopScene,
        perceived: Perceived,
        plan: GraspPlan | PlanFailure,
        instance_id: int,
        table_extent: TableExtent | None = None,
    ) -> ExecutionResult:
        """Run ``plan`` (or report its failure) on instance ``instance_id``: the path is
        checked against the observed points only; the physics judges the outcome."""
        if isinstance(plan, PlanFailure):
            return result_of_failure(plan)
        points_world = perceived.obstacle_points(instance_id)
        plane = perceived.found.plane_world
        return execute_plan(
            scene,
            plan,
            obstacle_points_world=points_world,
            table_plane_world=None if plane is None else (plane[:3], float(plane[3])),
            target_body=perceived.object(instance_id).body_id,
            config=self.config.execution_config(),
            table_extent=table_extent,
        )

    def clear_after(self, scene: TabletopScene, result: ExecutionResult) -> list[str]:
        """After an attempt: the object the fingers held leaves the scene, the arm goes
        home, the rest settles (so the next view sees the table as it now is). Objects that
        the pick knocked off the table are taken out of the scene; returns their
        categories."""
        if result.outcome == Outcome.SUCCESS and result.held_body is not None:
            scene.remove_object(result.held_body)
        scene.panda.open_gripper()
        scene.panda.reset_joints(HOME_Q)
        scene.settle(check=False)
        return self._remove_off_table(scene)

    @staticmethod
    def _remove_off_table(scene: TabletopScene) -> list[str]:
        """Take the objects that are off the table out of ``scene``; their categories."""
        gone = []
        for body in scene.off_table():
            gone.append(scene.object(body).category)
            scene.remove_object(body)
        return gone

    # -- whole episodes --------------------------------------------------------------------
    def run_episode(
        self,
        seed: int,
        *,
        kind: SceneKind = "single",
        num_objects: int = 5,
        category: str | None = None,
        on_attempt=None,
        observer=None,
        instances: list | None = None,
        on_placed=None,
        on_left_out=None,
    ) -> tuple[list[Attempt], int]:
        """Pick until the table is clear (single: one attempt), no grasp is found (with
        ``stop_on_refusal``) or ``max_failures`` grasps in a row fail. Returns the attempts
        and the number of objects placed.

        ``on_attempt(attempt)`` is called after each pick; ``observer`` (optional) gets the
        intermediate results: ``observer.perceived(scene, perceived)``,
        ``observer.planned(scene, perceived, instance_id, plan)`` and
        ``observer.finished(scene, attempt)``. An object that falls off the table while the
        scene first settles is taken out and not counted as placed. Whether the table is
        clear is the evaluation's judgement (the protocol's stop rule), not the robot's.
        ``instances``: the objects to place instead of drawing them from ``seed``.
        ``on_placed(categories)`` (optional) is told the true categories of the objects
        placed, for per-category declutter rates; ``on_left_out(descriptions)`` (optional) of
        the objects asked for that found no place on the table ('NAME (CATEGORY, SIZE):
        why'), so that no object vanishes unreported."""
        try:
            scene = self.new_scene(
                seed, kind=kind, num_objects=num_objects, category=category, instances=instances
            )
        except OffTableError:
            # The layout is complete and settled; only the check objected. The objects
            # still on the table make the episode.
            scene = self.scene
        if on_left_out is not None and scene.left_out:
            on_left_out(list(scene.left_out))
        self._remove_off_table(scene)
        placed = len(scene.objects)
        if on_placed is not None:
            on_placed([o.category for o in scene.objects])
        attempts: list[Attempt] = []
        failures = 0
        while scene.objects and failures < self.config.max_failures:
            rng = np.random.default_rng([seed, 13, len(attempts)])
            record = self.attempt(scene, seed=seed, index=len(attempts), rng=rng, observer=observer)
            attempts.append(record)
            if on_attempt is not None:
                on_attempt(record)
            failures = 0 if record.success else failures + 1
            if kind == "single" or (self.config.stop_on_refusal and record.refused):
                break
        return attempts, placed

    def attempt(
        self,
        scene: TabletopScene,
        *,
        seed: int,
        index: int,
        rng: np.random.Generator,
        observer=None,
        keep_held: bool = False,
    ) -> Attempt:
        """Observe, find and estimate every object, plan the most robust pick, execute it.
        When no object can be planned for, or every plan's path is refused before moving,
        look again from another viewpoint (up to ``config.looks`` views) before the attempt
        is given up as a refusal. ``keep_held``: a pick that holds its object ends with the
        arm at the lift still holding it (a place follows), not cleared away."""
        last = self.config.looks - 1
        up_before = truth.up_axes(scene)
        loop: dict = {}
        for look in range(self.config.looks):
            perceived = self.perceive(scene, self.camera_pose(seed, index, look), rng)
            if observer is not None:
                observer.perceived(scene, perceived)
            refusal = nothing_to_pick(perceived, needs_estimate=self.planner.needs_estimate)
            if refusal is not None:
                continue
            search = TargetSearch(self, scene, perceived, rng)
            ranked = iter(search)
            first = next(ranked, None)
            if first is None:  # (nothing_to_pick lets no such frame through)
                refusal = Outcome.EMPTY_ESTIMATE.name, "no object could be planned for"
                continue
            plan_ms = search.plan_ms
            if look < last and not isinstance(first[1], GraspPlan):
                continue
            t1 = time.perf_counter()
            # The best plan first; one whose path the pre-move check refuses (nothing
            # moved) gives way to the next best object's (planned then, if need be).
            for target, plan in itertools.chain([first], ranked):
                if not loop and (self.config.disturb or self.config.closed_loop):
                    perceived, target, plan, loop = self._before_moving(
                        scene, perceived, target, plan, index=index, seed=seed, look=look, rng=rng
                    )
                if observer is not None:
                    observer.planned(scene, perceived, target, plan)
                result = self.execute(scene, perceived, plan, target)
                if result.outcome != Outcome.PATH_IN_COLLISION:
                    break
            if result.outcome != Outcome.PATH_IN_COLLISION:
                break
        slides = 0
        if (
            refusal is None
            and self.config.pre_grasp == "slide"
            and result.outcome == Outcome.NOT_GRASPABLE_AS_PLACED
        ):
            slid = slide_then_grasp(
                self,
                scene,
                perceived,
                target,
                plan,
                rng=rng,
                camera_pose=self.camera_pose(seed, index, look),
                observer=observer,
            )
            # The record describes the grasp taken after the slides, from the frame it
            # was planned in.
            result, slides, plan = slid.result, slid.strokes, slid.plan
            perceived, target = slid.perceived, slid.target
        if refusal is not None:
            record = Attempt(seed, index, "", *refusal, looks=look + 1)
            truth.describe_refusal(record, scene, perceived)
            record.timing_ms.update(perceived.timing_ms)
            if observer is not None:
                observer.finished(scene, record)
            return record
        execute_ms = 1e3 * (time.perf_counter() - t1)
        record = _pick_record(perceived.object(target), plan, result, seed=seed, index=index)
        truth.describe_target(record, scene, perceived.object(target))
        record.looks = look + 1
        record.slides = slides
        record.pushed_cm = loop.get("pushed_cm")
        record.relooked = loop.get("relooked", False)
        record.replanned = loop.get("replanned", False)
        record.timing_ms.update(perceived.timing_ms, plan=plan_ms, execute=execute_ms)
        if observer is not None:
            observer.finished(scene, record)
        if keep_held and result.outcome == Outcome.SUCCESS:
            record.knocked_off = self._remove_off_table(scene)
        else:
            record.knocked_off = self.clear_after(scene, result)
        record.tipped = truth.tipped_others(scene, up_before, perceived.object(target).body_id)
        return record


def _pick_record(
    target: PerceivedObject, plan, result: ExecutionResult, *, seed: int, index: int
) -> Attempt:
    """The ``Attempt`` record of one executed (or failed) pick as the robot knows it: the
    physics' outcome, what perception called the target, the grasp; its truth (the object's
    category, the pose error) is ``flowgrasp.eval.truth.describe_target``'s to add."""
    record = Attempt(seed, index, "", result.outcome.name, result.reason)
    record.predicted_category = target.category
    record.category_confidence = target.instance.confidence
    if isinstance(plan, GraspPlan):
        record.grasp, record.robustness = plan.name, float(plan.robustness)
    return record


def nothing_to_pick(perceived: Perceived, *, needs_estimate: bool = True) -> tuple[str, str] | None:
    """(outcome, reason) when no perceived object can be planned for, else None.
    ``needs_estimate``: the planner's (False: any object with enough points will do)."""
    if not perceived.objects:
        return Outcome.EMPTY_ESTIMATE.name, f"nothing found: {perceived.found.reason}"
    if not needs_estimate:
        if any(len(o.points_cam) >= MIN_POINTS for o in perceived.objects):
            return None
        return Outcome.EMPTY_ESTIMATE.name, f"every object has fewer than {MIN_POINTS} points"
    if any(o.estimate is not None for o in perceived.objects):
        return None
    unknown = [o for o in perceived.objects if not o.instance.known]
    if unknown:
        return (
            Outcome.UNKNOWN_OBJECT.name,
            f"{len(unknown)} object(s) of no known category (best confidence "
            f"{max(o.instance.confidence for o in unknown):.2f}); nothing attempted",
        )
    return Outcome.EMPTY_ESTIMATE.name, f"every object has fewer than {MIN_POINTS} points"


class TargetSearch:
    """The objects of a frame in the order a pick tries them, planned only as far as needed.

    Iterating yields (instance id, plan) best first, as ``ranked_targets`` orders a plan of
    every plannable object: category-level plans by score, then fallback plans, ties in
    the frame's order; if no object gets a plan, the first object with its failure alone.
    Objects are planned in the frame's order, and the search stops planning once the best
    plan not yet yielded is a category-level one within ``config.plan_slack`` of the
    highest score any plan can have (``planner.score_bound``): no other object could beat it
    by more. A pick that executes its first target plans one object of a tidy scene, not
    all of them; a refused path makes it plan on.
    """

    def __init__(self, pipeline: Pipeline, scene, perceived: Perceived, rng) -> None:
        self.pipeline, self.scene, self.perceived, self.rng = pipeline, scene, perceived, rng
        self.objects = [o.id for o in perceived.objects if pipeline.plannable(o)]
        self.plans: dict[int, GraspPlan | PlanFailure] = {}
        self.elapsed_ms = 0.0
        self.good_enough = pipeline.planner.score_bound - pipeline.config.plan_slack

    @property
    def plan_ms(self) -> float:
        """Mean milliseconds per object planned so far."""
        return self.elapsed_ms / max(len(self.plans), 1)

    def _plan_next(self) -> None:
        instance_id = self.objects[len(self.plans)]
        tick = time.perf_counter()
        self.plans[instance_id] = self.pipeline.plan(
            self.scene, self.perceived, instance_id, self.rng
        )
        self.elapsed_ms += 1e3 * (time.perf_counter() - tick)

    def __iter__(self):
        order = {b: k for k, b in enumerate(self.objects)}
        tried: set[int] = set()
        while True:
            open_plans = [
                b for b, p in self.plans.items() if isinstance(p, GraspPlan) and b not in tried
            ]
            best = min(open_plans, key=lambda b: (*_rank(self.plans[b]), order[b]), default=None)
            unplanned = len(self.plans) < len(self.objects)
            settled = best is not None and (
                not self.plans[best].fallback and self.plans[best].score >= self.good_enough
            )
            if unplanned and not settled:
                self._plan_next()
                continue
            if best is None:
                if not tried and self.plans:  # nothing planned: the first object's failure
                    first = self.objects[0]
                    yield first, self.plans[first]
                return
            tried.add(best)
            yield best, self.plans[best]


def best_target(plans: dict[int, GraspPlan | PlanFailure]) -> int:
    """The object to pick: the planned one with the highest score, else the first."""
    return ranked_targets(plans)[0]


def ranked_targets(plans: dict[int, GraspPlan | PlanFailure]) -> list[int]:
    """The objects in the order they are tried: the planned ones by score, best first (ties
    in their order in ``plans``), a fallback planner's plans after every other; if none
    was planned, the first object alone."""
    planned = [b for b, p in plans.items() if isinstance(p, GraspPlan)]
    if planned:
        return sorted(planned, key=lambda b: _rank(plans[b]))
    return [next(iter(plans))]


def _rank(plan: GraspPlan) -> tuple[bool, float]:
    """The sort key of a plan among a frame's: category-level plans before fallback ones,
    then by score, best first."""
    return plan.fallback, -plan.score


def _continued(previous: PerceivedObject, T_world_cam_before: np.ndarray, again: Perceived):
    """The instance of a second look that continues ``previous``: of its category, with an
    estimate, its points' centroid nearest the previous estimate's centre (world frame),
    within ``CONTINUE_GATE_M``; None if none is."""
    centre = (T_world_cam_before @ previous.estimate.T_cam_obj)[:3, 3]
    best, best_d = None, CONTINUE_GATE_M
    for o in again.objects:
        if o.category != previous.category or o.estimate is None or not len(o.points_cam):
            continue
        c = again.T_world_cam[:3, :3] @ o.points_cam.mean(0) + again.T_world_cam[:3, 3]
        d = float(np.linalg.norm(c - centre))
        if d <= best_d:
            best, best_d = o, d
    return best


@functools.lru_cache(maxsize=4)
def _load_estimator(name: str, checkpoint: str, *, device: torch.device | None = None) -> Estimator:
    """The estimator ``name`` ('rfm' from ``checkpoint``, its networks on ``device``, None:
    the CPU; or 'icp')."""
    if name == "rfm":
        from perception.estimator import PoseEstimator

        return PoseEstimator.from_checkpoint(checkpoint, device=device)
    if name == "icp":
        from perception.baselines import CategoryTemplate, IcpEstimator

        templates = {
            c: CategoryTemplate.from_mesh(
                make_instance(c, instance_seed("train", 0)).visual, CATEGORIES[c].symmetry
            )
            for c in CATEGORY_NAMES
        }
        return IcpEstimator(templates)
    raise ValueError(f"unknown estimator {name!r}; expected 'rfm', 'icp', 'oracle' or 'none'")


def _fmt(value: float | None, unit: str, digits: int = 1) -> str:
    return "-" if value is None else f"{value:.{digits}f}{unit}"


def format_attempt(a: Attempt) -> str:
    """One human-readable line per pick."""
    t = a.timing_ms
    stages = " ".join(
        f"{k} {t[k]:.0f}"
        for k in ("render", "segment", "classify", "estimate", "plan", "execute")
        if k in t
    )
    grasp = "-" if a.grasp is None else f"{a.grasp} (robustness {a.robustness:.2f})"
    seen = a.predicted_category or "-"
    if a.category_confidence is not None:
        seen += f" {a.category_confidence:.2f}"
    if a.category and a.predicted_category and a.predicted_category != a.category:
        seen += f", truly {a.category}"
    return (
        f"pick {a.attempt + 1}: {seen:<12} pose error {_fmt(a.rot_err_deg, ' deg')}, "
        f"{_fmt(a.trans_err_cm, ' cm', 2)} | grasp {grasp} | {a.outcome}"
        f"{'' if a.success else ' (' + a.reason + ')'} | ms: {stages}"
    )
