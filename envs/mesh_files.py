"""The one reader of the user's mesh files: OBJ, STL, GLB / glTF, PLY (what trimesh reads).

``read_mesh_file`` returns one ``trimesh.Trimesh`` in the file's units, a scene (GLB) flattened
with its node transforms applied, duplicate vertices merged, degenerate faces dropped and
small holes filled; or a ValueError that names the file and what is wrong with it. After
scaling to metres, ``check_solid`` refuses a mesh that encloses no volume and warns about one
that is still open (it loads, but only its convex pieces give it a volume).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import ConvexHull, QhullError

MIN_VOLUME = 1e-9
"""Smallest volume of a solid, m^3 (a cubic millimetre)."""


def read_mesh_file(path: Path) -> trimesh.Trimesh:
    """The triangles of a mesh file, in file units, repaired where trimesh can.

    Args:
        path: an existing file.
    Returns:
        The mesh: finite vertices, no degenerate or duplicate faces, consistently wound and
        facing outwards where it is closed.
    """
    where = f"cannot read mesh file {path}"
    if path.stat().st_size == 0:
        raise ValueError(f"{where}: the file is empty")
    try:
        loaded = trimesh.load(path, process=False)
    except Exception as err:
        raise ValueError(f"{where}: {err}") from err
    if isinstance(loaded, trimesh.Scene):
        # dump() moves every geometry to where the scene graph puts it.
        meshes = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh) and len(g.faces)]
        points = sum(len(g.vertices) for g in loaded.dump() if hasattr(g, "vertices"))
        if not meshes:
            found = f"{points} points and no faces" if points else "no geometry trimesh can read"
            raise ValueError(f"{where}: it holds {found}")
        loaded = trimesh.util.concatenate(meshes)
    if isinstance(loaded, trimesh.PointCloud):
        raise ValueError(
            f"{where}: it holds {len(loaded.vertices)} points and no faces (a point cloud, "
            "not a surface)"
        )
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise ValueError(f"{where}: it holds no triangles")
    vertices = np.asarray(loaded.vertices, dtype=float)
    used = np.unique(loaded.faces)
    bad = ~np.isfinite(vertices[used]).all(axis=1)
    if bad.any():
        raise ValueError(
            f"{where}: non-finite (NaN or infinite) coordinates in {bad.sum()} of its "
            f"{len(used)} vertices"
        )
    mesh = trimesh.Trimesh(vertices, np.asarray(loaded.faces), process=True)
    faces = len(mesh.faces)
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.update_faces(mesh.unique_faces())
    mesh.remove_unreferenced_vertices()
    if len(mesh.faces) == 0:
        raise ValueError(f"{where}: all its {faces} faces are degenerate (zero area)")
    if not mesh.is_watertight:
        trimesh.repair.fill_holes(mesh)
    if not mesh.is_winding_consistent or (mesh.is_watertight and _volume(mesh) < 0):
        trimesh.repair.fix_normals(mesh, multibody=True)
    return mesh


def check_solid(mesh: trimesh.Trimesh, *, name: str) -> None:
    """Refuse a mesh (metres) that encloses no volume; warn once if it is not watertight.

    A mesh with holes, or closed parts welded along shared edges, still loads: its convex
    pieces collide, and its mass and inertia come from their hulls
    (``ObjectInstance.mass_properties``).
    """
    if mesh.is_watertight:
        volume = abs(_volume(mesh))
        if volume < MIN_VOLUME:
            raise ValueError(
                f"{name} is closed but encloses {volume * 1e9:.3g} mm^3: a degenerate solid "
                "(two coincident sheets, or faces folded onto each other)"
            )
        return
    try:
        hull_volume = ConvexHull(mesh.vertices).volume
    except QhullError:
        hull_volume = 0.0
    if hull_volume < MIN_VOLUME:
        raise ValueError(
            f"{name} spans no volume (its convex hull holds {hull_volume * 1e9:.3g} mm^3): "
            "a flat or degenerate surface, not a solid object"
        )
    _, uses = np.unique(mesh.edges_sorted, axis=0, return_counts=True)
    faults = []
    if (uses == 1).any():
        faults.append(f"{(uses == 1).sum()} open edges after filling holes")
    if (uses > 2).any():
        faults.append(f"{(uses > 2).sum()} edges shared by more than two faces (parts that touch)")
    warnings.warn(
        f"{name} is not watertight ({', '.join(faults) or 'inconsistent winding'}): loading it "
        "anyway; it collides as its convex pieces (CoACD remeshes it first, which is slower), "
        "and its mass and inertia come from their hulls",
        stacklevel=3,
    )


def _volume(mesh: trimesh.Trimesh) -> float:
    """Signed volume; trimesh divides by it for the centre of mass, so 0 would warn."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return float(mesh.volume)
