"""What a scene holds and where objects start: drawn instances, rest orientations, layouts.

Scene kinds (``SCENE_KINDS``):

- ``single``: one object, upright or (for categories that can) lying on its side.
- ``clutter``: 2..``max_objects`` objects well apart (bounding circles never touch).
- ``packed``: ``pile_objects`` objects upright and tight (VGN / GIGA's packed scenes): each
  object's footprint (the convex hull of its mesh seen from above) is kept ``PACKED_GAP``
  from the others', and the square the centres are drawn from starts as small as the
  footprints' total area allows and grows only when an object finds no spot.
- ``pile``: ``pile_objects`` objects in random orientations dropped one after another into
  a square box that is then removed (VGN / GIGA's pile scenes); the physics of the drop is
  the scene's (``envs.scene.TabletopScene``), this module draws the start poses.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Literal

import numpy as np

from envs.categories import (
    CATEGORY_NAMES,
    ObjectInstance,
    Split,
    get_category,
    instance_seed,
    is_known_category,
    make_instance,
)
from envs.shapes import SECTIONS
from geometry.rigid import make_T, rot_x, rot_y, rot_z

DROP_CLEARANCE = 0.002
"""Objects start this far above the table (metres) and settle onto it."""
SCENE_KINDS = ("single", "clutter", "packed", "pile")
SceneKind = Literal["single", "clutter", "packed", "pile"]
MAX_OBJECTS = 8
"""The most objects a scene holds."""
PACKED_GAP = 0.004
"""Least distance between two packed objects' footprints, metres."""
PILE_BOX_SIDE = (0.24, 0.32)
"""Inner side of the pile's box, metres: from the objects' total footprint, within these."""
PILE_CENTRE = (0.5, 0.0)
"""Where packed and pile scenes are centred on the table (x, y), metres."""


@dataclass(frozen=True)
class SceneConfig:
    """What ``TabletopScene.reset`` puts on the table."""

    categories: tuple[str, ...] = CATEGORY_NAMES
    """Categories objects are drawn from (uniformly unless ``category_weights``)."""
    category_weights: tuple[float, ...] | None = None
    """Relative draw weight of each of ``categories`` (the training split gives the
    categories with the most varied shapes, mugs and boxes, more); None: uniform."""
    split: Split = "train"
    """Instance seed stream: 'train' or 'test' objects."""
    num_instances: int = 100
    """Instances per category in the pool a scene draws from (instance indices
    ``instance_offset`` .. ``instance_offset + num_instances - 1``)."""
    instance_offset: int = 0
    """First instance index of the pool (``envs.heldout``: held-out pools start at 1000)."""
    clutter_fraction: float = 0.5
    """Probability that a scene is clutter rather than a single object."""
    packed_fraction: float = 0.0
    """Probability that a scene is packed (drawn after clutter: single takes what is left)."""
    pile_fraction: float = 0.0
    """Probability that a scene is a pile."""
    max_objects: int = 6
    """A clutter scene holds 2..max_objects objects (fewer if they do not fit)."""
    pile_objects: tuple[int, int] = (5, 8)
    """A packed or pile scene holds this many objects (inclusive range)."""
    lying_fraction: float = 0.3
    """Probability that an object of a category that can lie is placed on its side."""
    workspace_x: tuple[float, float] = (0.35, 0.65)
    """x range of object centres, metres (reachable, in front of the robot)."""
    workspace_y: tuple[float, float] = (-0.2, 0.2)
    """y range of object centres, metres."""
    settle_steps: int = 1200
    """Cap on simulation steps while objects settle."""

    def __post_init__(self) -> None:
        for name in self.categories:
            get_category(name)
        if self.category_weights is not None:
            w = np.asarray(self.category_weights, dtype=float)
            if w.shape != (len(self.categories),) or not np.all(np.isfinite(w)) or np.any(w < 0):
                raise ValueError(
                    f"category_weights must be {len(self.categories)} finite weights >= 0, one "
                    f"per category, got {self.category_weights}"
                )
            if w.sum() <= 0:
                raise ValueError("category_weights must not all be 0")
        if self.num_instances < 1 or self.instance_offset < 0:
            raise ValueError(
                f"need num_instances >= 1 and instance_offset >= 0, got {self.num_instances} "
                f"and {self.instance_offset}"
            )
        if not 1 <= self.max_objects <= MAX_OBJECTS:
            raise ValueError(f"max_objects must be 1-{MAX_OBJECTS}, got {self.max_objects}")
        low, high = self.pile_objects
        if not 1 <= low <= high <= MAX_OBJECTS:
            raise ValueError(
                f"pile_objects must be a range within 1-{MAX_OBJECTS}, got {self.pile_objects}"
            )
        fractions = (self.clutter_fraction, self.packed_fraction, self.pile_fraction)
        if any(not 0.0 <= f <= 1.0 for f in fractions) or sum(fractions) > 1.0 + 1e-9:
            raise ValueError(
                "clutter_fraction, packed_fraction and pile_fraction must be in [0, 1] and sum "
                f"to at most 1, got {fractions}"
            )


@functools.lru_cache(maxsize=2048)
def _cached_instance(category: str, seed: int) -> ObjectInstance:
    # Generation costs milliseconds; a datagen worker meets each pool instance many times.
    return make_instance(category, seed)


def draw_kind(config: SceneConfig, rng: np.random.Generator) -> SceneKind:
    """A scene kind drawn with the config's fractions (one uniform draw: a config without
    packed or pile scenes draws exactly as before they existed)."""
    u = rng.random()
    for kind, upto in (
        ("clutter", config.clutter_fraction),
        ("packed", config.clutter_fraction + config.packed_fraction),
        ("pile", config.clutter_fraction + config.packed_fraction + config.pile_fraction),
    ):
        if u < upto:
            return kind
    return "single"


def object_count(config: SceneConfig, kind: SceneKind, rng: np.random.Generator) -> int:
    """How many objects a scene of ``kind`` draws."""
    if kind == "single":
        return 1
    if kind == "clutter":
        low = min(2, config.max_objects)
        return int(rng.integers(low, config.max_objects + 1))
    low, high = config.pile_objects
    return int(rng.integers(low, high + 1))


def draw_layout(
    config: SceneConfig,
    rng: np.random.Generator,
    *,
    kind: SceneKind | None = None,
    instances: list[ObjectInstance] | None = None,
    table_z: float = 0.0,
) -> list[tuple[ObjectInstance, np.ndarray]]:
    """Draw a scene's objects (unless ``instances`` are given) and their start poses.

    Args:
        config: what to draw from.
        rng: the scene's random stream.
        kind: one of ``SCENE_KINDS``; None draws it with the config's fractions. With
            ``instances`` given, None lays them out as clutter (or a single object).
        instances: objects to place instead of drawn ones.
        table_z: height of the table top, metres.
    Returns:
        (instance, T_world_obj) pairs; see ``sample_layout``, ``packed_layout`` and
        ``pile_layout``.
    """
    if kind is not None and kind not in SCENE_KINDS:
        raise ValueError(f"unknown scene kind {kind!r}; expected one of {SCENE_KINDS}")
    if instances is None:
        if kind is None:
            kind = draw_kind(config, rng)
        instances = []
        for _ in range(object_count(config, kind, rng)):
            if config.category_weights is None:
                category = config.categories[int(rng.integers(len(config.categories)))]
            else:
                p = np.asarray(config.category_weights, dtype=float)
                category = config.categories[int(rng.choice(len(p), p=p / p.sum()))]
            index = config.instance_offset + int(rng.integers(config.num_instances))
            instances.append(_cached_instance(category, instance_seed(config.split, index)))
    if kind == "packed":
        return packed_layout(instances, rng, table_z=table_z)
    if kind == "pile":
        return pile_layout(instances, rng, table_z=table_z)
    # An object of no known category never lies (and, short-circuiting, draws nothing).
    lying = [
        is_known_category(i.category)
        and get_category(i.category).can_lie
        and rng.random() < config.lying_fraction
        for i in instances
    ]
    rotations = [rest_rotation(i, lie, rng) for i, lie in zip(instances, lying)]
    return sample_layout(
        instances, rotations, rng, config.workspace_x, config.workspace_y, table_z=table_z
    )


def bbox_corners(size: np.ndarray) -> np.ndarray:
    """(8, 3) corners of the canonical bbox of extents ``size`` (3,), metres."""
    signs = np.array(np.meshgrid([-0.5, 0.5], [-0.5, 0.5], [-0.5, 0.5])).reshape(3, -1).T
    return signs * np.asarray(size)


def rest_rotation(instance: ObjectInstance, lying: bool, rng: np.random.Generator) -> np.ndarray:
    """(3, 3) orientation of a resting object before its random yaw.

    Upright is the canonical frame (+z up). Lying puts canonical z horizontal: a box lies on
    either of its other two face pairs; a revolved object turns by half a chord about its
    axis first, so that it lands on a flat facet of its polygonal side rather than rocking
    on an edge.
    """
    if not lying:
        return np.eye(3)
    if instance.category == "box":
        return rot_y(np.pi / 2) if rng.random() < 0.5 else rot_x(np.pi / 2)
    return rot_x(np.pi / 2) @ rot_z(np.pi / SECTIONS)


def sample_layout(
    instances: list[ObjectInstance],
    rotations: list[np.ndarray],
    rng: np.random.Generator,
    workspace_x: tuple[float, float],
    workspace_y: tuple[float, float],
    *,
    table_z: float = 0.0,
    gap: float = 0.01,
    tries: int = 200,
) -> list[tuple[ObjectInstance, np.ndarray]]:
    """Random yaw and position for each object, footprints at least ``gap`` apart.

    Footprints are the bounding circles of the rotated bboxes, so no two objects can touch
    whatever their yaw. An object that finds no free spot in ``tries`` draws is left out.

    Returns:
        (instance, T_world_obj) pairs, each bbox bottom ``DROP_CLEARANCE`` above the table.
    """
    low = np.array([workspace_x[0], workspace_y[0]])
    high = np.array([workspace_x[1], workspace_y[1]])
    placed: list[tuple[np.ndarray, float]] = []
    layout = []
    for instance, R_rest in zip(instances, rotations):
        R_world_obj = rot_z(rng.uniform(0.0, 2 * np.pi)) @ R_rest
        corners = bbox_corners(instance.size) @ R_world_obj.T
        radius = float(np.linalg.norm(corners[:, :2], axis=1).max())
        for _ in range(tries):
            xy = rng.uniform(low, high)
            if all(np.linalg.norm(xy - q) >= radius + r + gap for q, r in placed):
                placed.append((xy, radius))
                z = table_z + corners[:, 2].max() + DROP_CLEARANCE
                layout.append((instance, make_T(R_world_obj, [xy[0], xy[1], z])))
                break
    return layout


def footprint(instance: ObjectInstance, R_world_obj: np.ndarray) -> np.ndarray:
    """(K, 2) convex hull (counter-clockwise) of the object's mesh seen from above when it
    is turned by ``R_world_obj`` (3, 3), about its canonical origin, metres."""
    import cv2

    xy = (np.asarray(instance.visual.vertices) @ R_world_obj.T)[:, :2]
    hull = cv2.convexHull(xy.astype(np.float32), clockwise=False)[:, 0, :]
    return hull.astype(float)


def polygons_apart(a: np.ndarray, b: np.ndarray, gap: float) -> bool:
    """Whether convex polygons ``a`` and ``b`` ((K, 2) vertices in order) are at least
    ``gap`` apart along some edge normal of either (the separating axis test; with gap > 0
    it is conservative near corners, i.e. it may call polygons that are just ``gap`` apart
    too close, never the reverse)."""
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        normals = np.column_stack([edges[:, 1], -edges[:, 0]])
        lengths = np.linalg.norm(normals, axis=1)
        normals = normals[lengths > 1e-12] / lengths[lengths > 1e-12, None]
        pa, pb = a @ normals.T, b @ normals.T
        if np.any(
            (pb.min(axis=0) - pa.max(axis=0) >= gap) | (pa.min(axis=0) - pb.max(axis=0) >= gap)
        ):
            return True
    return False


def _polygon_area(poly: np.ndarray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def packed_layout(
    instances: list[ObjectInstance],
    rng: np.random.Generator,
    *,
    centre: tuple[float, float] = PILE_CENTRE,
    table_z: float = 0.0,
    gap: float = PACKED_GAP,
    tries: int = 60,
) -> list[tuple[ObjectInstance, np.ndarray]]:
    """Upright objects, random yaw, packed tight about ``centre``.

    Centres are drawn uniformly in a square about ``centre`` whose side starts at the
    square root of the footprints' total area (the tightest square that could hold them)
    and grows by 10% whenever an object finds no spot ``gap`` from the others' footprints
    in ``tries`` draws; so every object is placed, as tight as random placement allows.

    Returns:
        (instance, T_world_obj) pairs, each bbox bottom ``DROP_CLEARANCE`` above the table.
    """
    yaws = [rot_z(rng.uniform(0.0, 2 * np.pi)) for _ in instances]
    prints = [footprint(i, R) for i, R in zip(instances, yaws)]
    half = 0.5 * np.sqrt(sum(_polygon_area(f) for f in prints))
    placed: list[np.ndarray] = []
    layout = []
    for instance, R, local in zip(instances, yaws, prints):
        while True:
            for _ in range(tries):
                xy = np.asarray(centre) + rng.uniform(-half, half, size=2)
                world = local + xy
                if all(polygons_apart(world, q, gap) for q in placed):
                    break
            else:
                half *= 1.1
                continue
            break
        placed.append(world)
        corners = bbox_corners(instance.size) @ R.T
        z = table_z - corners[:, 2].min() + DROP_CLEARANCE
        layout.append((instance, make_T(R, [xy[0], xy[1], z])))
    return layout


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """(3, 3) rotation drawn uniformly on SO(3) (a normalised Gaussian quaternion)."""
    q = rng.standard_normal(4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def pile_box_side(instances: list[ObjectInstance]) -> float:
    """Inner side of the box a pile of ``instances`` is dropped into, metres: twice the
    square root of their upright footprints' total area, clipped to ``PILE_BOX_SIDE``, and
    wide enough for the largest object in any orientation (its bounding sphere) to drop in."""
    area = sum(_polygon_area(footprint(i, np.eye(3))) for i in instances)
    side = float(np.clip(2.0 * np.sqrt(area), *PILE_BOX_SIDE))
    largest = max(float(np.linalg.norm(i.size)) for i in instances)
    return max(side, largest + 0.01)


def pile_layout(
    instances: list[ObjectInstance],
    rng: np.random.Generator,
    *,
    centre: tuple[float, float] = PILE_CENTRE,
    table_z: float = 0.0,
) -> list[tuple[ObjectInstance, np.ndarray]]:
    """Random orientations and drop positions over the pile's box.

    Each object's centre is drawn uniformly over the middle half of the box (side
    ``pile_box_side``), narrowed so that the object, as turned, lies inside the walls; its
    pose is given with its lowest point ``DROP_CLEARANCE`` above the table; the scene
    raises each above what is already in the box before dropping it.
    """
    side = pile_box_side(instances)
    layout = []
    for instance in instances:
        R = random_rotation(rng)
        corners = bbox_corners(instance.size) @ R.T
        room = np.maximum(0.0, 0.5 * side - np.abs(corners[:, :2]).max(axis=0) - 0.002)
        xy = np.asarray(centre) + rng.uniform(-1.0, 1.0, size=2) * np.minimum(side / 4, room)
        z = table_z - corners[:, 2].min() + DROP_CLEARANCE
        layout.append((instance, make_T(R, [xy[0], xy[1], z])))
    return layout
