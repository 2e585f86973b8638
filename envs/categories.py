"""Object categories: symmetry, rest poses, graspable sizes, and per-instance generation.

An instance of a procedural category is fully determined by ``(category, seed)``. Seeds of
the two splits come from disjoint streams (train: even, test: odd; see ``instance_seed``), so
test objects are shapes no training scene ever contained. Every instance is expressed in
its category's canonical frame (DESIGN.md): origin at the centre of the axis-aligned bbox,
+z up and along the symmetry axis, a mug's handle along +x; ``size`` is the bbox extents.

Objects of no known category (``envs.ood_shapes``) are ``ObjectInstance``s too: their
category is ``UNKNOWN_PREFIX + family`` (e.g. 'unknown:torus'), which is never in
``CATEGORIES`` or ``CATEGORY_NAMES``; they have no symmetry (``Symmetry.none()``) and never lie.
"""

from __future__ import annotations

import colorsys
import functools
import hashlib
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import trimesh

from envs import generators
from envs.shapes import Shape, box_shape
from perception.symmetry import Symmetry

Split = Literal["train", "test"]
_SPLIT_OFFSET = {"train": 0, "test": 1}


@dataclass(frozen=True)
class CategorySpec:
    """What every instance of a category shares."""

    name: str
    """Category name, as in ``CATEGORY_NAMES``."""
    symmetry: Symmetry
    """Symmetry of the canonical frame."""
    can_lie: bool
    """Whether scenes may lay it on its side (canonical z horizontal)."""
    generate: Callable[[np.random.Generator], Shape]
    """Procedural generator in the construction frame."""
    size_min: tuple[float, float, float]
    """Lower bounds of the canonical bbox extents (x, y, z) over instances, metres."""
    size_max: tuple[float, float, float]
    """Upper bounds of the canonical bbox extents (x, y, z) over instances, metres."""
    grasp_width: tuple[float, float]
    """Range of the width the gripper closes across (a rim wall, a handle is ~1 cm, a body
    diameter, a bottle's neck, a box's narrowest side), metres; under the 8 cm opening."""
    mass: tuple[float, float]
    """Range of the mass, kg."""
    friction: tuple[float, float]
    """Range of the lateral friction coefficient (PyBullet multiplies it with the finger's)."""
    grasp_note: str = ""
    """How the Panda can hold it."""
    object_symmetries: tuple[Symmetry, ...] = ()
    """The other groups its instances may have (``ObjectInstance.symmetry``): a box whose
    two short or two long sides tie, a cube, a gable-top carton."""


GRIPPABLE_WIDTH = 0.075
"""Widest part the generators mean the 8 cm gripper to close across, metres."""

# Bounds of each family's canonical bbox extents (x, y, z), metres: the generators' ranges
# (measured over 3,000 instances per category, rounded out to 1 mm; the tests check them).
MUG_SIZE = ((0.072, 0.055, 0.06), (0.165, 0.13, 0.13))
BOWL_SIZE = ((0.1, 0.1, 0.02), (0.24, 0.24, 0.12))
BOTTLE_SIZE = ((0.04, 0.04, 0.058), (0.09, 0.09, 0.32))
CAN_SIZE = ((0.044, 0.044, 0.045), (0.074, 0.074, 0.17))
BOX_SIZE = ((0.035, 0.03, 0.015), (0.265, 0.17, 0.075))
CUP_SIZE = ((0.056, 0.056, 0.06), (0.106, 0.106, 0.15))

CATEGORIES: dict[str, CategorySpec] = {
    spec.name: spec
    for spec in (
        CategorySpec(
            name="mug",
            symmetry=Symmetry.none(),
            can_lie=False,
            generate=generators.mug,
            size_min=MUG_SIZE[0],
            size_max=MUG_SIZE[1],
            grasp_width=(0.0025, 0.01),
            mass=(0.15, 0.5),
            friction=(0.5, 0.8),
            grasp_note="rim pinch (one finger inside the 2.5-10 mm wall) or across the handle",
        ),
        CategorySpec(
            name="bowl",
            symmetry=Symmetry.continuous((0.0, 0.0, 1.0), flip=False),
            can_lie=False,
            generate=generators.bowl,
            size_min=BOWL_SIZE[0],
            size_max=BOWL_SIZE[1],
            grasp_width=(0.0025, 0.008),
            mass=(0.1, 0.6),
            friction=(0.5, 0.8),
            grasp_note="rim pinch, one finger inside the 2.5-8 mm wall",
        ),
        CategorySpec(
            name="bottle",
            symmetry=Symmetry.continuous((0.0, 0.0, 1.0), flip=False),
            can_lie=True,
            generate=generators.bottle,
            size_min=BOTTLE_SIZE[0],
            size_max=BOTTLE_SIZE[1],
            grasp_width=(0.018, GRIPPABLE_WIDTH),
            mass=(0.1, 0.6),
            friction=(0.4, 0.7),
            grasp_note="across the body where it is under 7.5 cm, else across the neck or cap",
        ),
        CategorySpec(
            name="can",
            symmetry=Symmetry.continuous((0.0, 0.0, 1.0), flip=True),
            can_lie=True,
            generate=generators.can,
            size_min=CAN_SIZE[0],
            size_max=CAN_SIZE[1],
            grasp_width=(0.044, GRIPPABLE_WIDTH),
            mass=(0.05, 0.5),
            friction=(0.4, 0.7),
            grasp_note="across the body (4.4-7.4 cm)",
        ),
        CategorySpec(
            name="box",
            symmetry=Symmetry.box(),
            can_lie=True,
            generate=generators.box,
            size_min=BOX_SIZE[0],
            size_max=BOX_SIZE[1],
            grasp_width=(0.015, GRIPPABLE_WIDTH),
            mass=(0.05, 0.6),
            friction=(0.4, 0.8),
            grasp_note="across a side under 7.5 cm from the top; a flat box wider than that "
            "lying on its face cannot be taken as it lies",
            object_symmetries=(
                Symmetry.dihedral("x", 4),
                Symmetry.dihedral("z", 4),
                Symmetry.octahedral(),
                Symmetry.cyclic("x", 2),
            ),
        ),
        CategorySpec(
            name="cup",
            symmetry=Symmetry.continuous((0.0, 0.0, 1.0), flip=False),
            can_lie=False,
            generate=generators.cup,
            size_min=CUP_SIZE[0],
            size_max=CUP_SIZE[1],
            grasp_width=(0.0015, GRIPPABLE_WIDTH),
            mass=(0.02, 0.4),
            friction=(0.5, 0.8),
            grasp_note="rim pinch (one finger inside the 1.5-8 mm wall), or across the body "
            "where it is under 7.5 cm",
        ),
    )
}

CATEGORY_NAMES: tuple[str, ...] = ("mug", "bowl", "bottle", "can", "box", "cup")
"""Fixed category order for one-hot encodings and shard category indices."""

UNKNOWN_PREFIX = "unknown:"
"""Category prefix of an out-of-category object: 'unknown:<family>' (``envs.ood_shapes``)."""


def is_known_category(name: str) -> bool:
    """Whether ``name`` is one of ``CATEGORY_NAMES`` (not an out-of-category object)."""
    return name in CATEGORIES


def get_category(name: str) -> CategorySpec:
    """The spec of category ``name``; a ``ValueError`` naming the known ones otherwise."""
    if name not in CATEGORIES:
        raise ValueError(
            f"unknown category {name!r}; known categories: {', '.join(CATEGORY_NAMES)}"
        )
    return CATEGORIES[name]


def instance_seed(split: Split, index: int) -> int:
    """The seed of instance ``index`` (>= 0) of ``split``: train seeds are even, test odd."""
    if split not in _SPLIT_OFFSET:
        raise ValueError(f"unknown split {split!r}; expected 'train' or 'test'")
    if index < 0:
        raise ValueError(f"instance index must be >= 0, got {index}")
    return 2 * int(index) + _SPLIT_OFFSET[split]


def split_of_seed(seed: int) -> Split:
    """The split whose stream holds instance seed ``seed``."""
    return "train" if seed % 2 == 0 else "test"


@dataclass(frozen=True, eq=False)
class ObjectInstance:
    """One object, procedural or loaded from a file, in its category's canonical frame."""

    category: str
    """Category name."""
    seed: int
    """Instance seed (same seed, same shape); -1 for an object loaded from a mesh file."""
    visual: trimesh.Trimesh
    """Render mesh, canonical frame, metres."""
    collision_pieces: tuple[np.ndarray, ...]
    """(V, 3) vertex sets of the convex collision pieces, canonical frame, metres."""
    mass: float
    """kg."""
    friction: float
    """Lateral friction coefficient."""
    rgba: tuple[float, float, float, float]
    """Render colour."""
    key: str
    """Name of the instance's directory in the object cache (category, split, seed and a
    fingerprint of the geometry)."""
    params: dict = field(default_factory=dict)
    """Generator parameters (metres), or the source file, scale and alignment of a mesh."""
    symmetry_override: Symmetry | None = None
    """This object's own symmetry where it differs from its category's (a carton with a
    square cross-section is a box with the dihedral group of 8, a gable-top carton one with
    the turn about x alone); training pairs with it and the metrics score with it."""

    @property
    def size(self) -> np.ndarray:
        """(3,) bbox extents (x, y, z) of the canonical frame, metres."""
        return np.asarray(self.visual.bounds[1] - self.visual.bounds[0], dtype=float)

    @property
    def symmetry(self) -> Symmetry:
        """The object's own symmetry if it declares one, else its category's; none for an
        object of no known category (nothing estimates its pose, so no equivalence between
        its poses is declared)."""
        if self.symmetry_override is not None:
            return self.symmetry_override
        spec = CATEGORIES.get(self.category)
        return Symmetry.none() if spec is None else spec.symmetry

    @functools.cached_property
    def mass_properties(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centre of mass and principal inertia at uniform density (computed once).

        From the visual mesh when it is watertight (every procedural one is), else from the
        collision pieces.

        Returns:
            com: (3,) metres, canonical frame.
            R_obj_inertia: (3, 3) principal axes (columns), a proper rotation.
            inertia: (3,) principal moments, kg m^2.
        """
        if self.visual.is_watertight and self.visual.volume > 0:
            solids = [self.visual]
        else:
            solids = [trimesh.convex.convex_hull(v) for v in self.collision_pieces]
        volumes = np.array([m.volume for m in solids])
        density = self.mass / volumes.sum()
        com = sum(v * m.center_mass for v, m in zip(volumes, solids)) / volumes.sum()
        inertia = np.zeros((3, 3))
        for v, m in zip(volumes, solids):
            d = m.center_mass - com
            # Parallel-axis theorem moves each piece's inertia to the common centre of mass.
            inertia += density * (m.moment_inertia + v * (d @ d * np.eye(3) - np.outer(d, d)))
        moments, axes = np.linalg.eigh(inertia)
        if np.linalg.det(axes) < 0:
            axes[:, 0] *= -1
        return com, axes, moments


def random_rgba(rng: np.random.Generator) -> tuple[float, float, float, float]:
    r, g, b = colorsys.hsv_to_rgb(rng.uniform(), rng.uniform(0.3, 0.9), rng.uniform(0.35, 0.95))
    return (float(r), float(g), float(b), 1.0)


def make_instance(category: str, seed: int) -> ObjectInstance:
    """The procedural instance ``seed`` of ``category`` (pure: no disk access).

    Args:
        category: a name in ``CATEGORIES``.
        seed: instance seed, >= 0; ``instance_seed(split, index)`` picks one of a split.
    """
    spec = get_category(category)
    if seed < 0:
        raise ValueError(f"instance seed must be >= 0, got {seed}")
    shape_rng, material = instance_streams(category, seed)
    shape = spec.generate(shape_rng)
    params = dict(shape.params)
    params["grasp_width"] = _grasp_width(category, params)
    return instance_from_shape(
        category,
        seed,
        shape,
        mass=float(material.uniform(*spec.mass)),
        friction=float(material.uniform(*spec.friction)),
        rgba=random_rgba(material),
        params=params,
        symmetry=shape.symmetry,
    )


def instance_streams(category: str, seed: int) -> tuple[np.random.Generator, np.random.Generator]:
    """The (shape, material) random streams of instance ``seed`` of ``category``."""
    # crc32, not hash(): Python salts string hashes per process.
    shape_seq, material_seq = np.random.SeedSequence([zlib.crc32(category.encode()), seed]).spawn(2)
    return np.random.default_rng(shape_seq), np.random.default_rng(material_seq)


def instance_from_shape(
    category: str,
    seed: int,
    shape: Shape,
    *,
    mass: float,
    friction: float,
    rgba: tuple[float, float, float, float],
    params: dict,
    symmetry: Symmetry | None = None,
) -> ObjectInstance:
    """The instance of a generated ``shape`` (construction frame), moved to its canonical
    frame (bbox centre at the origin) and keyed for the object cache."""
    centre = 0.5 * (shape.visual.bounds[0] + shape.visual.bounds[1])
    visual = shape.visual.copy()
    visual.apply_translation(-centre)
    pieces = tuple(np.asarray(v, dtype=float) - centre for v in shape.pieces)
    # The geometry's fingerprint in the cache key: if a generator changes, its instances get
    # new cache entries instead of stale files that no longer match the in-memory mesh.
    digest = hashlib.sha1(np.asarray(visual.vertices).round(9).tobytes())
    for piece in pieces:
        digest.update(piece.round(9).tobytes())
    # ':' of 'unknown:<family>' stays out of directory names.
    name = category.replace(":", "-")
    return ObjectInstance(
        category=category,
        seed=int(seed),
        visual=visual,
        collision_pieces=pieces,
        mass=mass,
        friction=friction,
        rgba=rgba,
        key=f"{name}_{split_of_seed(seed)}_{seed:08d}_{digest.hexdigest()[:10]}",
        params=params,
        symmetry_override=symmetry,
    )


def box_instance(
    extents,
    *,
    mass: float = 0.2,
    friction: float = 0.6,
    rgba: tuple[float, float, float, float] = (0.8, 0.5, 0.2, 1.0),
) -> ObjectInstance:
    """A plain box of ``extents`` (3,) metres (x >= y >= z: the box category's canonical
    axes) as an object of no generator (seed -1), e.g. a cereal box in a test scene."""
    extents = np.asarray(extents, dtype=float)
    if extents.shape != (3,) or not np.all(extents > 0) or not np.all(np.diff(extents) <= 0):
        raise ValueError(f"a box's extents are (x, y, z), x >= y >= z > 0; got {extents}")
    shape = box_shape(extents)
    params = {"extents": extents.tolist()}
    return instance_from_shape(
        "box", -1, shape, mass=mass, friction=friction, rgba=rgba, params=params
    )


def _grasp_width(category: str, params: dict) -> float:
    """The narrowest width the gripper closes across for a generated instance, metres."""
    if category in ("mug", "bowl", "cup"):
        return params["wall"]
    if category == "bottle":
        body = 2 * params["radius"]
        return body if body <= GRIPPABLE_WIDTH else 2 * params["cap_radius"]
    if category == "can":
        return 2 * params["radius"]
    return min(params["extent_x"], params["extent_y"], params["extent_z"])
