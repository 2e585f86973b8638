"""Convex decomposition of a mesh into the pieces PyBullet collides with.

PyBullet collides a mesh object as a compound of convex hulls, so a concavity (a bottle's
neck, a mug's handle hole, a bowl's inside) survives only if the decomposition cuts around
it. Two methods:

- ``coacd`` (the default): CoACD (Wei et al., SIGGRAPH 2022) cuts the mesh itself with
  planes found by a tree search, until every piece is within ``threshold`` of its hull by a
  collision-aware concavity measure. Deterministic for a fixed seed.
- ``vhacd``: PyBullet's V-HACD, which voxelises the mesh at ``resolution`` voxels and
  splits the voxel set. Cheap, but at its usual settings it merges a narrow neck into the
  body's hull.

``envs.collision_bench`` measures both on meshes with known concavities (its docstring holds
the numbers that made CoACD the default).
"""

from __future__ import annotations

import contextlib
import math
import numbers
import os
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import pybullet
import trimesh
from scipy.spatial import ConvexHull, QhullError

from envs.object_cache import read_pieces_obj, write_visual_obj

Method = Literal["coacd", "vhacd"]
METHODS: tuple[Method, ...] = ("coacd", "vhacd")


@dataclass(frozen=True)
class Decomposition:
    """How to cut a mesh into convex pieces; only the chosen method's settings count."""

    method: Method = "coacd"
    """'coacd' or 'vhacd'."""
    coacd_threshold: float = 0.05
    """CoACD's concavity bound, as a fraction of the mesh's bbox diagonal (0.01-1; smaller
    = more pieces, more faithful, slower)."""
    vhacd_resolution: int = 200_000
    """V-HACD voxel budget (10000-64000000; finer = more faithful, slower)."""
    seed: int = 0
    """CoACD's random seed (its tree search samples cuts)."""

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"decomposition must be one of {METHODS}, got {self.method!r}")
        t = self.coacd_threshold
        if not (isinstance(t, numbers.Real) and 0.01 <= t <= 1.0 and math.isfinite(t)):
            raise ValueError(f"coacd_threshold must be a number in 0.01-1, got {t!r}")
        # V-HACD's documented voxel range.
        r = self.vhacd_resolution
        if not (isinstance(r, numbers.Integral) and 10_000 <= r <= 64_000_000):
            raise ValueError(f"vhacd_resolution must be an integer in 10000-64000000, got {r!r}")

    def settings(self) -> dict:
        """What the result depends on (the cache key's part): the method and its settings."""
        if self.method == "coacd":
            return {"method": "coacd", "threshold": float(self.coacd_threshold), "seed": self.seed}
        return {"method": "vhacd", "resolution": int(self.vhacd_resolution)}

    def run(self, mesh: trimesh.Trimesh) -> list[np.ndarray]:
        """The convex pieces of ``mesh``: a list of (V, 3) vertex arrays, mesh units."""
        if self.method == "coacd":
            pieces = coacd_pieces(mesh, threshold=self.coacd_threshold, seed=self.seed)
        else:
            pieces = vhacd_pieces(mesh, resolution=self.vhacd_resolution)
        return [p for p in pieces if _is_solid(p)]


def coacd_pieces(
    mesh: trimesh.Trimesh, *, threshold: float = 0.05, seed: int = 0
) -> list[np.ndarray]:
    """CoACD's convex pieces of ``mesh`` ((V, 3) vertex arrays), its log silenced.

    A mesh that is not watertight is first remeshed by CoACD (a voxel remesh, slow: a
    minute for a mug), so an open mesh still gets solid pieces. A watertight one is cut as
    it is, even where it is several closed parts that overlap (a handle welded into a
    wall): CoACD's own manifold test would remesh that too, for a worse and slower result.
    """
    import coacd  # imported here: only this method needs it

    coacd.set_log_level("error")
    with quiet_stdout():
        parts = coacd.run_coacd(
            coacd.Mesh(np.asarray(mesh.vertices), np.asarray(mesh.faces)),
            threshold=threshold,
            preprocess_mode="off" if mesh.is_watertight else "on",
            seed=seed,
        )
    return [np.asarray(vertices, dtype=float) for vertices, _ in parts]


def vhacd_pieces(
    mesh: trimesh.Trimesh, *, resolution: int = 200_000, **options
) -> list[np.ndarray]:
    """PyBullet V-HACD's convex pieces of ``mesh`` ((V, 3) vertex arrays).

    Args:
        mesh: the mesh to cut.
        resolution: voxel budget.
        options: further ``pybullet.vhacd`` keywords (``concavity``, ``depth``, ...).
    """
    with tempfile.TemporaryDirectory(prefix="vhacd_") as folder:
        source, target = Path(folder) / "in.obj", Path(folder) / "out.obj"
        write_visual_obj(source, mesh)
        with quiet_stdout():
            pybullet.vhacd(
                str(source),
                str(target),
                str(Path(folder) / "vhacd.log"),
                resolution=resolution,
                **options,
            )
        return read_pieces_obj(target) if target.is_file() else []


def _is_solid(vertices: np.ndarray) -> bool:
    """Whether a piece spans a volume (a flat or tiny piece has no convex hull to collide)."""
    if len(vertices) < 4:
        return False
    try:
        return ConvexHull(vertices).volume > 1e-15
    except QhullError:
        return False


@contextlib.contextmanager
def quiet_stdout():
    """Silence C-level stdout (V-HACD and CoACD print their progress there)."""
    sys.stdout.flush()
    saved = os.dup(1)
    with open(os.devnull, "wb") as devnull:
        os.dup2(devnull.fileno(), 1)
    try:
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
