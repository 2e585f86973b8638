"""What a scene holds and where objects start: drawn instances, rest orientations, layouts."""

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
from envs.transforms import make_T, rot_x, rot_y, rot_z

DROP_CLEARANCE = 0.002
"""Objects start this far above the table (metres) and settle onto it."""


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
    max_objects: int = 6
    """A clutter scene holds 2..max_objects objects (fewer if they do not fit)."""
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
        if not 1 <= self.max_objects <= 6:
            raise ValueError(f"max_objects must be 1-6, got {self.max_objects}")


@functools.lru_cache(maxsize=2048)
def _cached_instance(category: str, seed: int) -> ObjectInstance:
    # Generation costs milliseconds; a datagen worker meets each pool instance many times.
    return make_instance(category, seed)


def draw_layout(
    config: SceneConfig,
    rng: np.random.Generator,
    *,
    kind: Literal["single", "clutter"] | None = None,
    instances: list[ObjectInstance] | None = None,
    table_z: float = 0.0,
) -> list[tuple[ObjectInstance, np.ndarray]]:
    """Draw a scene's objects (unless ``instances`` are given) and their start poses.

    Args:
        config: what to draw from.
        rng: the scene's random stream.
        kind: 'single' or 'clutter'; None draws it with ``config.clutter_fraction``.
        instances: objects to place instead of drawn ones.
        table_z: height of the table top, metres.
    Returns:
        (instance, T_world_obj) pairs; see ``sample_layout``.
    """
    if instances is None:
        if kind is None:
            kind = "clutter" if rng.random() < config.clutter_fraction else "single"
        if kind not in ("single", "clutter"):
            raise ValueError(f"unknown scene kind {kind!r}; expected 'single' or 'clutter'")
        low = min(2, config.max_objects)
        count = 1 if kind == "single" else int(rng.integers(low, config.max_objects + 1))
        instances = []
        for _ in range(count):
            if config.category_weights is None:
                category = config.categories[int(rng.integers(len(config.categories)))]
            else:
                p = np.asarray(config.category_weights, dtype=float)
                category = config.categories[int(rng.choice(len(p), p=p / p.sum()))]
            index = config.instance_offset + int(rng.integers(config.num_instances))
            instances.append(_cached_instance(category, instance_seed(config.split, index)))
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
