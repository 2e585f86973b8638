"""Procedural objects of no known category: test shapes for the category head's "unknown".

Each family's generator takes an explicit ``np.random.Generator`` and builds its shape in a
construction frame (z up, resting on z = 0) as ``envs.generators`` does, with an exact or
convex-hull collision decomposition. ``make_ood_instance(family, seed)`` turns it into an
``ObjectInstance`` whose category is ``'unknown:<family>'`` (``envs.categories.UNKNOWN_PREFIX``),
so a ``TabletopScene`` places, renders and simulates it like any object, while nothing that
iterates over ``CATEGORY_NAMES`` ever meets it. Sizes: the largest extent is in
``MAX_EXTENT_RANGE`` (3-15 cm) and no extent is under ``MIN_EXTENT`` (1.2 cm).

Seeds follow the known categories' streams (``envs.categories.instance_seed``): train-stream
(even) seeds for development, test-stream (odd) seeds for reported figures. No mesh comes
from an object set or a robotics package: everything is built from primitives here.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import trimesh

from envs.categories import (
    UNKNOWN_PREFIX,
    ObjectInstance,
    instance_from_shape,
    instance_streams,
    random_rgba,
)
from envs.shapes import Shape, hull_mesh, revolve, revolved_pieces, union_mesh

__all__ = ["MAX_EXTENT_RANGE", "MIN_EXTENT", "OOD_FAMILIES", "make_ood_instance", "ood_category"]

MAX_EXTENT_RANGE = (0.03, 0.15)
"""Range of an instance's largest bbox extent, metres (tabletop objects)."""
MIN_EXTENT = 0.012
"""Smallest bbox extent of any instance, metres."""
_MASS = (0.05, 0.4)
_FRICTION = (0.5, 0.8)


def _u(rng: np.random.Generator, low: float, high: float) -> float:
    return float(rng.uniform(low, high))


def _box(extents, centre) -> trimesh.Trimesh:
    mesh = trimesh.creation.box(extents=np.asarray(extents, dtype=float))
    mesh.apply_translation(centre)
    return mesh


def _compound(parts: list[trimesh.Trimesh], params: dict) -> Shape:
    """Convex primitives as one shape: each part is a collision piece as it is."""
    return Shape(
        visual=union_mesh(parts), pieces=[np.asarray(m.vertices) for m in parts], params=params
    )


def torus(rng: np.random.Generator) -> Shape:
    """A ring lying flat: a 16-gon tube section revolved about z (exact convex sectors)."""
    major = _u(rng, 0.025, 0.055)
    tube = _u(rng, 0.008, min(0.02, 0.5 * major))
    angle = np.linspace(0.0, 2.0 * np.pi, 17)[:-1]
    section = np.column_stack([major + tube * np.cos(angle), tube + tube * np.sin(angle)])
    params = dict(major_radius=major, tube_radius=tube)
    return Shape(visual=revolve(section), pieces=revolved_pieces(section), params=params)


def blob(rng: np.random.Generator) -> Shape:
    """A lumpy stone: an ellipsoid displaced radially by a few random waves, flat-bottomed
    so that it rests instead of rolling. Star-shaped, hence watertight; the collision shape
    is its convex hull."""
    semi = np.array([_u(rng, 0.02, 0.06), _u(rng, 0.02, 0.05), _u(rng, 0.015, 0.04)])
    mesh = trimesh.creation.icosphere(subdivisions=3)
    direction = np.asarray(mesh.vertices)
    waves = int(rng.integers(3, 6))
    frequency = rng.normal(size=(waves, 3))
    frequency *= rng.uniform(1.5, 4.0, (waves, 1)) / np.linalg.norm(frequency, axis=1)[:, None]
    phase = rng.uniform(0.0, 2.0 * np.pi, waves)
    amplitude = _u(rng, 0.08, 0.2) / np.sqrt(waves)
    bump = 1.0 + amplitude * np.sin(direction @ frequency.T + phase).sum(axis=1)
    vertices = direction * bump[:, None] * semi
    floor = vertices[:, 2].min() + _u(rng, 0.1, 0.25) * np.ptp(vertices[:, 2])
    vertices[:, 2] = np.maximum(vertices[:, 2], floor)
    vertices[:, 2] -= floor
    visual = trimesh.Trimesh(vertices=vertices, faces=mesh.faces, process=False)
    params = dict(semi_axes=semi.tolist(), waves=waves, amplitude=amplitude)
    return Shape(visual=visual, pieces=[vertices], params=params)


def _car(rng: np.random.Generator) -> Shape:
    length, width = _u(rng, 0.06, 0.12), _u(rng, 0.035, 0.06)
    body_height, wheel = _u(rng, 0.015, 0.03), _u(rng, 0.008, 0.014)
    cabin = [length * _u(rng, 0.35, 0.6), width * _u(rng, 0.7, 0.95), body_height * _u(rng, 0.6, 1)]
    lift = 0.8 * wheel  # the body's underside, above the table
    parts = [_box([length, width, body_height], [0.0, 0.0, lift + 0.5 * body_height])]
    offset = _u(rng, -0.15, 0.15) * length
    parts.append(_box(cabin, [offset, 0.0, lift + body_height + 0.5 * cabin[2]]))
    tyre = _u(rng, 0.006, 0.01)
    for x in (-1.0, 1.0):
        for y in (-1.0, 1.0):
            w = trimesh.creation.cylinder(radius=wheel, height=tyre, sections=16)
            w.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
            w.apply_translation([x * (0.5 * length - 1.2 * wheel), y * 0.5 * width, wheel])
            parts.append(w)
    params = dict(kind="car", length=length, width=width, body_height=body_height, wheel=wheel)
    return _compound(parts, params)


def _figure(rng: np.random.Generator) -> Shape:
    height = _u(rng, 0.07, 0.14)
    base_radius, base = _u(rng, 0.02, 0.03), 0.006
    leg, torso, head = 0.35 * height, 0.35 * height, 0.12 * height
    shoulders = _u(rng, 0.025, 0.04)
    stand = trimesh.creation.cylinder(radius=base_radius, height=base, sections=20)
    stand.apply_translation([0.0, 0.0, 0.5 * base])
    parts = [stand]
    for y in (-0.25, 0.25):  # legs
        parts.append(_box([0.012, 0.011, leg], [0.0, y * shoulders, base + 0.5 * leg]))
    parts.append(_box([0.016, shoulders, torso], [0.0, 0.0, base + leg + 0.5 * torso]))
    for y in (-1.0, 1.0):  # arms hang beside the torso
        arm_centre = [0.0, y * (0.5 * shoulders + 0.004), base + leg + 0.55 * torso]
        parts.append(_box([0.01, 0.008, 0.9 * torso], arm_centre))
    ball = trimesh.creation.icosphere(subdivisions=2, radius=head)
    ball.apply_translation([0.0, 0.0, base + leg + torso + 0.9 * head])
    parts.append(ball)
    return _compound(parts, dict(kind="figure", height=height, shoulders=shoulders))


def toy(rng: np.random.Generator) -> Shape:
    """A toy: a little car (body, cabin, four wheels) or a figure on a round stand."""
    return _car(rng) if rng.random() < 0.5 else _figure(rng)


def cone(rng: np.random.Generator) -> Shape:
    """A cone or a steep frustum (top radius up to a third of the base's): one convex piece."""
    radius, height = _u(rng, 0.02, 0.05), _u(rng, 0.04, 0.13)
    top = radius * _u(rng, 0.0, 0.33)
    profile = np.array([[0.0, 0.0], [radius, 0.0], [top, height], [0.0, height]])
    if top < 0.002:
        profile = profile[[0, 1, 3]]
    params = dict(radius=radius, height=height, top_radius=top)
    return Shape(visual=revolve(profile), pieces=revolved_pieces(profile), params=params)


def bracket(rng: np.random.Generator) -> Shape:
    """An L-bracket: a plate on the table and an upright plate at one of its ends."""
    length, rise = _u(rng, 0.04, 0.12), _u(rng, 0.03, 0.1)
    width, thick = _u(rng, 0.02, 0.06), _u(rng, 0.006, 0.015)
    parts = [
        _box([length, width, thick], [0.0, 0.0, 0.5 * thick]),
        _box([thick, width, rise - thick], [0.5 * (length - thick), 0.0, 0.5 * (rise + thick)]),
    ]
    return _compound(parts, dict(length=length, rise=rise, width=width, thickness=thick))


def pyramid(rng: np.random.Generator) -> Shape:
    """A pyramid on a rectangular base with its apex a little off centre: one convex piece."""
    a, b, height = _u(rng, 0.04, 0.12), _u(rng, 0.04, 0.12), _u(rng, 0.03, 0.1)
    apex = [_u(rng, -0.15, 0.15) * a, _u(rng, -0.15, 0.15) * b, height]
    vertices = np.array(
        [[-a / 2, -b / 2, 0], [a / 2, -b / 2, 0], [a / 2, b / 2, 0], [-a / 2, b / 2, 0], apex]
    )
    params = dict(base_x=a, base_y=b, height=height)
    return Shape(visual=hull_mesh(vertices), pieces=[vertices], params=params)


_GENERATORS: dict[str, Callable[[np.random.Generator], Shape]] = {
    "torus": torus,
    "blob": blob,
    "toy": toy,
    "cone": cone,
    "bracket": bracket,
    "pyramid": pyramid,
}

OOD_FAMILIES: tuple[str, ...] = tuple(_GENERATORS)
"""Families of out-of-category shapes, in a fixed order."""


def ood_category(family: str) -> str:
    """The category name of ``family``'s instances: 'unknown:<family>'."""
    if family not in _GENERATORS:
        raise ValueError(f"unknown OOD family {family!r}; families: {', '.join(OOD_FAMILIES)}")
    return UNKNOWN_PREFIX + family


def make_ood_instance(family: str, seed: int) -> ObjectInstance:
    """Instance ``seed`` (>= 0) of ``family``, canonical frame = bbox centre, z up (pure).

    Same seed, same object; ``envs.categories.instance_seed(split, index)`` picks seeds of
    the development ('train') or test stream.
    """
    return shape_instance(ood_category(family), family, seed, _GENERATORS[family])


def shape_instance(
    category: str, family: str, seed: int, generate: Callable[[np.random.Generator], Shape]
) -> ObjectInstance:
    """Instance ``seed`` of a shape family of no known category (pure): its shape from
    ``generate``, mass, friction and colour drawn like a known category's."""
    if seed < 0:
        raise ValueError(f"instance seed must be >= 0, got {seed}")
    shape_rng, material = instance_streams(category, seed)
    shape = generate(shape_rng)
    return instance_from_shape(
        category,
        seed,
        shape,
        mass=float(material.uniform(*_MASS)),
        friction=float(material.uniform(*_FRICTION)),
        rgba=random_rgba(material),
        params=dict(shape.params, family=family),
    )
