"""How faithfully each convex decomposition keeps a mesh's concavities: a table.

``flowgrasp bench-collision [--shapes bottle mug] [--methods coacd]``
(``flowgrasp.bench_collision``) builds four solids with a known concavity (a bottle with
a narrow neck under a wider cap, a mug's handle hole, a bowl's inside, an L-bracket's inner
corner), decomposes each with every method and setting of ``CONFIGS``, and prints, per run:
the time, the number of pieces, the volume of the pieces' union that lies outside the solid
(``excess``) and of the solid that no piece covers (``missed``), both relative to the
solid's volume and estimated from uniform samples, and the share of probe points in the
concavity (outside the solid, inside its convex hull) that no piece covers (``open``; 100%
= the concavity is kept). The figures go to a JSON file with the markdown table beside it.

Measured with ``flowgrasp bench-collision`` (CoACD 1.0.14, PyBullet 3.2.7's V-HACD,
wall-clock seconds on 2 CPU cores shared with other jobs, so the times are rough):

| shape | method | settings | time s | pieces | excess % | missed % | open % |
|---|---|---|---:|---:|---:|---:|---:|
| bottle | vhacd | resolution 100000 | 0.31 | 2 | 16.1 | 0.0 | 27 |
| bottle | vhacd | resolution 200000 | 0.77 | 3 | 10.6 | 0.0 | 100 |
| bottle | vhacd | resolution 1000000 | 1.85 | 3 | 6.6 | 0.0 | 100 |
| bottle | vhacd | resolution 1000000, concavity 0.0002, depth 32 | 1.87 | 3 | 6.4 | 0.0 | 100 |
| bottle | coacd | threshold 0.1 | 0.64 | 2 | 1.6 | 0.0 | 40 |
| bottle | coacd | threshold 0.05 | 1.73 | 3 | 0.3 | 0.0 | 100 |
| bottle | coacd | threshold 0.03 | 1.56 | 3 | 0.3 | 0.0 | 100 |
| mug | vhacd | resolution 100000 | 1.52 | 12 | 99.8 | 0.0 | 0 |
| mug | vhacd | resolution 200000 | 3.91 | 14 | 59.4 | 0.0 | 67 |
| mug | vhacd | resolution 1000000 | 18.65 | 17 | 33.9 | 0.0 | 89 |
| mug | vhacd | resolution 1000000, concavity 0.0002, depth 32 | 16.17 | 17 | 33.6 | 0.0 | 89 |
| mug | coacd | threshold 0.1 | 15.87 | 17 | 33.7 | 0.0 | 100 |
| mug | coacd | threshold 0.05 | 51.22 | 47 | 15.1 | 0.0 | 100 |
| mug | coacd | threshold 0.03 | 97.19 | 112 | 4.4 | 0.0 | 100 |
| bowl | vhacd | resolution 100000 | 8.39 | 30 | 65.2 | 0.0 | 100 |
| bowl | vhacd | resolution 200000 | 7.17 | 30 | 67.1 | 0.1 | 100 |
| bowl | vhacd | resolution 1000000 | 29.05 | 42 | 41.0 | 0.2 | 100 |
| bowl | vhacd | resolution 1000000, concavity 0.0002, depth 32 | 45.04 | 42 | 41.1 | 0.2 | 100 |
| bowl | coacd | threshold 0.1 | 11.19 | 21 | 42.5 | 0.0 | 100 |
| bowl | coacd | threshold 0.05 | 17.74 | 35 | 20.0 | 0.0 | 100 |
| bowl | coacd | threshold 0.03 | 16.81 | 52 | 9.2 | 0.0 | 100 |
| l_bracket | vhacd | resolution 100000 | 0.92 | 2 | 12.4 | 0.0 | 100 |
| l_bracket | vhacd | resolution 200000 | 1.48 | 2 | 8.3 | 0.0 | 100 |
| l_bracket | vhacd | resolution 1000000 | 7.26 | 2 | 7.4 | 0.0 | 100 |
| l_bracket | vhacd | resolution 1000000, concavity 0.0002, depth 32 | 7.29 | 2 | 7.5 | 0.0 | 100 |
| l_bracket | coacd | threshold 0.1 | 0.77 | 2 | 0.1 | 0.0 | 100 |
| l_bracket | coacd | threshold 0.05 | 0.74 | 2 | 0.1 | 0.0 | 100 |
| l_bracket | coacd | threshold 0.03 | 0.37 | 2 | 0.1 | 0.0 | 100 |

CoACD at 0.05 is ``load_mesh_object``'s default: on every shape it leaves a fraction of
V-HACD's excess volume (bottle 0.3% against 6.6% at a million voxels, mug 15% against 34%
with the handle hole fully open, bowl 20% against 41%, bracket 0.1% against 7.4%), in 0.1x
(bracket) to 2.7x (mug) of that V-HACD's time. V-HACD's concavity and depth settings change
nothing here, only its voxel budget does, and at 100k voxels (PyBullet's default) it fills
the bottle's neck. CoACD at 0.1 fills it too (40% open); 0.03 doubles the mug's time for 4%
excess. The mug here is a revolved cup with its handle's pieces welded in (overlapping
closed parts, as the generated mugs are); a single-surface mug (their boolean union) took
13 s with CoACD at 0.05, for 12% excess.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial import ConvexHull

from envs.convex_decomposition import coacd_pieces, vhacd_pieces
from envs.shapes import hull_mesh, revolve, swept_pieces

SAMPLES = 200_000
"""Uniform samples per shape for the excess and missed volumes (about 0.3% noise)."""


@dataclass(frozen=True)
class BenchShape:
    """A solid with a concavity: closed parts whose union it is, and probes in the hollow."""

    name: str
    parts: tuple[trimesh.Trimesh, ...]
    """Closed meshes (metres) whose union is the solid; the file mesh is their concatenation."""
    probes: np.ndarray
    """(P, 3) points outside the solid but inside its convex hull, metres."""

    @property
    def mesh(self) -> trimesh.Trimesh:
        return trimesh.util.concatenate(list(self.parts))

    def contains(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: inside the solid."""
        inside = np.zeros(len(points), dtype=bool)
        for part in self.parts:
            inside |= part.contains(points)
        return inside


@dataclass(frozen=True)
class Config:
    """One decomposition run: a method and its settings."""

    method: str
    settings: dict

    @property
    def label(self) -> str:
        return ", ".join(f"{k} {v}" for k, v in self.settings.items())

    def run(self, mesh: trimesh.Trimesh) -> list[np.ndarray]:
        if self.method == "coacd":
            return coacd_pieces(mesh, **self.settings)
        return vhacd_pieces(mesh, **self.settings)


CONFIGS = (
    Config("vhacd", {"resolution": 100_000}),
    Config("vhacd", {"resolution": 200_000}),
    Config("vhacd", {"resolution": 1_000_000}),
    Config("vhacd", {"resolution": 1_000_000, "concavity": 0.0002, "depth": 32}),
    Config("coacd", {"threshold": 0.1}),
    Config("coacd", {"threshold": 0.05}),
    Config("coacd", {"threshold": 0.03}),
)


def bottle(
    *,
    radius: float = 0.035,
    neck_radius: float = 0.010,
    cap_radius: float = 0.016,
    sections: int = 48,
) -> BenchShape:
    """A 22.5 cm bottle: body, shoulder, a narrow neck and a wider cap above it, so the
    hull of the bottle fills a ring beside the neck that the bottle does not."""
    profile = np.array(
        [
            [0.0, 0.0],
            [radius, 0.0],
            [radius, 0.15],
            [neck_radius + 0.002, 0.17],
            [neck_radius, 0.175],
            [neck_radius, 0.205],
            [cap_radius, 0.207],
            [cap_radius, 0.225],
            [0.0, 0.225],
        ]
    )
    heights = np.linspace(0.18, 0.20, 5)
    # Ring beside the neck, 3 mm off its surface, well inside the hull (radius > 2.5 cm there).
    radii = np.full_like(heights, neck_radius + 0.004)
    return BenchShape("bottle", (revolve(profile, sections),), _ring(radii, heights))


def mug(sections: int = 48) -> BenchShape:
    """An 8 x 9 cm mug (4 mm wall) with a C-shaped handle leaving a 2 cm x 4 cm hole."""
    outer, inner, height, floor = 0.04, 0.036, 0.09, 0.008
    profile = np.array(
        [[0, 0], [outer, 0], [outer, height], [inner, height], [inner, floor], [0, floor]]
    )
    angles = np.linspace(-np.pi / 2, np.pi / 2, 13)
    # Semi-ellipse centreline from inside the wall out to x = 6.5 cm, ends welded in.
    centre = np.column_stack(
        [outer - 0.002 + 0.027 * np.cos(angles), 0.045 + 0.027 * np.sin(angles)]
    )
    handle = tuple(hull_mesh(v) for v in swept_pieces(centre, 0.01, 0.012))
    grid = np.stack(np.meshgrid([0.046, 0.051, 0.056], [-0.003, 0.0, 0.003], [0.035, 0.045, 0.055]))
    return BenchShape("mug", (revolve(profile, sections),) + handle, grid.reshape(3, -1).T)


def bowl(sections: int = 48) -> BenchShape:
    """A 14 cm bowl, 6 cm tall, 5 mm wall."""
    outer = [(0.0, 0.0), (0.035, 0.0), (0.06, 0.03), (0.07, 0.06)]
    inner = [(0.065, 0.06), (0.055, 0.033), (0.032, 0.006), (0.0, 0.006)]
    profile = np.array(outer + inner)
    heights = np.linspace(0.02, 0.05, 4)
    probes = np.vstack([_ring(np.full_like(heights, r), heights) for r in (0.0, 0.02, 0.035)])
    return BenchShape("bowl", (revolve(profile, sections),), np.unique(probes, axis=0))


def l_bracket() -> BenchShape:
    """An L-bracket: two 8 cm x 1 cm arms, 3 cm wide (in y)."""
    outline = np.array([[0, 0], [0.08, 0], [0.08, 0.01], [0.01, 0.01], [0.01, 0.08], [0, 0.08]])
    faces = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 5]])
    solid = trimesh.creation.extrude_triangulation(outline, faces, 0.03)
    # Extruded along z: turn it so the arms lie in x-z and the width runs along y.
    solid.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    grid = np.stack(np.meshgrid([0.025, 0.035, 0.045], [-0.02, -0.015, -0.01], [0.025, 0.035]))
    return BenchShape("l_bracket", (solid,), grid.reshape(3, -1).T)


def _ring(radii: np.ndarray, heights: np.ndarray, count: int = 12) -> np.ndarray:
    angles = np.linspace(0, 2 * np.pi, count, endpoint=False)
    return np.array(
        [[r * np.cos(a), r * np.sin(a), z] for r, z in zip(radii, heights) for a in angles]
    )


def shapes() -> tuple[BenchShape, ...]:
    return bottle(), mug(), bowl(), l_bracket()


def inside_pieces(pieces: list[np.ndarray], points: np.ndarray) -> np.ndarray:
    """(N,) bool: inside the convex hull of at least one piece."""
    inside = np.zeros(len(points), dtype=bool)
    for vertices in pieces:
        equations = ConvexHull(vertices).equations
        inside |= (points @ equations[:, :3].T + equations[:, 3] <= 1e-9).all(axis=1)
    return inside


def measure(shape: BenchShape, config: Config, rng: np.random.Generator) -> dict:
    """One decomposition of ``shape``: time s, pieces, excess / missed / open, percent."""
    mesh = shape.mesh
    start = time.perf_counter()
    pieces = config.run(mesh)
    seconds = time.perf_counter() - start
    corners = np.vstack([mesh.bounds] + [v for v in pieces])
    low, high = corners.min(axis=0), corners.max(axis=0)
    points = rng.uniform(low, high, size=(SAMPLES, 3))
    in_solid = shape.contains(points)
    in_pieces = inside_pieces(pieces, points)
    solid_points = max(int(in_solid.sum()), 1)
    return dict(
        shape=shape.name,
        method=config.method,
        settings=config.label,
        seconds=seconds,
        pieces=len(pieces),
        excess=100.0 * (in_pieces & ~in_solid).sum() / solid_points,
        missed=100.0 * (in_solid & ~in_pieces).sum() / solid_points,
        open=100.0 * (~inside_pieces(pieces, shape.probes)).mean(),
    )


def table(rows: list[dict]) -> str:
    """Markdown table of ``measure`` rows."""
    lines = [
        "| shape | method | settings | time s | pieces | excess % | missed % | open % |",
        "|---|---|---|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['shape']} | {r['method']} | {r['settings']} | {r['seconds']:.2f} | "
            f"{r['pieces']} | {r['excess']:.1f} | {r['missed']:.1f} | {r['open']:.0f} |"
        )
    return "\n".join(lines)


SHAPES = ("bottle", "mug", "bowl", "l_bracket")
"""The names of ``shapes()``, in its order."""
