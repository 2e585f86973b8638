"""What the web UI draws: a plain, validated data snapshot of one moment of a pick.

The pipeline fills a :class:`Snapshot` (numpy only, world frame, metres, radians) and the
viewer draws it; neither side knows the other's insides. Every array is checked on
construction, so a wrong shape fails where the snapshot is built, with the field's name,
instead of as a broken scene in a browser.

Shapes: V vertices, F faces, N points, M pose candidates, G grasp candidates.

Objects are the scene's truth; instances are what perception found in the frame. A pose
distribution goes by the name of the object it is, where the truth knows one, else by its
instance's name, ``instance_<id>``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

PANDA_JOINT_NAMES: tuple[str, ...] = (
    *(f"panda_joint{i}" for i in range(1, 8)),
    "panda_finger_joint1",
    "panda_finger_joint2",
)
"""Order of :attr:`RobotView.joint_positions`: the 9 movable joints of ``panda.urdf``."""
UNKNOWN_CATEGORY = "unknown"
"""The category of an instance the category head does not recognise."""


def _array(
    value: object,
    shape: tuple[int | None, ...],
    where: str,
    *,
    dtype=np.float64,
    allow_nan: bool = False,
) -> np.ndarray:
    """``value`` as an array of ``dtype`` whose shape matches ``shape`` (None: any size)."""
    array = np.asarray(value)
    if array.ndim != len(shape) or any(
        want is not None and got != want for got, want in zip(array.shape, shape)
    ):
        dims = ["*" if s is None else str(s) for s in shape]
        spec = f"({dims[0]},)" if len(dims) == 1 else "(" + ", ".join(dims) + ")"
        raise ValueError(f"{where}: expected shape {spec}, got {array.shape}")
    if dtype is not None:
        array = array.astype(dtype)
        if not np.all(np.isfinite(array) | (allow_nan & np.isnan(array))):
            raise ValueError(f"{where}: contains NaN or infinite values")
    return array


def _transforms(value: object, lead: tuple[int | None, ...], where: str) -> np.ndarray:
    """Rigid transforms of shape ``(*lead, 4, 4)``: orthonormal rotation, last row 0 0 0 1."""
    T = _array(value, (*lead, 4, 4), where)
    R = T[..., :3, :3]
    if not np.allclose(R @ np.swapaxes(R, -1, -2), np.eye(3), atol=1e-4) or np.any(
        np.linalg.det(R) < 0
    ):
        raise ValueError(f"{where}: rotation part is not a proper rotation matrix")
    if not np.allclose(T[..., 3, :], [0.0, 0.0, 0.0, 1.0]):
        raise ValueError(f"{where}: last row must be [0, 0, 0, 1]")
    return T


def _rgb(value: object, where: str) -> tuple[int, int, int]:
    rgb = tuple(int(c) for c in np.asarray(value).reshape(-1))
    if len(rgb) != 3 or not all(0 <= c <= 255 for c in rgb):
        raise ValueError(f"{where}: expected an RGB triple of 0-255 integers, got {value!r}")
    return rgb  # type: ignore[return-value]


def _set(obj: object, name: str, value: object) -> None:
    # Frozen dataclasses: store the validated, converted value in place of the input.
    object.__setattr__(obj, name, value)


@dataclass(frozen=True)
class TableView:
    """The table, drawn as a box."""

    T_world_table: np.ndarray
    """(4, 4) pose of the box centre."""
    size: np.ndarray
    """(3,) box extents (x, y, z), metres."""
    color: tuple[int, int, int] = (196, 170, 132)

    def __post_init__(self) -> None:
        _set(self, "T_world_table", _transforms(self.T_world_table, (), "TableView.T_world_table"))
        _set(self, "size", _array(self.size, (3,), "TableView.size"))
        _set(self, "color", _rgb(self.color, "TableView.color"))


@dataclass(frozen=True)
class ObjectView:
    """One object on the table: its mesh in the canonical object frame and its pose."""

    name: str
    """Unique within a snapshot; also keys :class:`PoseCandidates` and the pose errors."""
    category: str
    mesh_vertices: np.ndarray
    """(V, 3) metres, object frame."""
    mesh_faces: np.ndarray
    """(F, 3) vertex indices, counter-clockwise seen from outside."""
    T_world_obj: np.ndarray
    """(4, 4) true pose (the simulation's)."""
    color: tuple[int, int, int] = (170, 170, 170)

    def __post_init__(self) -> None:
        where = f"ObjectView {self.name!r}"
        vertices = _array(self.mesh_vertices, (None, 3), f"{where}.mesh_vertices")
        faces = _array(self.mesh_faces, (None, 3), f"{where}.mesh_faces", dtype=None)
        if not np.issubdtype(faces.dtype, np.integer):
            raise ValueError(f"{where}.mesh_faces: expected integer indices, got {faces.dtype}")
        if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
            raise ValueError(f"{where}.mesh_faces: index out of range for {len(vertices)} vertices")
        _set(self, "mesh_vertices", vertices)
        _set(self, "mesh_faces", faces.astype(np.int32))
        _set(self, "T_world_obj", _transforms(self.T_world_obj, (), f"{where}.T_world_obj"))
        _set(self, "color", _rgb(self.color, f"{where}.color"))


@dataclass(frozen=True)
class RobotView:
    """The Panda's joint state."""

    joint_positions: np.ndarray
    """(9,) radians for the 7 arm joints, metres for the 2 fingers (order PANDA_JOINT_NAMES)."""
    T_world_base: np.ndarray = field(default_factory=lambda: np.eye(4))
    """(4, 4) pose of ``panda_link0``."""

    @classmethod
    def from_arm(
        cls, *, q_arm: np.ndarray, finger_width: float, T_world_base: np.ndarray | None = None
    ) -> RobotView:
        """From (7,) arm joints and the distance between the finger pads (metres)."""
        q = np.concatenate([np.asarray(q_arm, dtype=np.float64), [0.5 * finger_width] * 2])
        return cls(
            joint_positions=q, T_world_base=np.eye(4) if T_world_base is None else T_world_base
        )

    def __post_init__(self) -> None:
        q = _array(self.joint_positions, (len(PANDA_JOINT_NAMES),), "RobotView.joint_positions")
        _set(self, "joint_positions", q)
        _set(self, "T_world_base", _transforms(self.T_world_base, (), "RobotView.T_world_base"))


@dataclass(frozen=True)
class CameraView:
    """The observing camera: OpenCV frame (x right, y down, z forward) and pinhole intrinsics."""

    T_world_cam: np.ndarray
    """(4, 4)."""
    fx: float
    fy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        _set(self, "T_world_cam", _transforms(self.T_world_cam, (), "CameraView.T_world_cam"))
        if min(self.fx, self.fy) <= 0 or min(self.width, self.height) <= 0:
            raise ValueError("CameraView: fx, fy, width and height must be positive")


@dataclass(frozen=True)
class PointCloud:
    """The observed points, in their RGB colours."""

    points_world: np.ndarray
    """(N, 3) metres."""
    colors: np.ndarray
    """(N, 3) uint8 RGB."""

    def __post_init__(self) -> None:
        points = _array(self.points_world, (None, 3), "PointCloud.points_world")
        colors = _array(self.colors, (len(points), 3), "PointCloud.colors", dtype=None)
        if colors.dtype != np.uint8:
            raise ValueError(f"PointCloud.colors: expected dtype uint8, got {colors.dtype}")
        _set(self, "points_world", points)
        _set(self, "colors", colors)


@dataclass(frozen=True)
class InstanceView:
    """One instance perception found in the frame: its points, category and confidence."""

    id: int
    """Its label in the frame, >= 1 (also picks its mask colour)."""
    category: str
    """Predicted category; ``UNKNOWN_CATEGORY`` when none is recognised."""
    confidence: float
    """Calibrated probability of ``category`` (of the best category, for an unknown one)."""
    points_world: np.ndarray
    """(N, 3) its observed points, metres."""
    color: tuple[int, int, int]
    """Its mask colour."""
    true_category: str | None = None
    """Evaluation only: the category of the object it truly is, where known."""
    object_name: str | None = None
    """Evaluation only: the :class:`ObjectView` it matches, if any."""

    @property
    def name(self) -> str:
        """The matched object's name, else ``instance_<id>``."""
        return self.object_name if self.object_name is not None else f"instance_{self.id}"

    @property
    def known(self) -> bool:
        return self.category != UNKNOWN_CATEGORY

    @property
    def wrong(self) -> bool:
        """A recognised category that the truth contradicts."""
        return self.known and self.true_category not in (None, self.category)

    def __post_init__(self) -> None:
        where = f"InstanceView {self.id!r}"
        if isinstance(self.id, bool) or not isinstance(self.id, int | np.integer) or self.id < 1:
            raise ValueError(f"{where}.id: expected an integer >= 1")
        _set(self, "id", int(self.id))
        if not isinstance(self.category, str) or not self.category:
            raise ValueError(f"{where}.category: expected a category name, got {self.category!r}")
        truth = self.true_category
        if truth is not None and (not isinstance(truth, str) or truth in ("", UNKNOWN_CATEGORY)):
            raise ValueError(f"{where}.true_category: expected a known category, got {truth!r}")
        confidence = float(self.confidence)
        # A float32 softmax may round a certain class a hair above 1.
        if not 0.0 <= confidence <= 1.0 + 1e-6:
            raise ValueError(f"{where}.confidence: expected a probability, got {confidence}")
        _set(self, "confidence", min(confidence, 1.0))
        _set(self, "points_world", _array(self.points_world, (None, 3), f"{where}.points_world"))
        _set(self, "color", _rgb(self.color, f"{where}.color"))


@dataclass(frozen=True)
class PoseCandidates:
    """The estimator's pose distribution for one instance, in the world frame."""

    object_name: str
    """The instance's name (:attr:`InstanceView.name`): the object it matches, if known."""
    # Named like PoseEstimate.samples_T_world_obj: frame names keep their capital T.
    samples_T_world_obj: np.ndarray  # noqa: N815
    """(M, 4, 4) pose samples."""
    log_likelihoods: np.ndarray
    """(M,) log-likelihood of each sample; NaN where the estimator computed none."""
    T_world_fused: np.ndarray
    """(4, 4) the fused pose the planner uses."""
    size: np.ndarray
    """(3,) estimated bounding-box extents (x, y, z), metres."""
    T_world_true: np.ndarray | None = None
    """(4, 4) ground truth, if known."""

    def __post_init__(self) -> None:
        where = f"PoseCandidates {self.object_name!r}"
        samples = _transforms(self.samples_T_world_obj, (None,), f"{where}.samples_T_world_obj")
        ll = _array(
            self.log_likelihoods, (len(samples),), f"{where}.log_likelihoods", allow_nan=True
        )
        _set(self, "samples_T_world_obj", samples)
        _set(self, "log_likelihoods", ll)
        _set(self, "T_world_fused", _transforms(self.T_world_fused, (), f"{where}.T_world_fused"))
        size = _array(self.size, (3,), f"{where}.size")
        if np.any(size <= 0):
            raise ValueError(f"{where}.size: extents must be positive, got {size}")
        _set(self, "size", size)
        if self.T_world_true is not None:
            _set(self, "T_world_true", _transforms(self.T_world_true, (), f"{where}.T_world_true"))


@dataclass(frozen=True)
class GraspCandidates:
    """Scored grasp candidates.

    A grasp frame is ``panda_grasptarget``'s: origin between the fingertips, +z the approach
    direction (from the hand towards the object), +y the axis the fingers close along.
    """

    T_world_grasp: np.ndarray
    """(G, 4, 4)."""
    widths: np.ndarray
    """(G,) finger opening, metres (0 to 0.08 for the Panda)."""
    scores: np.ndarray
    """(G,) robustness score, higher is better."""
    chosen: int | None = None
    """Index of the grasp the planner picked, if any."""

    def __post_init__(self) -> None:
        T = _transforms(self.T_world_grasp, (None,), "GraspCandidates.T_world_grasp")
        _set(self, "T_world_grasp", T)
        _set(self, "widths", _array(self.widths, (len(T),), "GraspCandidates.widths"))
        _set(self, "scores", _array(self.scores, (len(T),), "GraspCandidates.scores"))
        if self.chosen is not None and not 0 <= self.chosen < len(T):
            raise ValueError(f"GraspCandidates.chosen: {self.chosen} is not in [0, {len(T)})")


@dataclass(frozen=True)
class PlaceTargetView:
    """Where a place sets the held object down: its estimated box at the pose the place
    aims at (a ghost of the object there), world frame."""

    T_world_target: np.ndarray
    """(4, 4) the object's pose at the target (its canonical frame upright)."""
    size: np.ndarray
    """(3,) the estimated bounding-box extents, metres."""
    confidence: float
    """Weighted share of the pose samples under which the object lands within tolerance."""

    def __post_init__(self) -> None:
        where = "PlaceTargetView"
        T = _transforms(self.T_world_target, (), f"{where}.T_world_target")
        _set(self, "T_world_target", T)
        size = _array(self.size, (3,), f"{where}.size")
        if np.any(size <= 0):
            raise ValueError(f"{where}.size: extents must be positive, got {size}")
        _set(self, "size", size)
        if not 0.0 <= float(self.confidence) <= 1.0 + 1e-9:
            raise ValueError(f"{where}.confidence: {self.confidence} is not in [0, 1]")


@dataclass(frozen=True)
class SlideView:
    """A slide pre-grasp (``grasping.slide.SlidePlan``): where the closed fingertips press
    and where the drag ends, world frame, metres."""

    contact_world: np.ndarray
    """(3,) where the fingertips first press: a point on the object's top."""
    end_world: np.ndarray
    """(3,) where they stop pressing."""

    def __post_init__(self) -> None:
        for name in ("contact_world", "end_world"):
            _set(self, name, _array(getattr(self, name), (3,), f"SlideView.{name}"))

    @property
    def distance(self) -> float:
        """Length of the drag, metres."""
        return float(np.linalg.norm(self.end_world - self.contact_world))


@dataclass(frozen=True)
class PoseError:
    """Symmetry-aware error of a fused pose against the ground truth (report units)."""

    rotation_deg: float
    translation_cm: float


@dataclass(frozen=True)
class Panel:
    """The numbers shown beside the scene."""

    stage: str = ""
    """What the snapshot shows, e.g. 'scene', 'perception', 'plan', 'executing', 'done'."""
    pose_errors: Mapping[str, PoseError] = field(default_factory=dict)
    """Object name -> error of its fused pose."""
    timings_ms: Mapping[str, float] = field(default_factory=dict)
    """Step name -> wall time, milliseconds."""
    outcome: str | None = None
    """The pick's outcome (e.g. 'success', 'dropped', 'no_grasp'), once executed."""
    success: bool | None = None
    """Whether the outcome counts as a success (colours the outcome)."""
    notes: Mapping[str, str] = field(default_factory=dict)
    """Further key -> value lines (scores, seeds, ...), shown as given."""
    perception: str | None = None
    """Where the instances and categories came from, e.g. 'predicted' or 'oracle'."""

    def __post_init__(self) -> None:
        _set(self, "pose_errors", dict(self.pose_errors))
        _set(self, "timings_ms", {k: float(v) for k, v in self.timings_ms.items()})
        _set(self, "notes", dict(self.notes))


@dataclass(frozen=True)
class Snapshot:
    """Everything the viewer draws at one moment. Every part is optional."""

    table: TableView | None = None
    objects: tuple[ObjectView, ...] = ()
    robot: RobotView | None = None
    camera: CameraView | None = None
    point_cloud: PointCloud | None = None
    instances: tuple[InstanceView, ...] = ()
    """What perception found, each matching at most one object and each object at most one."""
    poses: tuple[PoseCandidates, ...] = ()
    """Pose distributions, at most one per object or instance."""
    grasps: GraspCandidates | None = None
    place: PlaceTargetView | None = None
    """Where the held object is to be set down (after a pick, for a place)."""
    slide: SlideView | None = None
    """The slide pre-grasp of an object refused as it lies, while and after it is slid."""
    target: str | None = None
    """The object (or instance) being picked; its candidates are shown by default."""
    panel: Panel = field(default_factory=Panel)

    def __post_init__(self) -> None:
        _set(self, "objects", tuple(self.objects))
        _set(self, "instances", tuple(self.instances))
        _set(self, "poses", tuple(self.poses))
        names = [o.name for o in self.objects]
        if len(set(names)) != len(names):
            raise ValueError(f"Snapshot.objects: duplicate object names in {names}")
        ids = [i.id for i in self.instances]
        if len(set(ids)) != len(ids):
            raise ValueError(f"Snapshot.instances: duplicate instance ids in {ids}")
        self._check_matches()
        shown = [*names, *(i.name for i in self.instances if i.object_name is None)]
        pose_names = [p.object_name for p in self.poses]
        if len(set(pose_names)) != len(pose_names):
            raise ValueError(f"Snapshot.poses: more than one distribution for {pose_names}")
        for name in [*pose_names, *([self.target] if self.target is not None else [])]:
            if name not in shown:
                raise ValueError(
                    f"Snapshot: {name!r} is not one of the objects or instances {shown}"
                )

    def _check_matches(self) -> None:
        categories = {o.name: o.category for o in self.objects}
        matched = [i.object_name for i in self.instances if i.object_name is not None]
        if len(set(matched)) != len(matched):
            raise ValueError(f"Snapshot.instances: an object is matched twice in {matched}")
        for inst in self.instances:
            where = f"InstanceView {inst.id}"
            if inst.object_name is None:
                if inst.name in categories:
                    raise ValueError(f"{where}: its name {inst.name!r} is an object's name")
            elif inst.object_name not in categories:
                raise ValueError(
                    f"{where}.object_name: {inst.object_name!r} is not one of the objects "
                    f"{list(categories)}"
                )
            elif inst.true_category not in (None, categories[inst.object_name]):
                raise ValueError(
                    f"{where}.true_category: {inst.true_category!r}, but its object "
                    f"{inst.object_name!r} is a {categories[inst.object_name]!r}"
                )

    def pose_of(self, name: str | None) -> PoseCandidates | None:
        """The pose distribution of object or instance ``name``, if the snapshot has one."""
        return next((p for p in self.poses if p.object_name == name), None)

    def instance_of(self, name: str | None) -> InstanceView | None:
        """The instance called ``name`` (or matching object ``name``), if any."""
        return next((i for i in self.instances if i.name == name), None)
