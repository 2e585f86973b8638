"""The support the object rests on: which grasps it blocks, and when it blocks them all.

A grasp whose hand reaches below the table plane on its way from the pre-grasp cannot be
executed, whatever the observed points say (the camera may not see the table there). When
every template that fits the opening is blocked so at the fused pose, the object is
graspable in principle but not as it lies: the planner's ``NOT_GRASPABLE_AS_PLACED``. Only
the estimate (category, size, fused pose) and the observed plane decide it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from grasping.gripper import swept_boxes
from grasping.templates import MAX_WIDTH, GraspTemplates
from perception.estimator import PoseEstimate

Plane = tuple[np.ndarray, float]
"""A plane (normal n (3,), d) with n . x + d = 0 on it and n pointing up, world frame, metres."""


@dataclass(frozen=True)
class TableExtent:
    """Where the support plane holds: a rectangle of the world's xy, metres (the table top's
    edges, known to the robot as its own mounting is). Beyond it the hand may go below the
    plane: it is what a grasp of an object overhanging the edge needs."""

    x: tuple[float, float]
    y: tuple[float, float]

    def __post_init__(self) -> None:
        for name in ("x", "y"):
            low, high = (float(v) for v in getattr(self, name))
            if not (np.isfinite(low) and np.isfinite(high) and low < high):
                raise ValueError(f"a table extent's {name} range must be finite, low < high")
            object.__setattr__(self, name, (low, high))

    def inside(self, xy: np.ndarray) -> np.ndarray:
        """(...,) True where the points ``xy`` (..., 2) lie over the table."""
        xy = np.asarray(xy, dtype=float)
        return (
            (xy[..., 0] >= self.x[0])
            & (xy[..., 0] <= self.x[1])
            & (xy[..., 1] >= self.y[0])
            & (xy[..., 1] <= self.y[1])
        )


_BOX_EDGES = np.array(
    [(i, i | 1 << k) for i in range(8) for k in range(3) if not i >> k & 1], dtype=int
)
"""The 12 edges of a box as pairs of corner indices (corner i picks max on axis k iff bit k)."""

TABLE_TOLERANCE = 0.002
"""How far the open hand may reach below the support plane before it counts as meeting
it, metres (the plane is estimated; the fingers slide along a table they graze)."""


def meets_plane(
    *,
    T_world_grasp: np.ndarray,
    opening: np.ndarray,
    approach_distance: float,
    plane_world: Plane,
    tolerance: float = TABLE_TOLERANCE,
    extent: TableExtent | None = None,
) -> np.ndarray:
    """(C,) True where the hand's swept volume (hand and open fingers, pre-grasp to grasp)
    reaches more than ``tolerance`` below ``plane_world``: a grasp the table blocks.

    Args:
        T_world_grasp: (C, 4, 4); opening: (C,) metres.
        approach_distance: pre-grasp distance back along the approach, metres.
        plane_world: the support plane (n need not be unit).
        extent: where the plane holds (None: everywhere). With it, a box meets the table
            only where its part below the plane lies over the table: some vertex of that
            part (a corner below, or where an edge crosses the plane's tolerance) is inside
            the rectangle. (A part below that only clips a table corner between its
            vertices is missed; the hand's boxes are far smaller than the table.)
    """
    num = len(T_world_grasp)
    if num == 0:
        return np.zeros(0, dtype=bool)
    normal = np.asarray(plane_world[0], dtype=float)
    scale = float(np.linalg.norm(normal))
    normal, offset = normal / scale, float(plane_world[1]) / scale
    boxes = swept_boxes(np.asarray(opening, dtype=float), approach_distance, 0.0)
    # A box reaches below a plane iff its lowest corner does: 8 corners per box.
    pick = np.array([[i >> k & 1 for k in range(3)] for i in range(8)])
    corners = np.where(pick[None, None] == 1, boxes[:, :, 1, None], boxes[:, :, 0, None])
    corners = corners.reshape(num, -1, 3)
    world = np.einsum("cij,ckj->cki", T_world_grasp[:, :3, :3], corners)
    world += T_world_grasp[:, None, :3, 3]
    heights = world @ normal + offset
    if extent is None:
        return heights.min(axis=1) < -tolerance
    # Per box: the corners below, and where its edges cross the tolerance's level.
    world = world.reshape(num, -1, 8, 3)
    h = heights.reshape(num, -1, 8) + tolerance
    below = (h < 0) & extent.inside(world[..., :2])
    a, b = _BOX_EDGES[:, 0], _BOX_EDGES[:, 1]
    ha, hb = h[..., a], h[..., b]
    crosses = (ha < 0) != (hb < 0)
    s = np.where(crosses, ha / np.where(crosses, ha - hb, 1.0), 0.0)
    cross = world[..., a, :] + s[..., None] * (world[..., b, :] - world[..., a, :])
    crossing = crosses & extent.inside(cross[..., :2])
    return below.any(axis=(1, 2)) | crossing.any(axis=(1, 2))


REST_TILT = np.deg2rad(15.0)
"""Largest tilt of a box axis from the plane's normal for ``rest_on_plane`` to take it for
the box's vertical, rad."""
REST_GAP = 0.005
"""Gaps below an estimate's bottom smaller than this are left (the plane's own noise),
metres."""


def rest_on_plane(estimate: PoseEstimate, plane: Plane) -> PoseEstimate:
    """The world-frame ``estimate`` of an object known to lie on ``plane`` (one the robot
    just slid along it), its bounding box extended down to the plane: the axis nearest the
    plane's normal grows by the gap below the fused pose's lowest corner, and every pose
    moves down by half of it. From the top and one side a box at the table's edge is often
    seen as a slab: its sides' pixels meet the floor far below, and the depth's edge
    filter takes them; a grasp planned on the slab closes above the box. Unchanged where
    no axis is within ``REST_TILT`` of the normal or the gap is below ``REST_GAP``."""
    T = np.asarray(estimate.T_world_obj, dtype=float)
    normal = np.asarray(plane[0], dtype=float)
    scale = float(np.linalg.norm(normal))
    normal, offset = normal / scale, float(plane[1]) / scale
    cosines = T[:3, :3].T @ normal
    axis = int(np.argmax(np.abs(cosines)))
    if abs(cosines[axis]) < np.cos(REST_TILT):
        return estimate
    signs = np.array([[i >> k & 1 for k in range(3)] for i in range(8)]) - 0.5
    corners = (signs * estimate.size) @ T[:3, :3].T + T[:3, 3]
    gap = float((corners @ normal + offset).min())
    if gap < REST_GAP:
        return estimate
    size = np.asarray(estimate.size, dtype=float).copy()
    size[axis] += gap / abs(cosines[axis])
    down = np.eye(4)
    down[:3, 3] = -0.5 * gap * normal
    return dataclasses.replace(
        estimate,
        T_frame_obj=down @ T,
        samples_T_frame_obj=down @ np.asarray(estimate.samples_T_world_obj, dtype=float),
        size=size,
    )


def support_plane(plane: Plane | None, estimate: PoseEstimate) -> Plane:
    """The observed plane (world frame), else the horizontal plane through the lowest
    corner of the estimated bbox at the fused pose."""
    if plane is not None:
        return np.asarray(plane[0], dtype=float), float(plane[1])
    signs = np.array([[i >> k & 1 for k in range(3)] for i in range(8)]) - 0.5
    T = np.asarray(estimate.T_world_obj, dtype=float)
    lowest = float(np.min((signs * estimate.size) @ T[2, :3] + T[2, 3]))
    return np.array([0.0, 0.0, 1.0]), -lowest


def as_placed_refusal(
    templates: GraspTemplates,
    T_world_obj: np.ndarray,
    plane: Plane,
    approach_distance: float,
    extent: TableExtent | None = None,
) -> str:
    """Why no template can grasp the object as it lies at ``T_world_obj`` (4, 4): each one
    that fits the opening meets the support plane (within ``extent``, where given) ('' if
    some template stays clear)."""
    on_table = meets_plane(
        T_world_grasp=T_world_obj @ templates.T_obj_grasp,
        opening=templates.opening,
        approach_distance=approach_distance,
        plane_world=plane,
        extent=extent,
    )
    if not on_table.all():
        return ""
    kinds = ", ".join(sorted(set(templates.name)))
    wide = (
        f"; {templates.too_wide} other spans are wider than the {100 * MAX_WIDTH:.1f} cm the "
        "gripper closes across"
        if templates.too_wide
        else ""
    )
    return f"every grasp that fits the opening ({kinds}) meets the table{wide}"
