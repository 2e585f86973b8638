"""Candidate grasp frames of the model-free planner, sampled on one object's observed points.

Two families, both ending in a grasp frame (origin c, rotation R with z the approach and y
the closing direction, ``grasping.gripper``) and an *anchor*: the stretch of the closing
line, in grasp-frame y, that the grasp is built around.

- ``pair_frames`` (both contacts seen, Dex-Net style, pairs from ``antipodal_pairs``): a
  seed point and an observed point within the opening, the line between them inside the
  friction cone about the seed's inward normal ray and about the other's normal. The
  closing axis is that line; approaches are sampled on a ring perpendicular to it; the
  anchor is the pair (its two ends are the contacts).
- ``surface_frames`` (the far contact may be unseen, GPD style): frames at a seed point
  from its normal and curvature axis: approaches into the surface (the inward normal
  tilted about the curvature axis, straight down, the inward normal laid horizontal; those
  within 60 deg of the normal) with a half-turn of closing directions about each, starting
  from GPD's (across the curvature axis); and closing along the normal with a ring of
  approaches about it. The anchor is the seed; the closing extent around it comes from the
  points (``grasping.closing_region``).

Every frame is repeated at a few depths: the anchor sits ``depth`` behind the grasp origin
(towards the palm), so deeper grasps put more of the pads on the object.

Shapes: N points, S seeds, F frames. World frame, metres.
"""

from __future__ import annotations

import numpy as np

from geometry.rigid import make_T
from grasping.antipodal_rules import AntipodalConfig
from grasping.cloud import SurfacePoints
from grasping.gripper import FINGER_HALF_WIDTH, FINGER_THICKNESS, FINGER_Z, MAX_OPENING
from grasping.templates import MAX_WIDTH


def farthest_points(points: np.ndarray, count: int, start: int = 0) -> np.ndarray:
    """(min(count, N),) indices of a greedy farthest-point sample of ``points`` (N, 3),
    beginning at index ``start``: seeds spread evenly over the object."""
    count = min(count, len(points))
    chosen = np.empty(count, dtype=int)
    distance = np.full(len(points), np.inf)
    chosen[0] = start
    for i in range(1, count):
        distance = np.minimum(distance, np.linalg.norm(points - points[chosen[i - 1]], axis=1))
        chosen[i] = int(np.argmax(distance))
    return chosen


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _perpendicular(v: np.ndarray, hint: np.ndarray) -> np.ndarray:
    """(..., 3) unit vectors perpendicular to unit ``v`` (..., 3), as close to ``hint`` (3,)
    as possible (another axis where ``hint`` is parallel to ``v``)."""
    p = hint - np.sum(v * hint, axis=-1, keepdims=True) * v
    other = np.where(np.abs(v[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    q = other - np.sum(v * other, axis=-1, keepdims=True) * v
    small = np.linalg.norm(p, axis=-1, keepdims=True) < 1e-3
    return _unit(np.where(small, q, p))


def _frames(
    origin: np.ndarray, approach: np.ndarray, closing: np.ndarray, depths: tuple[float, ...]
) -> np.ndarray:
    """(F * D, 4, 4) frames with z = ``approach``, y = ``closing`` (both (F, 3), unit and
    perpendicular), the anchor point ``origin`` (F, 3) ``depth`` behind each frame's origin."""
    x = np.cross(closing, approach)
    R = np.stack([x, closing, approach], axis=-1)
    d = np.asarray(depths, dtype=float)
    t = origin[:, None] + d[None, :, None] * approach[:, None]
    return make_T(np.repeat(R, len(d), axis=0), t.reshape(-1, 3))


def antipodal_pairs(
    surface: SurfacePoints, seeds: np.ndarray, *, cos_cone: float, max_width: float
) -> tuple[np.ndarray, np.ndarray]:
    """Antipodal pairs (p, q) from ``seeds`` (S,) indices, both contacts observed.

    q lies 2 mm to ``max_width`` from p, and the unit line d = (q - p) / |q - p| lies
    inside both friction cones: -n_p . d >= ``cos_cone`` (q is inside the cone about p's
    inward normal ray) and n_q . d >= ``cos_cone``. Of several such q, the one whose worse
    cone angle is smallest. On a single view of a convex object both ends lie near the
    silhouette (the opposite point of anything facing the camera is hidden).

    Returns:
        seed (P,) and partner (P,) indices into the surface points.
    """
    points = surface.points.astype(np.float32)
    normals = surface.normals.astype(np.float32)
    v = points[None] - points[seeds, None]
    dist = np.linalg.norm(v, axis=2)
    d = v / np.maximum(dist[..., None], 1e-9)
    cos_p = -np.einsum("snk,sk->sn", d, normals[seeds])
    cos_q = np.einsum("snk,nk->sn", d, normals)
    worse = np.minimum(cos_p, cos_q)
    ok = (dist >= 0.002) & (dist <= max_width) & (worse >= cos_cone)
    rows = np.flatnonzero(ok.any(axis=1))
    partner = np.argmax(np.where(ok, worse, -np.inf), axis=1)[rows]
    return seeds[rows], partner


def pair_frames(
    surface: SurfacePoints,
    pairs: tuple[np.ndarray, np.ndarray],
    *,
    approach_step: float,
    depths: tuple[float, ...],
    down: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frames on antipodal ``pairs`` (seed (P,), partner (P,) indices): closing along the
    pair's line, approaches on a ring of ``approach_step`` (rad) about it, starting from
    ``down`` (3,) made perpendicular to it.

    Returns:
        T_world_frame (F, 4, 4), anchor (F, 2) grasp-frame y of the two contacts, seed
        index (F,) into the surface points.
    """
    seed, partner = pairs
    if len(seed) == 0:
        return np.zeros((0, 4, 4)), np.zeros((0, 2)), np.zeros(0, dtype=int)
    p, q = surface.points[seed], surface.points[partner]
    width = np.linalg.norm(q - p, axis=1)
    line = (q - p) / width[:, None]
    mid = 0.5 * (p + q)
    u1 = _perpendicular(line, down)
    u2 = np.cross(line, u1)
    angles = np.arange(0.0, 2 * np.pi - 1e-9, approach_step)
    approach = np.cos(angles)[None, :, None] * u1[:, None]
    approach = approach + np.sin(angles)[None, :, None] * u2[:, None]
    count = len(angles)
    T = _frames(
        np.repeat(mid, count, axis=0),
        approach.reshape(-1, 3),
        np.repeat(line, count, axis=0),
        depths,
    )
    reps = count * len(depths)
    half = np.repeat(0.5 * width, reps)
    return T, np.stack([-half, half], axis=1), np.repeat(seed, reps)


def surface_frames(
    surface: SurfacePoints,
    seeds: np.ndarray,
    *,
    tilts: tuple[float, ...],
    closing_step: float,
    approach_step: float,
    depths: tuple[float, ...],
    down: np.ndarray,
    min_facing: float = 0.5,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """GPD-style frames at ``seeds`` (S,) indices (see the module docstring), of two kinds:

    - into the surface: approaches -n rotated about the curvature axis by each of ``tilts``
      (rad), ``down`` (3,), and -n laid horizontal (perpendicular to ``down``), kept where
      they meet the surface within acos(``min_facing``) of its normal, near-duplicates
      (within ~10 deg) dropped; closing directions a half-turn in ``closing_step`` (rad)
      about each, from the direction across the curvature axis;
    - along the normal: closing along n, approaches on a ring of ``approach_step`` (rad)
      about it from ``down``: a wall pinched across its thickness (a rim from above) or a
      seen face and the unseen one opposite it.

    Returns:
        T_world_frame (F, 4, 4), anchor (F, 2) (zeros: the seed), seed index (F,).
    """
    origin, approach, closing, seed_of = [], [], [], []
    phis = np.arange(0.0, np.pi - 1e-9, closing_step)
    ring = np.arange(0.0, 2 * np.pi - 1e-9, approach_step)
    for s in seeds:
        p, n, e = surface.points[s], surface.normals[s], surface.axes[s]
        b = np.cross(e, n)
        options = [-(np.cos(a) * n + np.sin(a) * b) for a in tilts]
        options.append(down)
        level = -n - (-n @ down) * down
        if np.linalg.norm(level) > 0.3:
            options.append(_unit(level))
        kept: list[np.ndarray] = []
        for a in options:
            if a @ n <= -min_facing and all(a @ k < 0.985 for k in kept):
                kept.append(a)
        for a in kept:
            x0 = _perpendicular(a, e)
            y0 = np.cross(a, x0)
            origin.append(np.repeat(p[None], len(phis), axis=0))
            approach.append(np.repeat(a[None], len(phis), axis=0))
            closing.append(np.cos(phis)[:, None] * y0 + np.sin(phis)[:, None] * x0)
            seed_of.append(np.full(len(phis), s))
        u1 = _perpendicular(n, down)
        u2 = np.cross(n, u1)
        origin.append(np.repeat(p[None], len(ring), axis=0))
        approach.append(np.cos(ring)[:, None] * u1 + np.sin(ring)[:, None] * u2)
        closing.append(np.repeat(n[None], len(ring), axis=0))
        seed_of.append(np.full(len(ring), s))
    if not origin:
        return np.zeros((0, 4, 4)), np.zeros((0, 2)), np.zeros(0, dtype=int)
    T = _frames(np.concatenate(origin), np.concatenate(approach), np.concatenate(closing), depths)
    seed_index = np.repeat(np.concatenate(seed_of), len(depths))
    return T, np.zeros((len(T), 2)), seed_index


def lift_off_table(
    T: np.ndarray, plane: tuple[np.ndarray, float], clearance: float = 0.012
) -> np.ndarray:
    """Frames (F, 4, 4) moved back along their approach until the open fingertips are
    ``clearance`` (metres) above the table plane, GPD's "push in until contact" the other way
    round: a grasp of a low object gets as deep as the table lets it (or loses its anchor)."""
    normal, offset = plane
    tips = np.array(
        [
            [sx * FINGER_HALF_WIDTH, sy * (0.5 * MAX_OPENING + FINGER_THICKNESS), FINGER_Z[1]]
            for sx in (-1, 1)
            for sy in (-1, 1)
        ]
    )
    heights = np.einsum("fij,kj->fki", T[:, :3, :3], tips) @ normal
    lowest = heights.min(axis=1) + T[:, :3, 3] @ normal + offset
    down = -(T[:, :3, 2] @ normal)
    lift = np.where(
        (lowest < clearance) & (down > 0.1), (clearance - lowest) / np.maximum(down, 0.1), 0.0
    )
    T = T.copy()
    T[:, :3, 3] -= lift[:, None] * T[:, :3, 2]
    return T


def sample_frames(
    surface: SurfacePoints,
    *,
    plane: tuple[np.ndarray, float],
    viewpoint: np.ndarray | None,
    config: AntipodalConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """Every candidate frame of one object: pair frames on the best-spread ``num_pairs``
    antipodal pairs found from ``num_pair_seeds`` farthest-point seeds, and surface frames at
    ``num_seeds`` farthest-point seeds on flat enough points (both from the highest point);
    approaches pointing up (``max_upward`` along the ``plane``'s unit normal) or, with a
    ``viewpoint`` (3,), coming from the side the camera did not see (``hidden_side``)
    dropped; the rest lifted off the table (``lift_off_table``).

    Returns:
        T_world_frame (F, 4, 4), anchor (F, 2).
    """
    ap = config
    up = plane[0]
    flat = np.flatnonzero(surface.flatness >= 0.3)
    pool = flat if len(flat) >= ap.num_seeds else np.arange(len(surface))
    top = int(np.argmax(surface.points[pool] @ up))
    seeds = pool[farthest_points(surface.points[pool], ap.num_seeds, start=top)]
    pair_seeds = farthest_points(
        surface.points, ap.num_pair_seeds, start=int(np.argmax(surface.points @ up))
    )
    seed, partner = antipodal_pairs(surface, pair_seeds, cos_cone=ap.cos_cone, max_width=MAX_WIDTH)
    if len(seed) > ap.num_pairs:
        mid = 0.5 * (surface.points[seed] + surface.points[partner])
        spread = farthest_points(mid, ap.num_pairs)
        seed, partner = seed[spread], partner[spread]
    T_pair, anchor_pair, _ = pair_frames(
        surface, (seed, partner), approach_step=ap.approach_step, depths=ap.depths, down=-up
    )
    T_surf, anchor_surf, _ = surface_frames(
        surface,
        seeds,
        tilts=ap.tilts,
        closing_step=ap.closing_step,
        approach_step=ap.approach_step,
        depths=ap.depths,
        down=-up,
    )
    T = np.concatenate([T_pair, T_surf])
    anchor = np.concatenate([anchor_pair, anchor_surf])
    keep = T[:, :3, 2] @ up <= ap.max_upward
    if viewpoint is not None:
        sight = T[:, :3, 3] - viewpoint
        sight /= np.linalg.norm(sight, axis=1, keepdims=True)
        keep &= np.sum(T[:, :3, 2] * sight, axis=1) >= ap.hidden_side
    return lift_off_table(T[keep], plane), anchor[keep]
