"""The Panda's own collision geometry, and a check of joint paths against what was observed.

What the robot may know about itself: the collision shape of every link. PyBullet makes a
link's collision shape the convex hull of its URDF mesh, so the hulls built here with
trimesh are the shapes the physics uses, placed by pytorch-kinematics forward kinematics
(no simulator state is touched). What it knows about the world: the observed depth points
and, optionally, an estimated support plane. A configuration is in collision when an
observed point lies within ``margin`` of a link's hull, or a hull comes within ``margin``
of the plane. The base link stands on the table: it is exempt.

Shapes: W configurations, L links with a collision shape, P observed points, V vertices
and F faces of one hull.
"""

from __future__ import annotations

import contextlib
import functools
import io
import sys
from dataclasses import dataclass

import numpy as np
import pybullet as p
import pytorch_kinematics as pk
import torch
import trimesh
from scipy.spatial import cKDTree

from envs.panda import ARM_JOINTS, PANDA_URDF, Panda
from envs.transforms import T_from_pos_quat_xyzw
from geometry.rigid import invert
from grasping.kinematics import single_threaded
from grasping.support import TableExtent

BASE_LINK = -1
"""PyBullet's index of the base link, ``panda_link0``."""
SHAPE_MARGIN = 0.001
"""PyBullet pads every convex hull by this much: its closest-point distances put a link's
surface 1 mm outside the mesh's hull (measured), metres."""
SELF_FILTER = 0.02
"""Observed points this close to the arm where it stands (to its ``coarse`` hulls, which
hold the exact ones) are taken for the arm itself: the camera may see it, metres."""


@dataclass(frozen=True)
class LinkHull:
    """One link's convex collision shape, in its shape frame, metres."""

    link: int
    """PyBullet link index (-1: the base)."""
    name: str
    """URDF link name."""
    vertices: np.ndarray
    """(V, 3) hull vertices."""
    planes: np.ndarray
    """(F, 4) unit outward face normals n and offsets d: the hull is n . x <= d."""
    coarse: np.ndarray
    """(C, 4) a few of ``planes``, spread over the directions: the polytope they bound holds
    the hull, so a point outside it is outside the hull (a cheap first cut)."""
    bounds: np.ndarray
    """(2, 3) axis-aligned box (min, max corners) around the hull."""
    centre: np.ndarray
    """(3,) centre of a sphere around the hull."""
    radius: float
    """Radius of that sphere."""
    T_link_shape: np.ndarray
    """(4, 4) shape frame in the URDF link frame."""

    def signed_distance(self, points_shape: np.ndarray) -> np.ndarray:
        """(N,) signed distance of (N, 3) shape-frame points to the hull, metres (negative
        inside): exact inside and where the nearest feature is a face, an underestimate
        (never an overestimate) near edges and corners."""
        return (points_shape @ self.planes[:, :3].T - self.planes[:, 3]).max(axis=1)

    def contains(
        self, points_shape: np.ndarray, margin: float, *, exact: bool = True
    ) -> np.ndarray:
        """(N,) whether each of (N, 3) shape-frame points has ``signed_distance`` <= ``margin``;
        with ``exact`` False, whether it lies within ``margin`` of the ``coarse`` polytope
        (a superset, at a fraction of the cost)."""
        near = np.all(
            (points_shape >= self.bounds[0] - margin) & (points_shape <= self.bounds[1] + margin),
            axis=1,
        )
        index = np.flatnonzero(near)
        coarse = points_shape[index] @ self.coarse[:, :3].T - self.coarse[:, 3]
        index = index[coarse.max(axis=1, initial=-np.inf) <= margin]
        if exact:
            index = index[self.signed_distance(points_shape[index]) <= margin]
        inside = np.zeros(len(points_shape), dtype=bool)
        inside[index] = True
        return inside


class PandaModel:
    """The Panda's link hulls and the forward kinematics that places them."""

    def __init__(self) -> None:
        client = p.connect(p.DIRECT)
        try:
            body = p.loadURDF(str(PANDA_URDF), useFixedBase=True, physicsClientId=client)
            # Loaded at the origin: the base link frame is the world frame, and every other
            # link is read in the zero configuration, where the link and its shape are placed.
            base = p.getBasePositionAndOrientation(body, physicsClientId=client)
            self.T_link0_basecom = T_from_pos_quat_xyzw(*base)
            """(4, 4) the base's centre of mass in its link frame (PyBullet reports the base
            pose of the former)."""
            hulls = []
            for link in range(BASE_LINK, p.getNumJoints(body, physicsClientId=client)):
                if link == BASE_LINK:
                    name, T_link_com = "panda_link0", self.T_link0_basecom
                else:
                    name = p.getJointInfo(body, link, physicsClientId=client)[12].decode()
                    state = p.getLinkState(
                        body, link, computeForwardKinematics=True, physicsClientId=client
                    )
                    T_link_com = invert(T_from_pos_quat_xyzw(state[4], state[5])) @ (
                        T_from_pos_quat_xyzw(state[0], state[1])
                    )
                for shape in p.getCollisionShapeData(body, link, physicsClientId=client):
                    T_com_shape = T_from_pos_quat_xyzw(shape[5], shape[6])
                    hulls.append(_hull(link, name, shape[4].decode(), T_link_com @ T_com_shape))
        finally:
            p.disconnect(physicsClientId=client)
        self.hulls: tuple[LinkHull, ...] = tuple(hulls)
        captured = io.StringIO()
        # The URDF parser writes one harmless "Unknown tag" line per tag it does not model.
        with contextlib.redirect_stderr(captured):
            chain = pk.build_chain_from_urdf(PANDA_URDF.read_bytes())
        for line in captured.getvalue().splitlines():
            if line and not line.startswith("Unknown tag"):
                print(line, file=sys.stderr)
        self.chain = chain.to(dtype=torch.float64)
        self._T_link_shape = np.stack([h.T_link_shape for h in self.hulls])

    def shape_frames(
        self, q: np.ndarray, *, finger_width: float, T_world_basecom: np.ndarray
    ) -> np.ndarray:
        """(W, L, 4, 4) world poses of every hull's shape frame, in ``hulls`` order.

        Args:
            q: (W, 7) arm joints, rad.
            finger_width: opening between the finger pads, metres (0-0.08).
            T_world_basecom: (4, 4) the base pose PyBullet reports
                (``getBasePositionAndOrientation``: its centre of mass).
        """
        q = np.asarray(q, dtype=float).reshape(-1, len(ARM_JOINTS))
        theta = np.concatenate([q, np.full((len(q), 2), 0.5 * finger_width)], axis=1)
        with single_threaded():
            links = self.chain.forward_kinematics(torch.as_tensor(theta))
        T_link0_link = np.stack([links[h.name].get_matrix().numpy() for h in self.hulls], axis=1)
        T_world_link0 = T_world_basecom @ invert(self.T_link0_basecom)
        return T_world_link0 @ T_link0_link @ self._T_link_shape

    def panda_frames(self, panda: Panda, q: np.ndarray, *, finger_width: float) -> np.ndarray:
        """``shape_frames`` of ``panda``'s hulls, wherever its base stands: (W, L, 4, 4) for
        joints ``q`` (W, 7), rad, and ``finger_width`` metres."""
        base = p.getBasePositionAndOrientation(panda.body_id, physicsClientId=panda.client)
        return self.shape_frames(
            q, finger_width=finger_width, T_world_basecom=T_from_pos_quat_xyzw(*base)
        )


def _hull(link: int, name: str, mesh_path: str, T_link_shape: np.ndarray) -> LinkHull:
    hull = trimesh.load(mesh_path, force="mesh").convex_hull
    normals = np.asarray(hull.face_normals)
    planes = np.concatenate([normals, np.sum(normals * hull.triangles[:, 0], axis=1)[:, None]], 1)
    # Coplanar triangles repeat a plane; one copy of each is enough.
    planes = np.unique(np.round(planes, 9), axis=0)
    # Farthest-point picks over the normals: 24 planes that face every way.
    chosen = [int(np.argmax(planes[:, 2]))]
    gap = np.full(len(planes), np.inf)
    for _ in range(min(24, len(planes)) - 1):
        gap = np.minimum(gap, np.linalg.norm(planes[:, :3] - planes[chosen[-1], :3], axis=1))
        chosen.append(int(np.argmax(gap)))
    vertices = np.asarray(hull.vertices, dtype=float)
    bounds = np.stack([vertices.min(axis=0), vertices.max(axis=0)])
    centre = bounds.mean(axis=0)
    radius = float(np.linalg.norm(vertices - centre, axis=1).max())
    return LinkHull(
        link, name, vertices, planes, planes[chosen], bounds, centre, radius, T_link_shape
    )


@functools.cache
def panda_model() -> PandaModel:
    """The Panda model, built once per process (~0.4 s)."""
    return PandaModel()


def points_on_arm(
    points: np.ndarray,
    shape_frames: np.ndarray,
    margin: float,
    *,
    exact: bool = True,
    tree: cKDTree | None = None,
) -> np.ndarray:
    """(N,) bool: which of the (N, 3) world points lie within ``margin`` metres of the arm's
    hulls placed at ``shape_frames`` ((L, 4, 4), ``PandaModel.shape_frames`` of one
    configuration); ``exact`` False tests the coarse polytopes (a superset, cheaper).
    ``tree``: a KD-tree of ``points`` already built, to find each hull's neighbours with."""
    own = np.zeros(len(points), dtype=bool)
    for hull, T in zip(panda_model().hulls, shape_frames):
        R, t = T[:3, :3], T[:3, 3]
        centre = R @ hull.centre + t
        reach = hull.radius + margin
        if tree is not None:
            index = np.asarray(tree.query_ball_point(centre, reach), dtype=np.intp)
        else:
            gap = points - centre
            index = np.flatnonzero(np.einsum("ij,ij->i", gap, gap) <= reach**2)
        if len(index):
            local = (points[index] - t) @ R
            own[index[hull.contains(local, margin, exact=exact)]] = True
    return own


def _tree(points: np.ndarray) -> cKDTree | None:
    # An unbalanced tree builds ~2.5x faster here (6 vs 16 ms for 75k points) and answers the
    # few hundred ball queries of a path about as fast.
    return cKDTree(points, balanced_tree=False, compact_nodes=False) if len(points) else None


class ObservedObstacles:
    """What a path is checked against: observed points and an optional support plane."""

    def __init__(
        self,
        points_world: np.ndarray,
        *,
        table_plane_world: tuple[np.ndarray, float] | None,
        margin: float,
        arm_frames: np.ndarray,
        table_extent: TableExtent | None = None,
    ) -> None:
        """
        Args:
            points_world: (P, 3) observed points of everything but the target, world
                frame, metres.
            table_plane_world: (normal n (3,), d): the plane n . x + d = 0, metres (the
                perception's ``plane_world`` convention); n need not be unit, and is turned
                if need be towards the robot's side (up).
            margin: clearance every link but the base must keep, metres.
            arm_frames: (L, 4, 4) shape frames of the arm where it stands (from
                ``PandaModel.shape_frames``): observed points within ``SELF_FILTER`` of it
                are the arm itself and are dropped.
            table_extent: where the table plane holds (its edges); beyond them the arm
                may go below it (a grasp of an object overhanging the edge). None:
                everywhere.
        """
        points = np.asarray(points_world, dtype=float)
        if points.size == 0:
            points = points.reshape(0, 3)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"observed points must be (P, 3), got shape {points.shape}")
        self.points = points[np.isfinite(points).all(axis=1)]
        """(P', 3) the finite points that are not the arm's own."""
        self.tree = _tree(self.points)
        if self.tree is not None:
            own = points_on_arm(self.points, arm_frames, SELF_FILTER, exact=False, tree=self.tree)
            if own.any():
                self.points = self.points[~own]
                self.tree = _tree(self.points)
        self.margin = float(margin)
        self._reach = self.margin + SHAPE_MARGIN
        self.extent = table_extent
        self.plane: tuple[np.ndarray, float] | None = None
        """(unit normal (3,), d): n . x + d is the height above the plane."""
        if table_plane_world is not None:
            normal, d = np.asarray(table_plane_world[0], dtype=float), table_plane_world[1]
            norm = float(np.linalg.norm(normal))
            if not (norm > 0 and np.isfinite(norm) and np.isfinite(d)):
                raise ValueError(f"table plane needs a finite non-zero normal, got {normal}")
            # The base (hull 0) stands on the table, its z axis up: that side is free space.
            sign = 1.0 if normal @ arm_frames[0][:3, 2] >= 0 else -1.0
            self.plane = (sign * normal / norm, sign * float(d) / norm)

    def first_collision(self, frames: np.ndarray) -> tuple[int, str]:
        """The first configuration in collision and what it hits, or (W, '') if none is.

        Args:
            frames: (W, L, 4, 4) shape frames along a path (``PandaModel.shape_frames``).
        """
        first, what = len(frames), ""
        mm = f"{self.margin * 1e3:.0f} mm"
        for i, hull in enumerate(panda_model().hulls):
            if hull.link == BASE_LINK:
                continue
            R, t = frames[:first, i, :3, :3], frames[:first, i, :3, 3]
            if self.plane is not None:
                normal, d = self.plane
                if self.extent is None:
                    lowest = (hull.vertices @ (normal @ R).T).min(axis=0) + t @ normal + d
                    hits = np.flatnonzero(lowest < self._reach)
                else:
                    # Only the hull's vertices over the table count (the hulls are small).
                    world = np.einsum("wij,vj->wvi", R, hull.vertices) + t[:, None]
                    low = (world @ normal + d < self._reach) & self.extent.inside(world[..., :2])
                    hits = np.flatnonzero(low.any(axis=1))
                if len(hits):
                    first, what = int(hits[0]), f"{hull.name} comes within {mm} of the table plane"
                    R, t = R[:first], t[:first]
            if self.tree is None or first == 0:
                continue
            w = self._first_near(hull, R, t)
            if w is not None:
                first, what = w, f"{hull.name} comes within {mm} of observed points"
        return first, what

    def _first_near(self, hull: LinkHull, R: np.ndarray, t: np.ndarray) -> int | None:
        """Index of the first of the (W, 3, 3), (W, 3) shape frames whose hull has an observed
        point within the margin, or None."""
        centres = R @ hull.centre + t
        reach = hull.radius + self._reach
        counts = self.tree.query_ball_point(centres, reach, return_length=True)
        candidates = np.flatnonzero(counts)
        # In path order, a few configurations at a time, so a hit near the start ends early.
        for chunk in np.array_split(candidates, max(1, len(candidates) // 8)):
            if len(chunk) == 0:
                continue
            near = self.tree.query_ball_point(centres[chunk], reach)
            index = np.concatenate([np.asarray(n, dtype=np.intp) for n in near])
            owner = np.repeat(chunk, counts[chunk])
            local = np.einsum("nk,nkj->nj", self.points[index] - t[owner], R[owner])
            inside = hull.contains(local, self._reach)
            if inside.any():
                return int(owner[inside].min())
        return None
