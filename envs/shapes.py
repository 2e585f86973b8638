"""Geometry primitives for procedural objects: solids of revolution and swept handles.

Each primitive yields both a visual mesh and its exact convex decomposition. A profile
polygon in the (r, z) half-plane revolved with ``sections`` chords is a polygonal solid; a
convex (r, z) polygon revolved over one angular sector is a convex polyhedron (it is the
preimage of the polygon under the linear map (a, b, z) -> (a + b, z) with a, b >= 0 along the
two sector rays), so cutting the profile into convex pieces and the revolution into sectors
gives a decomposition whose union is the visual mesh itself, with no approximation.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

from perception.symmetry import Symmetry

SECTIONS = 24
"""Chords per full revolution, shared by the visual mesh and its collision pieces."""


@dataclass
class Shape:
    """A generated object in its construction frame (z up, metres).

    ``visual`` is the watertight-or-union render mesh; ``pieces`` are the (V, 3) vertex sets of
    the convex collision pieces, whose hulls together cover exactly the visual surface.
    ``symmetry`` is the shape's own group where it differs from its category's (a box whose
    two short sides tie), None otherwise.
    """

    visual: trimesh.Trimesh
    pieces: list[np.ndarray]
    params: dict = field(default_factory=dict)
    symmetry: Symmetry | None = None


def _angles(sections: int) -> np.ndarray:
    # Same angles as trimesh.creation.revolve: the first chord vertex sits on +x.
    return np.linspace(0.0, 2.0 * np.pi, sections + 1)[:-1]


def revolve(profile_rz: np.ndarray, sections: int = SECTIONS) -> trimesh.Trimesh:
    """Solid of revolution of a closed (r, z) polygon about z.

    Args:
        profile_rz: (n, 2) vertices (radius, height) in metres, counter-clockwise, not
            repeating the first vertex; vertices on the axis have r = 0.
        sections: chords per revolution.
    Returns:
        The revolved mesh, vertices merged (watertight for a simple polygon).
    """
    closed = np.vstack([profile_rz, profile_rz[:1]])
    mesh = trimesh.creation.revolve(closed, sections=sections)
    mesh.merge_vertices()
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.remove_unreferenced_vertices()
    return mesh


def revolved_pieces(polygon_rz: np.ndarray, sections: int = SECTIONS) -> list[np.ndarray]:
    """Convex pieces of a convex (r, z) polygon revolved about z.

    A polygon touching the axis revolves into one convex solid; one off the axis gives one
    convex piece per angular sector.

    Args:
        polygon_rz: (n, 2) convex polygon (radius, height), metres, r >= 0.
    Returns:
        List of (V, 3) vertex arrays, one per convex piece.
    """
    r, z = polygon_rz[:, 0], polygon_rz[:, 1]
    angles = _angles(sections)
    ring = np.stack([np.cos(angles), np.sin(angles)], axis=1)

    def at(k: int, rr: np.ndarray, zz: np.ndarray) -> np.ndarray:
        return np.column_stack([rr * ring[k % sections, 0], rr * ring[k % sections, 1], zz])

    if r.min() < 1e-9:
        on_axis = r < 1e-9
        rim = np.vstack([at(k, r[~on_axis], z[~on_axis]) for k in range(sections)])
        axis_points = np.column_stack(
            [np.zeros(on_axis.sum()), np.zeros(on_axis.sum()), z[on_axis]]
        )
        return [np.vstack([rim, axis_points])]
    return [np.vstack([at(k, r, z), at(k + 1, r, z)]) for k in range(sections)]


def offset_curve(curve_rz: np.ndarray, distance: float) -> np.ndarray:
    """Offset an open (r, z) polyline by ``distance`` metres to its left (inwards for a wall
    traced bottom-to-top on the outside). Returns (n, 2)."""
    tangent = np.gradient(curve_rz, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    left = np.column_stack([-tangent[:, 1], tangent[:, 0]])
    return curve_rz + distance * left


def wall_pieces(
    outer_rz: np.ndarray, inner_rz: np.ndarray, sections: int = SECTIONS
) -> list[np.ndarray]:
    """Convex pieces of a revolved wall between two matched (n, 2) polylines.

    Band i is the quad (outer[i], outer[i+1], inner[i+1], inner[i]) revolved by sectors.
    """
    pieces: list[np.ndarray] = []
    for i in range(len(outer_rz) - 1):
        quad = np.array([outer_rz[i], outer_rz[i + 1], inner_rz[i + 1], inner_rz[i]])
        pieces += revolved_pieces(quad, sections)
    return pieces


def swept_pieces(centre_xz: np.ndarray, thickness: float, width: float) -> list[np.ndarray]:
    """Convex pieces of a rectangular tube swept along a curve in the y = 0 plane.

    Args:
        centre_xz: (n, 2) centreline (x, z), metres.
        thickness: tube extent across the curve, in the xz plane, metres.
        width: tube extent along y, metres.
    Returns:
        n - 1 (8, 3) vertex arrays; consecutive pieces share their end cross-section, so the
        tube has neither gaps nor overlaps at the joints.
    """
    tangent = np.gradient(centre_xz, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])
    sections = []
    for c, n in zip(centre_xz, normal):
        corners = []
        for a in (-0.5, 0.5):
            for b in (-0.5, 0.5):
                x, zz = c + a * thickness * n
                corners.append([x, b * width, zz])
        sections.append(np.array(corners))
    return [np.vstack([sections[i], sections[i + 1]]) for i in range(len(sections) - 1)]


def hull_mesh(vertices: np.ndarray) -> trimesh.Trimesh:
    """Convex hull of (V, 3) vertices as a mesh."""
    return trimesh.convex.convex_hull(vertices)


def union_mesh(meshes: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    """Concatenation of meshes: a render mesh whose surface is the union's (plus internal
    faces where parts touch, which neither rendering nor surface sampling of the outside
    sees as a difference)."""
    return trimesh.util.concatenate(meshes)


def box_shape(extents: np.ndarray) -> Shape:
    """An axis-aligned box centred at the origin; one convex piece."""
    mesh = trimesh.creation.box(extents=extents)
    return Shape(visual=mesh, pieces=[np.asarray(mesh.vertices)])
