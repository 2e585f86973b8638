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

OVERHANG = 0.035
"""How far a flat object must reach past the table's edge for a grasp across its thin side,
metres: an edge pinch (``grasping.templates``) approached from beside the table, turned
towards the robot, needs its pads' 2.2 cm and the plane's tolerance; the pick at 0.6 m
edges measured 6 cm for a grasp along the edge (its 6.4 cm wide hand body below the
table's plane must clear the edge), whose overhang left most boxes too short to slide."""
HEADINGS = np.deg2rad([0.0, 25.0, 45.0, 60.0])
"""Angles between a drag and its edge's outward normal, turned towards the robot's base, rad:
a box slid on the slant ends nearer the arm, whose grasp of the overhang then is in reach."""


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
    centre_margin: float = 0.015
    """Every sample's centre stays this far inside the edge even without slip, metres."""
    headings: tuple[float, ...] = tuple(HEADINGS)
    """Angles of the drags tried per edge, from its outward normal towards the base, rad."""
    reach_radius: float = 0.68
    """The shortest drag whose overhang ends within this of the base (horizontally: the
    leading corner nearest it) is chosen, else the one ending nearest, metres: farther
    out, the hand beyond the edge is past the arm's reach (measured with the planners on
    20 x 12 x 3 cm boxes at 0.45 m edges)."""
    min_end_x: float = 0.25
    """The object's centre ends at least this far in front of the base, metres: beside it
    the arm would reach back past its own shoulder."""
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


_LEAD_BAND = 0.01
"""Footprint corners this close to the farthest one past the edge lead with it, metres."""
_OWN_EDGE = 0.02
"""Points this close ahead of the object's leading edge are taken for its own, metres."""
_READY_Q = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
"""The arm raised above the table (IK solves near it), rad."""
_EDGES = (("+y", 1, 1.0), ("-y", 1, -1.0), ("+x", 0, 1.0))
"""The table's edges: name, world axis, side (not -x: the robot stands at it)."""


def plan_slide(
    estimate_world: PoseEstimate,
    *,
    table_extent: TableExtent,
    scene_points_world: np.ndarray,
    table_plane_world: tuple[np.ndarray, float] | None = None,
    config: SlidePlannerConfig | None = None,
) -> SlidePlan | SlideRefusal:
    """The shortest slide towards a table edge that leaves every pose sample overhanging it
    within the arm's reach.

    For each edge and each of ``headings`` (the drag turned from the edge's outward normal
    towards the base): the drag long enough that every sample's bbox footprint reaches
    ``overhang`` past the edge (asking ``slip`` more, as far as every sample's centre stays
    ``centre_margin`` inside it and the fused centre ``centre_margin`` inside the other
    edges); a contact on every sample's top; the footprints' swept band clear of other
    objects' observed points; the hand straight down reachable along the drag
    (closed-form IK), the object ending ``min_end_x`` in front of the base. Of those, the
    shortest whose overhang ends within ``reach_radius`` of the base (the arm's grasp of it
    is then in reach), else the one that ends nearest it. The overhang is measured at
    the footprint's farthest point: a box turned to the edge overhangs by a corner, which
    an edge pinch takes.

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
    why, found = [], []
    for name, axis, side in _EDGES:
        n = np.zeros(3)
        n[axis] = side
        edge = side * (table_extent.x if axis == 0 else table_extent.y)[side > 0]
        lead, centre = (corners @ n).max(axis=1), T[:, :3, 3] @ n
        need = float(np.max(edge + cfg.overhang - lead))
        room = float(np.min(edge - cfg.centre_margin - centre))
        if need <= 0:
            why.append(f"{name}: already {cfg.overhang * 1e2:.1f} cm past it")
            continue
        if room < need:
            why.append(
                f"{name}: its centre would go within {cfg.centre_margin * 1e2:.1f} cm of the "
                f"edge before it reaches {cfg.overhang * 1e2:.1f} cm past it"
            )
            continue
        # The drag's component along n covers the need; the slant adds the rest.
        towards_base = np.array([-n[1], n[0], 0.0])
        if towards_base @ -fused[:3, 3] < 0:
            towards_base = -towards_base
        tried = []
        for heading in cfg.headings:
            d = np.cos(heading) * n + np.sin(heading) * towards_base
            plan, reason = _drag(fused, corners, d, n, edge, need, room, top, points, cfg)
            end = None if plan is None else fused[:3, 3] + plan.distance * d
            if plan is not None and not _on_table(end, table_extent, cfg):
                plan, reason = None, "its centre would leave the table beside the edge"
            if plan is not None and end[0] < cfg.min_end_x:
                plan, reason = None, "it would end beside the robot's base"
            if plan is not None and not _reachable(plan):
                plan, reason = None, "the hand cannot press there straight down"
            if plan is None:
                tried.append(reason)
                continue
            found.append((plan, n))
        if tried and len(tried) == len(cfg.headings):
            why.append(f"{name}: " + "; ".join(dict.fromkeys(tried)))
    if not found:
        return SlideRefusal("no slide: " + "; ".join(why))

    def key(option: tuple[SlidePlan, np.ndarray]) -> tuple[float, float]:
        # The fused footprint's corners that lead past the edge, after the drag: the
        # grasp of the overhang takes the one nearest the base.
        plan, n = option
        end = corners[0] + plan.distance * plan.direction_world
        leading = end[end @ n >= (end @ n).max() - _LEAD_BAND]
        beyond = float(np.linalg.norm(leading[:, :2], axis=1).min()) - cfg.reach_radius
        return round(max(beyond, 0.0), 6), plan.distance

    return min(found, key=key)[0]


def _drag(fused, corners, d, n, edge, need, room, top, points, cfg):
    """The drag along ``d`` (unit, horizontal) whose component along the edge's normal
    ``n`` covers ``need`` (``room`` at most), its contact and its swept band; (plan, None)
    or (None, why not)."""
    along_n = float(d @ n)
    distance = min(need * (1.0 + cfg.slip), room) / along_n
    lateral = np.array([-d[1], d[0], 0.0])
    contact = _contact(fused, corners, d, lateral, cfg)
    if contact is None:
        return None, "no point of its top is under the fingertips in every sample"
    contact = np.array([contact[0], contact[1], top])
    if contact @ n + distance * along_n > edge - cfg.contact_margin:
        return None, "the fingertips would press past the edge"
    lat, lead = corners @ lateral, (corners @ d).max()
    lo, hi = lat.min() - cfg.clearance, lat.max() + cfg.clearance
    # Ahead of the object only: what lies beside or under it now is never met (and its
    # own unsegmented edge pixels are there).
    start, end = lead + _OWN_EDGE, lead + distance + cfg.clearance
    pa, pl = points @ d, points @ lateral
    blocked = int(np.sum((pl >= lo) & (pl <= hi) & (pa >= start) & (pa <= end)))
    if blocked >= cfg.min_points:
        return None, f"{blocked} observed points of other objects in the way"
    return SlidePlan(contact, d, distance), None


def _on_table(centre: np.ndarray, extent: TableExtent, cfg: SlidePlannerConfig) -> bool:
    """Whether the slid centre lies ``centre_margin`` inside every edge but the one it is
    slid to (that one the drag's own bound keeps)."""
    m = cfg.centre_margin - 1e-9
    x, y = float(centre[0]), float(centre[1])
    inside_x = extent.x[0] + m <= x <= extent.x[1] - m
    inside_y = extent.y[0] + m <= y <= extent.y[1] - m
    return inside_x and inside_y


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
