"""The slide pre-grasp: what is planned for pressing a flat object down with the closed
fingers and dragging it by friction towards the table's edge, world frame.

A ``SlidePlan`` says where the fingertips press (a point on the object's top), which way
and how far they drag it; ``envs.slide`` executes it under physics. ``plan_slide`` chooses
it from the pose estimate's samples, as the grasp planners choose grasps: the drag must
bring every sample's footprint far enough past an edge, press on every sample's top, keep
every sample's centre on the table and sweep no other object's observed points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull

from geometry.rigid import make_T, rot_z
from grasping import panda_ik
from grasping.support import TableExtent
from perception.estimator import PoseEstimate

OVERHANG = 0.06
"""How far a flat object must reach past the table's edge for a grasp across its thin side,
metres. Measured with the planners (``tests/grasping/test_overhang_grasp.py``): a 20 x 12 x
3 cm box is planned from 6 cm on, taken along the edge by an off-centre face grasp whose
6.4 cm wide hand body, below the table's plane, must clear the edge; from outside the
table, towards it, the side edges lie beyond the arm's reach."""


@dataclass(frozen=True)
class SlidePlan:
    """A straight slide of the fingertips over the table, world frame, metres."""

    contact_world: np.ndarray
    """(3,) where the closed fingertips first press: a point on the object's top."""
    direction_world: np.ndarray
    """(3,) unit horizontal direction of the drag (its z is 0)."""
    distance: float
    """How far the fingertips drag, metres (> 0)."""

    def __post_init__(self) -> None:
        contact = np.asarray(self.contact_world, dtype=float)
        direction = np.asarray(self.direction_world, dtype=float)
        if contact.shape != (3,) or not np.all(np.isfinite(contact)):
            raise ValueError(f"a slide's contact must be a finite (3,) point, got {contact}")
        if direction.shape != (3,) or not np.all(np.isfinite(direction)):
            raise ValueError(f"a slide's direction must be a finite (3,) vector, got {direction}")
        horizontal = np.array([direction[0], direction[1], 0.0])
        norm = float(np.linalg.norm(horizontal))
        if norm < 1e-6 or abs(direction[2]) > 1e-6 * max(norm, 1.0):
            raise ValueError(f"a slide's direction must be horizontal, non-zero: {direction}")
        if not (np.isfinite(self.distance) and self.distance > 0):
            raise ValueError(f"a slide's distance must be positive, got {self.distance}")
        object.__setattr__(self, "contact_world", contact)
        object.__setattr__(self, "direction_world", horizontal / norm)
        object.__setattr__(self, "distance", float(self.distance))

    @property
    def end_world(self) -> np.ndarray:
        """(3,) where the fingertips stop pressing."""
        return self.contact_world + self.distance * self.direction_world


FINGERTIP_DEPTH = 0.011
"""How far the closed fingertips reach past ``panda_grasptarget`` along the approach,
metres (measured on the Panda's finger meshes)."""
DOWN = np.diag([1.0, -1.0, -1.0])
"""Grasp frame with its approach (z) straight down, closing along world y."""


@dataclass(frozen=True)
class SlidePlannerConfig:
    """How a slide is chosen from a pose estimate."""

    overhang: float = OVERHANG
    """How far past the edge every pose sample's footprint must reach, metres."""
    slip: float = 0.1
    """Fraction of the drag the object is expected to lag behind (``envs.slide`` measures
    3-11 %): the drag asks for that much more, as far as ``centre_margin`` allows."""
    centre_margin: float = 0.02
    """Every sample's centre stays this far inside the edge even without slip, metres."""
    contact_margin: float = 0.015
    """The contact stays this far inside every sample's top, metres."""
    press_behind: float = 0.03
    """The contact is this far behind the top's centre (against the drag) where every
    sample's top allows, metres: it stays over the table as the object goes over."""
    clearance: float = 0.02
    """Observed points of other objects within this of the object's swept footprint block
    the slide, metres."""
    min_height: float = 0.01
    """Points lower than this above the table plane are the table, metres (its depth noise
    reaches 7 mm)."""
    min_points: int = 30
    """Fewer observed points than this in the way are stray pixels, not an object."""


@dataclass(frozen=True)
class SlideRefusal:
    """No slide: why not, per table edge."""

    detail: str


_OWN_EDGE = 0.02
"""Points this close ahead of the object's leading edge are taken for its own, metres."""
_READY_Q = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
"""The arm raised above the table (IK solves near it), rad."""
_EDGES = (("+y", 1, 1.0), ("-y", 1, -1.0), ("+x", 0, 1.0), ("-x", 0, -1.0))
"""The table's edges: name, world axis, side."""


def plan_slide(
    estimate_world: PoseEstimate,
    *,
    table_extent: TableExtent,
    scene_points_world: np.ndarray,
    table_plane_world: tuple[np.ndarray, float] | None = None,
    config: SlidePlannerConfig | None = None,
) -> SlidePlan | SlideRefusal:
    """The shortest slide towards a table edge that leaves every pose sample overhanging it.

    For each edge: the drag along its outward normal long enough that every sample's bbox
    footprint reaches ``overhang`` past it (asking ``slip`` more, as far as every sample's
    centre stays ``centre_margin`` inside); a contact on every sample's top; the footprints'
    swept band clear of other objects' observed points; the hand straight down reachable at
    the start and the end (closed-form IK). The overhang is measured at the footprint's
    farthest point: a box turned 45 deg to the edge overhangs by a corner, which a face
    grasp may not fit (checking the grasp templates at the slid poses would say).

    Args:
        estimate_world: the object's pose estimate, world frame: its fused pose and every
            sample count, its size is the bbox's.
        table_extent: the table's edges (``grasping.support.TableExtent``).
        scene_points_world: (N, 3) observed points of everything but the object, world.
        table_plane_world: (n, d) the table plane (None: z = 0 is the table top).
        config: the margins.
    """
    cfg = config or SlidePlannerConfig()
    if estimate_world.frame != "world":
        raise ValueError(f"plan_slide needs a world-frame estimate, got {estimate_world.frame}")
    fused = np.asarray(estimate_world.T_world_obj, dtype=float)
    T = np.concatenate([fused[None], np.asarray(estimate_world.samples_T_world_obj, float)])
    T = T[np.all(np.isfinite(T), axis=(1, 2))]
    size = np.asarray(estimate_world.size, dtype=float)
    if not np.all(np.isfinite(fused)) or size.shape != (3,) or not np.all(size > 0):
        raise ValueError("plan_slide needs a finite fused pose and a positive (3,) size")
    signs = np.array([[i >> k & 1 for k in range(3)] for i in range(8)]) - 0.5
    corners = np.einsum("mij,kj->mki", T[:, :3, :3], signs * size) + T[:, None, :3, 3]
    top = float(corners[0, :, 2].max())  # the fused pose's: the press finds the real one
    normal, offset = (
        (np.array([0.0, 0.0, 1.0]), 0.0)
        if table_plane_world is None
        else (np.asarray(table_plane_world[0], float), float(table_plane_world[1]))
    )
    scale = float(np.linalg.norm(normal))
    points = np.asarray(scene_points_world, dtype=float).reshape(-1, 3)
    points = points[(points @ normal + offset) / scale > cfg.min_height]
    why, best = [], None
    for name, axis, side in _EDGES:
        n = np.zeros(3)
        n[axis] = side
        lateral = np.array([-n[1], n[0], 0.0])
        edge = side * (table_extent.x if axis == 0 else table_extent.y)[side > 0]
        along = corners @ n  # (M, 8)
        lead, centre = along.max(axis=1), T[:, :3, 3] @ n
        need = float(np.max(edge + cfg.overhang - lead))
        room = float(np.min(edge - cfg.centre_margin - centre))
        if need <= 0:
            why.append(f"{name}: already {cfg.overhang * 1e2:.0f} cm past it")
            continue
        if room < need:
            why.append(
                f"{name}: its centre would go within {cfg.centre_margin * 1e2:.0f} cm of the "
                f"edge before it reaches {cfg.overhang * 1e2:.0f} cm past it"
            )
            continue
        distance = min(need * (1.0 + cfg.slip), room)
        contact = _contact(fused, corners, n, lateral, cfg)
        if contact is None:
            why.append(f"{name}: no point of its top is under the fingertips in every sample")
            continue
        contact = np.array([contact[0], contact[1], top])
        if contact @ n + distance > edge - cfg.contact_margin:
            why.append(f"{name}: the fingertips would press past the edge")
            continue
        lat = corners @ lateral
        lo, hi = lat.min() - cfg.clearance, lat.max() + cfg.clearance
        # Ahead of the object only: what lies beside or under it now is never met (and
        # its own unsegmented edge pixels are there).
        start, end = lead.max() + _OWN_EDGE, lead.max() + distance + cfg.clearance
        pa, pl = points @ n, points @ lateral
        blocked = int(np.sum((pl >= lo) & (pl <= hi) & (pa >= start) & (pa <= end)))
        if blocked >= cfg.min_points:
            why.append(f"{name}: {blocked} observed points of other objects in the way")
            continue
        plan = SlidePlan(contact, n, distance)
        if not _reachable(plan):
            why.append(f"{name}: the hand cannot press there straight down")
            continue
        if best is None or distance < best.distance:
            best = plan
    return best if best is not None else SlideRefusal("no slide: " + "; ".join(why))


HAND_YAWS = 0.25 * np.pi * np.arange(8)
"""Yaws of the hand straight down that a slide may press with (the closed fingertips press
alike at any), rad, about the drag's heading."""


def _reachable(plan: SlidePlan) -> bool:
    """Whether the hand straight down, at one of ``HAND_YAWS``, reaches six points along the
    drag, the ends included (the executor solves every centimetre)."""
    tips = plan.contact_world + np.linspace(0.0, plan.distance, 6)[:, None] * plan.direction_world
    heading = float(np.arctan2(plan.direction_world[1], plan.direction_world[0]))
    for yaw in heading + HAND_YAWS:
        R = DOWN @ rot_z(yaw)
        goals = np.stack([make_T(R, tip + [0.0, 0.0, FINGERTIP_DEPTH]) for tip in tips])
        if panda_ik.solve(goals, _READY_Q)[1].all():
            return True
    return False


def _contact(fused, corners, n, lateral, cfg) -> np.ndarray | None:
    """(2,) xy of a press point inside every sample's top footprint by ``contact_margin``:
    the fused centre moved back along -n as far as ``press_behind`` allows."""
    for back in np.linspace(cfg.press_behind, 0.0, 7):
        point = fused[:3, 3] - back * n
        if all(_inside(point, c, cfg.contact_margin) for c in corners):
            return point[:2]
    return None


def _inside(point: np.ndarray, corners: np.ndarray, margin: float) -> bool:
    """Whether ``point``'s xy lies inside the xy hull of ``corners`` (8, 3) by ``margin``."""
    hull = ConvexHull(corners[:, :2], qhull_options="QJ")
    return bool(np.all(hull.equations[:, :2] @ point[:2] + hull.equations[:, 2] <= -margin))
