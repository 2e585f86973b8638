"""Canonical grasp templates per category, in the canonical object frame, scaled by size.

A template is a grasp pose ``T_obj_grasp`` in the grasp frame of ``grasping.gripper`` (z
approach, y closing), the width the fingers close across, the opening they start from, the
depth of the grasp point past the object's first surface along the approach, and a prior
in (0, 1] for how well that kind of grasp holds once lifted (a mug hung from its handle
swings about the pinch axis; a rim pinch does not).

- mug: rim pinch (approach down, closing radial, one finger inside the wall) on a ring
  around the body, and the handle pinched across its width from outside;
- bowl: rim pinch on a ring;
- bottle: around the body (a ring of horizontal approaches) and the cap
  from the top (a ring of closing directions);
- can: around the body and from the top, like the bottle;
- box: across every pair of faces that fits the gripper, from each face (top and side for
  any way the box rests).

Every template is then copied through the category's symmetry (the box's 4-element group,
the can's flip) and with the fingers swapped (180 deg about the approach, a different
wrist angle for the same grasp), and kept only if it closes on the category's shape prior
at the nominal pose; the contacts found there are what the scoring expects later.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from grasping import shapes
from grasping.contact import check_closure
from grasping.frames import grasp_rotation, make_T, rot_z
from grasping.gripper import MAX_OPENING
from grasping.shapes import ShapePrior
from perception.symmetry import Symmetry

RING_STEP = np.deg2rad(15.0)
"""Angular spacing of template rings about a symmetry axis, radians."""
MAX_WIDTH = 0.075
"""Widest object span a template may close across, metres: the 8 cm opening less 2.5 mm
of clearance on each side (the robustness score tells how much pose error that leaves)."""
SIDE_CLEARANCE = 0.015
"""Opening beyond the expected width, per side, metres (room for pose errors)."""
RIM_DEPTH = 0.02
"""How far below a rim its pinch grasps, metres."""
TOP_DEPTH = 0.015
"""How far below a top face or a can's lid the top grasps reach, metres."""


@dataclass(frozen=True)
class GraspTemplates:
    """G grasp templates of one object, canonical object frame, metres."""

    T_obj_grasp: np.ndarray
    """(G, 4, 4) grasp poses."""
    width: np.ndarray
    """(G,) span of the object between the fingers at the nominal pose."""
    opening: np.ndarray
    """(G,) finger opening before closing."""
    depth: np.ndarray
    """(G,) distance of the grasp origin past the object's first surface along the approach."""
    prior: np.ndarray
    """(G,) how well this kind of grasp holds, in (0, 1]."""
    contact_lo: np.ndarray
    """(G,) grasp-frame y of the right finger's expected contact."""
    contact_hi: np.ndarray
    """(G,) grasp-frame y of the left finger's expected contact."""
    name: tuple[str, ...]
    """(G,) kind of each template, e.g. 'rim', 'handle', 'side', 'top', 'box_z_across_y'."""

    def __len__(self) -> int:
        return len(self.width)


@dataclass
class _Raw:
    T: list
    width: list
    depth: list
    prior: list
    name: list

    def add(self, T: np.ndarray, width: float, depth: float, prior: float, name: str) -> None:
        self.T.append(T)
        self.width.append(width)
        self.depth.append(depth)
        self.prior.append(prior)
        self.name.append(name)


def _ring(step: float, stop: float = 2 * np.pi) -> np.ndarray:
    return np.arange(0.0, stop - 1e-9, step)


def _side_ring(raw: _Raw, *, radius: float, z: float, step: float, name: str) -> None:
    """Approach horizontally towards the z axis from a ring of azimuths, closing tangential
    (the fingers span the diameter). No tilted approaches: tilting the hand towards a body
    that reaches above the grasp puts the hand's lower edge into it."""
    for azimuth in _ring(step):
        radial = np.array([np.cos(azimuth), np.sin(azimuth), 0.0])
        tangent = np.array([-np.sin(azimuth), np.cos(azimuth), 0.0])
        R = grasp_rotation(approach=-radial, closing=tangent)
        raw.add(make_T(R, np.array([0.0, 0.0, z])), 2 * radius, radius, 1.0, name)


def _top_ring(raw: _Raw, *, width: float, z: float, step: float, name: str) -> None:
    """Approach straight down onto the z axis; closing directions on a half ring (the
    finger swap adds the other half)."""
    for angle in _ring(step, np.pi):
        closing = np.array([np.cos(angle), np.sin(angle), 0.0])
        R = grasp_rotation(approach=np.array([0.0, 0.0, -1.0]), closing=closing)
        raw.add(make_T(R, np.array([0.0, 0.0, z])), width, TOP_DEPTH, 1.0, name)


def _rim_ring(
    raw: _Raw, *, wall_radius: float, z: float, wall: float, step: float, skip_half_angle: float
) -> None:
    """Approach down onto the rim wall from a ring of azimuths, closing radial. Azimuths
    within ``skip_half_angle`` of +x are left out (where a mug's handle is)."""
    for azimuth in _ring(step):
        if min(azimuth, 2 * np.pi - azimuth) < skip_half_angle:
            continue
        radial = np.array([np.cos(azimuth), np.sin(azimuth), 0.0])
        R = grasp_rotation(approach=np.array([0.0, 0.0, -1.0]), closing=radial)
        origin = wall_radius * radial + np.array([0.0, 0.0, z])
        raw.add(make_T(R, origin), wall, RIM_DEPTH, 1.0, "rim")


def _mug(raw: _Raw, size: np.ndarray, step: float) -> None:
    sx, sy, sz = size
    r_top = 0.5 * sy
    axis_x = r_top - 0.5 * sx
    centre = np.array([axis_x, 0.0, 0.0])
    start = len(raw.T)
    _rim_ring(
        raw,
        wall_radius=r_top - 0.5 * shapes.MUG_WALL,
        z=0.5 * sz - RIM_DEPTH,
        wall=shapes.MUG_WALL,
        step=step,
        skip_half_angle=np.deg2rad(40.0),
    )
    for i in range(start, len(raw.T)):
        raw.T[i][:3, 3] += centre
    # Handle: pinched across its width (y), approached from outside along -x, level or
    # from 45 deg above; a handle hold swings, hence the lower prior.
    z_mid = 0.5 * (shapes.MUG_HANDLE_BOTTOM + sz - shapes.MUG_HANDLE_GAP_TOP) - 0.5 * sz
    bar_x = 0.5 * sx - 0.5 * shapes.MUG_HANDLE_THICKNESS
    for elevation in (0.0, np.pi / 4):
        approach = np.array([-np.cos(elevation), 0.0, -np.sin(elevation)])
        R = grasp_rotation(approach=approach, closing=np.array([0.0, 1.0, 0.0]))
        raw.add(
            make_T(R, np.array([bar_x, 0.0, z_mid])),
            shapes.MUG_HANDLE_WIDTH,
            0.5 * shapes.MUG_HANDLE_THICKNESS,
            0.5,
            "handle",
        )


def _box(raw: _Raw, size: np.ndarray) -> None:
    axes = "xyz"
    for a in range(3):
        for c in range(3):
            if c == a or size[c] > MAX_WIDTH:
                continue
            depth = min(TOP_DEPTH, 0.5 * size[a])
            approach, closing = -np.eye(3)[a], np.eye(3)[c]
            origin = (0.5 * size[a] - depth) * np.eye(3)[a]
            R = grasp_rotation(approach=approach, closing=closing)
            raw.add(make_T(R, origin), size[c], depth, 1.0, f"box_{axes[a]}_across_{axes[c]}")


def _raw_templates(category: str, size: np.ndarray, step: float) -> _Raw:
    raw = _Raw([], [], [], [], [])
    sx, _, sz = size
    if category == "mug":
        _mug(raw, size, step)
    elif category == "bowl":
        _rim_ring(
            raw,
            wall_radius=0.5 * sx - 0.5 * shapes.BOWL_WALL,
            z=0.5 * sz - RIM_DEPTH,
            wall=shapes.BOWL_WALL,
            step=step,
            skip_half_angle=0.0,
        )
    elif category == "bottle":
        _side_ring(raw, radius=0.5 * sx, z=-0.2 * sz, step=step, name="side")
        cap = 2 * shapes.BOTTLE_CAP_RADIUS
        _top_ring(
            raw, width=cap, z=0.5 * sz - 0.5 * shapes.BOTTLE_CAP_HEIGHT, step=step, name="top"
        )
    elif category == "can":
        _side_ring(raw, radius=0.5 * sx, z=0.0, step=step, name="side")
        _top_ring(raw, width=sx, z=0.5 * sz - TOP_DEPTH, step=step, name="top")
    elif category == "box":
        _box(raw, size)
    else:
        raise ValueError(f"no grasp templates for category {category!r}")
    return raw


def _symmetry_copies(symmetry: Symmetry) -> np.ndarray:
    """(S, 3, 3) rotations a template is copied through: the finite group, or the flip of a
    continuous axis (the rings already cover the rotations about the axis)."""
    if symmetry.kind == "axis":
        if not symmetry.flip:
            return np.eye(3)[None]
        a = np.asarray(symmetry.flip_axis)
        flip = 2 * np.outer(a, a) - np.eye(3)
        return np.stack([np.eye(3), flip])
    return symmetry.rotation_matrices()


def make_templates(
    *, category: str, size: np.ndarray, symmetry: Symmetry, ring_step: float = RING_STEP
) -> GraspTemplates:
    """The grasp templates of one object.

    Args:
        category: category name ('mug', 'bowl', 'bottle', 'can', 'box').
        size: (3,) bbox extents of the canonical frame, metres (the estimated size).
        symmetry: the category's symmetry; templates are copied through it.
        ring_step: angular spacing of template rings, radians.
    Returns:
        The G templates that close on the category's shape prior at this size; G may be 0
        (an object too wide for the gripper everywhere).
    """
    size = np.asarray(size, dtype=float)
    raw = _raw_templates(category, size, ring_step)
    if not raw.T:
        return _empty()
    T = np.stack(raw.T)
    keep = np.asarray(raw.width) <= MAX_WIDTH
    arrays = [np.asarray(v, dtype=float)[keep] for v in (raw.width, raw.depth, raw.prior)]
    names = [n for n, k in zip(raw.name, keep) if k]
    T = T[keep]
    copies = _symmetry_copies(symmetry)
    swap = make_T(rot_z(np.pi), np.zeros(3))
    S_obj = make_T(copies, np.zeros(3))
    T_all = np.concatenate([S_obj[:, None] @ T[None], S_obj[:, None] @ T[None] @ swap])
    T_all = T_all.reshape(-1, 4, 4)
    reps = 2 * len(copies)
    width, depth, prior = (np.tile(v, reps) for v in arrays)
    names = names * reps
    T_all, unique = _unique_poses(T_all)
    width, depth, prior = width[unique], depth[unique], prior[unique]
    names = [names[i] for i in unique]
    opening = np.minimum(width + 2 * SIDE_CLEARANCE, MAX_OPENING)
    closure = check_closure(T_obj_grasp=T_all, opening=opening, shape=ShapePrior(category, size))
    ok = closure.closes
    return GraspTemplates(
        T_obj_grasp=T_all[ok],
        width=width[ok],
        opening=opening[ok],
        depth=depth[ok],
        prior=prior[ok],
        contact_lo=closure.contact_lo[ok],
        contact_hi=closure.contact_hi[ok],
        name=tuple(n for n, k in zip(names, ok) if k),
    )


def _unique_poses(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop exact duplicates (a symmetry copy that lands on another template)."""
    keys = np.round(T[:, :3, :].reshape(len(T), -1), 6)
    _, index = np.unique(keys, axis=0, return_index=True)
    index = np.sort(index)
    return T[index], index


def _empty() -> GraspTemplates:
    z = np.zeros(0)
    return GraspTemplates(np.zeros((0, 4, 4)), z, z, z, z, z, z, ())
