"""Fit-only out-of-category shapes: outlier exposure for the category head, never reported.

The category head (``perception.category.train``) learns to spread its probability evenly
over the known categories on these shapes. They are deliberately not the families that
``envs.ood_shapes`` defines and ``flowgrasp.eval.eval_category`` reports (torus, blob, toy, cone,
bracket, pyramid): other generators, other category names (``'unknown:fit-<family>'``), so
every reported rejection rate stays one measured on shapes of no family trained on.

``render_outlier_views(path)`` renders single-object views of them (``envs.object_views``)
from development seeds only: train-stream instances, scene seeds below
``envs.heldout.HELDOUT_FIRST_SEED``, and caches the points in one ``.npz`` with the settings
that made it, so that the same file is reused and the head's training stays reproducible.
Sizes follow ``envs.ood_shapes``: largest extent 3-15 cm, none under 1.2 cm.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import trimesh

from envs.categories import (
    UNKNOWN_PREFIX,
    ObjectInstance,
    instance_seed,
)
from envs.heldout import HELDOUT_FIRST_SEED
from envs.object_views import render_object_points
from envs.ood_shapes import shape_instance
from envs.sensor import DEFAULT_SENSOR
from envs.shapes import Shape, hull_mesh, union_mesh

__all__ = [
    "FIT_FAMILIES",
    "FIT_PREFIX",
    "OutlierViews",
    "fit_category",
    "make_fit_instance",
    "read_outlier_views",
    "render_outlier_views",
]

FIT_PREFIX = UNKNOWN_PREFIX + "fit-"
"""Category prefix of a fit-only instance: 'unknown:fit-<family>'."""


def _u(rng: np.random.Generator, low: float, high: float) -> float:
    return float(rng.uniform(low, high))


def _rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random 4x4 rotation."""
    return trimesh.transformations.random_rotation_matrix(rng.random(3))


def _rest_on_table(vertices: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Flatten the bottom 5-20 % of the height (so the shape rests) and put it on z = 0."""
    floor = vertices[:, 2].min() + _u(rng, 0.05, 0.2) * np.ptp(vertices[:, 2])
    out = vertices.copy()
    out[:, 2] = np.maximum(out[:, 2], floor) - floor
    return out


def superquadric(rng: np.random.Generator) -> Shape:
    """A superellipsoid, from rounded cushion to pinched star (exponents 0.6-2.5), with a
    flattened bottom. Star-shaped, hence watertight; collision shape = its convex hull."""
    semi = np.array([_u(rng, 0.015, 0.06), _u(rng, 0.015, 0.05), _u(rng, 0.01, 0.045)])
    e_horizontal, e_vertical = _u(rng, 0.6, 2.5), _u(rng, 0.6, 2.5)
    mesh = trimesh.creation.icosphere(subdivisions=3)
    d = np.asarray(mesh.vertices)
    power = np.array([e_horizontal, e_horizontal, e_vertical])
    vertices = np.sign(d) * np.abs(d) ** power * semi
    vertices = (vertices @ _rotation(rng)[:3, :3].T) if rng.random() < 0.5 else vertices
    vertices = _rest_on_table(vertices, rng)
    visual = trimesh.Trimesh(vertices=vertices, faces=mesh.faces, process=False)
    params = dict(semi_axes=semi.tolist(), exponents=[e_horizontal, e_vertical])
    return Shape(visual=visual, pieces=[vertices], params=params)


def polytope(rng: np.random.Generator) -> Shape:
    """The convex hull of 6-16 random points in a random ellipsoid, resting on a face."""
    semi = np.array([_u(rng, 0.02, 0.07), _u(rng, 0.02, 0.06), _u(rng, 0.015, 0.05)])
    count = int(rng.integers(6, 17))
    direction = rng.normal(size=(count, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    points = direction * rng.uniform(0.6, 1.0, (count, 1)) ** (1 / 3) * semi
    vertices = np.asarray(hull_mesh(points).vertices)
    vertices = vertices - [0.0, 0.0, vertices[:, 2].min()]
    return Shape(visual=hull_mesh(vertices), pieces=[vertices], params=dict(points=count))


def extrusion(rng: np.random.Generator) -> Shape:
    """A random star polygon (5-9 corners) extruded upright: one convex wedge per corner."""
    corners = int(rng.integers(5, 10))
    angle = np.sort(rng.uniform(0, 2 * np.pi, corners))
    # Halfway to even spacing: the corners stay in order and no wedge spans half a turn.
    angle = np.linspace(0, 2 * np.pi, corners, endpoint=False) * 0.5 + angle * 0.5
    radius = rng.uniform(0.3, 1.0, corners) * _u(rng, 0.025, 0.07)
    ring = np.column_stack([radius * np.cos(angle), radius * np.sin(angle)])
    height = _u(rng, 0.015, 0.12)
    wedges = []
    for a, b in zip(ring, np.roll(ring, -1, axis=0)):
        base = np.array([[0.0, 0.0], a, b])
        wedges.append(np.vstack([np.c_[base, np.zeros(3)], np.c_[base, np.full(3, height)]]))
    visual = union_mesh([hull_mesh(w) for w in wedges])
    return Shape(visual=visual, pieces=wedges, params=dict(corners=corners, height=height))


def ellipsoids(rng: np.random.Generator) -> Shape:
    """Two or three randomly turned ellipsoids, overlapping, each a convex piece."""
    parts = []
    for _ in range(int(rng.integers(2, 4))):
        ball = trimesh.creation.icosphere(subdivisions=2)
        ball.apply_scale([_u(rng, 0.01, 0.04), _u(rng, 0.008, 0.03), _u(rng, 0.008, 0.03)])
        ball.apply_transform(_rotation(rng))
        ball.apply_translation(rng.uniform(-0.025, 0.025, 3))
        parts.append(ball)
    lowest = min(p.bounds[0, 2] for p in parts)
    for p in parts:
        p.apply_translation([0.0, 0.0, -lowest])
    return _compound(parts, dict(parts=len(parts)))


def capsule_box(rng: np.random.Generator) -> Shape:
    """A capsule lying on, or standing in, a box: two convex pieces."""
    box = trimesh.creation.box(
        extents=[_u(rng, 0.02, 0.08), _u(rng, 0.02, 0.07), _u(rng, 0.012, 0.05)]
    )
    box.apply_translation([0.0, 0.0, 0.5 * box.extents[2]])
    capsule = trimesh.creation.capsule(
        height=_u(rng, 0.01, 0.08), radius=_u(rng, 0.006, 0.02), count=[16, 8]
    )
    if rng.random() < 0.5:  # lying: its axis horizontal
        capsule.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    capsule.apply_translation([*rng.uniform(-0.5, 0.5, 2) * box.extents[:2], box.extents[2]])
    return _compound([box, capsule], dict(standing=bool(capsule.extents[2] > capsule.extents[0])))


def _compound(parts: list[trimesh.Trimesh], params: dict) -> Shape:
    return Shape(
        visual=union_mesh(parts), pieces=[np.asarray(m.vertices) for m in parts], params=params
    )


_GENERATORS: dict[str, Callable[[np.random.Generator], Shape]] = {
    "superquadric": superquadric,
    "polytope": polytope,
    "extrusion": extrusion,
    "ellipsoids": ellipsoids,
    "capsule_box": capsule_box,
}

FIT_FAMILIES: tuple[str, ...] = tuple(_GENERATORS)
"""Fit-only families, in a fixed order (disjoint from ``envs.ood_shapes.OOD_FAMILIES``)."""


def fit_category(family: str) -> str:
    """The category name of a fit-only family's instances: 'unknown:fit-<family>'."""
    if family not in _GENERATORS:
        raise ValueError(f"unknown fit family {family!r}; families: {', '.join(FIT_FAMILIES)}")
    return FIT_PREFIX + family


def make_fit_instance(family: str, seed: int) -> ObjectInstance:
    """Instance ``seed`` (>= 0) of a fit-only family, canonical frame = bbox centre (pure)."""
    return shape_instance(fit_category(family), family, seed, _GENERATORS[family])


@dataclass(frozen=True)
class OutlierViews:
    """Rendered single-object views of fit-only instances."""

    points_cam: np.ndarray
    """(N, P, 3) float32 metres, camera frame."""
    family: np.ndarray
    """(N,) int64 indices into ``families``."""
    instance_seed: np.ndarray
    """(N,) int64 instance seeds (train stream)."""
    families: tuple[str, ...]
    settings: dict
    """What made them: families, per_family, first_index, scene_seed."""


def read_outlier_views(path: str | Path) -> OutlierViews:
    """The views cached at ``path`` (``render_outlier_views``); ValueError if unreadable."""
    try:
        with np.load(path, allow_pickle=False) as data:
            settings = json.loads(str(data["settings"]))
            return OutlierViews(
                points_cam=data["points_cam"].astype(np.float32),
                family=data["family"].astype(np.int64),
                instance_seed=data["instance_seed"].astype(np.int64),
                families=tuple(settings["families"]),
                settings=settings,
            )
    except (KeyError, ValueError, OSError) as err:
        raise ValueError(f"{path}: not an outlier-view file ({type(err).__name__}: {err})") from err


@dataclass(frozen=True)
class _Settings:
    families: tuple[str, ...]
    per_family: int
    first_index: int
    scene_seed: int
    sensor: str


def render_outlier_views(
    path: str | Path,
    *,
    families: tuple[str, ...] = FIT_FAMILIES,
    per_family: int = 300,
    first_index: int = 0,
    scene_seed: int = 500_000,
    cache_dir: str | Path | None = None,
) -> OutlierViews:
    """Views of train-stream instances ``first_index .. first_index + per_family - 1`` of
    each family, rendered with scene seeds ``scene_seed + k`` (family k), cached at ``path``.

    A file at ``path`` made with the same settings is read instead of rendering again; one
    made otherwise is replaced. Views that miss their object are left out.
    """
    # The depth model is part of the settings: a file of views taken with another one is
    # rendered again.
    settings = _Settings(tuple(families), per_family, first_index, scene_seed, DEFAULT_SENSOR)
    last_scene_seed = scene_seed + len(families)
    if first_index < 0 or per_family < 1 or last_scene_seed >= HELDOUT_FIRST_SEED:
        raise ValueError(f"development instances and scene seeds only, got {settings}")
    path = Path(path)
    wanted = json.loads(json.dumps(asdict(settings)))
    if path.is_file():
        cached = read_outlier_views(path)
        if cached.settings == wanted:
            return cached
    points, family, seeds = [], [], []
    for k, name in enumerate(families):
        seed_list = [instance_seed("train", first_index + i) for i in range(per_family)]
        instances = [make_fit_instance(name, s) for s in seed_list]
        clouds = render_object_points(
            instances, seed=scene_seed + k, sensor=settings.sensor, cache_dir=cache_dir
        )
        for s, cloud in zip(seed_list, clouds):
            if cloud is not None:
                points.append(cloud.astype(np.float32))
                family.append(k)
                seeds.append(s)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(
        tmp,
        points_cam=np.stack(points),
        family=np.array(family, np.int64),
        instance_seed=np.array(seeds, np.int64),
        settings=np.array(json.dumps(wanted)),
    )
    tmp.replace(path)
    return read_outlier_views(path)
