"""A category's template shape for the classical baseline: surface points with normals.

The app layer builds it from the simulator's generator (a nominal instance of the
category, in the canonical frame); nothing here knows where the shape came from.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from perception.symmetry import Symmetry


@dataclass(frozen=True, eq=False)
class CategoryTemplate:
    """A nominal instance of a category, canonical object frame (metres)."""

    points_obj: np.ndarray
    """(P, 3) surface points."""
    normals_obj: np.ndarray
    """(P, 3) unit outward normals at those points."""
    size: np.ndarray
    """(3,) nominal bounding-box extents (x, y, z); the fitted size scales them per axis."""
    symmetry: Symmetry
    """The category's symmetry spec."""
    spacing: float
    """Typical distance (m) between neighbouring points: the visibility test's resolution."""

    def __post_init__(self) -> None:
        pts, nrm = np.asarray(self.points_obj), np.asarray(self.normals_obj)
        if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape != nrm.shape or len(pts) < 4:
            raise ValueError(
                f"need (P, 3) points and normals with P >= 4, got {pts.shape} and {nrm.shape}"
            )
        if np.shape(self.size) != (3,) or np.any(np.asarray(self.size) <= 0):
            raise ValueError(f"size must hold three positive extents, got {self.size}")

    @staticmethod
    def from_mesh(
        mesh: trimesh.Trimesh, symmetry: Symmetry, *, num_points: int = 2048, seed: int = 0
    ) -> CategoryTemplate:
        """Sample ``num_points`` points (area-uniform, seeded) of a canonical-frame mesh."""
        points, faces = trimesh.sample.sample_surface(mesh, num_points, seed=seed)
        bounds = np.asarray(mesh.bounds, dtype=np.float64)
        return CategoryTemplate(
            points_obj=np.asarray(points, dtype=np.float64),
            normals_obj=np.asarray(mesh.face_normals[faces], dtype=np.float64),
            size=bounds[1] - bounds[0],
            symmetry=symmetry,
            spacing=float(np.sqrt(mesh.area / num_points)),
        )

    @staticmethod
    def from_points(
        points_obj: np.ndarray,
        symmetry: Symmetry,
        *,
        normals_obj: np.ndarray | None = None,
        size: np.ndarray | None = None,
        num_neighbours: int = 12,
    ) -> CategoryTemplate:
        """A template from (P, 3) canonical-frame surface points.

        Without ``normals_obj``, normals come from the local principal axes of each point's
        ``num_neighbours`` nearest points, turned away from the bounding-box centre (right
        for convex shapes, approximate for a mug's or bowl's inside). ``size`` defaults to
        the points' bounding-box extents.
        """
        pts = np.asarray(points_obj, dtype=np.float64)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        tree = cKDTree(pts)
        if normals_obj is None:
            _, idx = tree.query(pts, k=min(num_neighbours, len(pts)))
            nbrs = pts[idx] - pts[idx].mean(axis=1, keepdims=True)
            _, vecs = np.linalg.eigh(np.einsum("pki,pkj->pij", nbrs, nbrs))
            normals = vecs[:, :, 0]
            outward = np.einsum("pi,pi->p", normals, pts - 0.5 * (lo + hi)) >= 0
            normals = np.where(outward[:, None], normals, -normals)
        else:
            normals = np.asarray(normals_obj, dtype=np.float64)
            normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
        # The distance to the third neighbour of area-uniform samples is about
        # sqrt(area / P), the mesh version's spacing.
        dist, _ = tree.query(pts, k=min(4, len(pts)))
        return CategoryTemplate(
            points_obj=pts,
            normals_obj=normals,
            size=np.asarray(size, dtype=np.float64) if size is not None else hi - lo,
            symmetry=symmetry,
            spacing=float(np.median(dist[:, -1])),
        )
