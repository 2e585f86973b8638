"""Canonical grasp templates per category, in the canonical object frame, from the shape prior.

A template is a grasp pose ``T_obj_grasp`` in the grasp frame of ``grasping.gripper`` (z
approach, y closing), the width the fingers close across, the opening they start from, the
depth of the grasp point past the object's first surface along the approach, and a prior
in (0, 1] for how well that kind of grasp holds once lifted (a mug hung from its handle
swings about the pinch axis; a rim pinch does not).

Every radius a template needs at a height comes from the prior's radius profile (fitted to
the observed points where they were seen, ``grasping.shapes``), never from the bbox alone:

- mug: rim pinch (approach down, closing radial, one finger inside the wall) on a ring
  around the body, and the handle pinched across its width from outside;
- cup: rim pinch on a ring, and around the body at mid-height;
- bowl: rim pinch on a ring;
- bottle: around the body (a ring of horizontal approaches), around the neck (the
  narrowest level of its upper half) and the top from above (a ring of closing directions);
- can: around the body and from the top, like the bottle;
- box: across every pair of faces that fits the gripper, from each face (top and side for
  any way the box rests), and pinched across its thinnest axis from the azimuths between
  its faces (an edge or a corner between the pads).

A template whose span is wider than ``MAX_WIDTH`` is never proposed. Every other one is then
copied through the object's symmetry (the estimate's group: a box's 4 or 8 rotations, a
can's flip) and with the fingers swapped (180 deg about the approach, a different wrist
angle for the same grasp), and kept only if it closes on the shape prior at the nominal
pose; the contacts found there are what the scoring expects later.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from geometry.rigid import make_T, rot_z
from grasping.contact import check_closure
from grasping.frames import grasp_rotation
from grasping.gripper import FINGER_HALF_WIDTH, FINGER_Z, HAND_HALF_EXTENTS, MAX_OPENING
from grasping.shapes import ShapePrior
from perception.symmetry import Symmetry

RING_STEP = np.deg2rad(15.0)
"""Angular spacing of template rings about a symmetry axis, radians."""
WIDTH_CLEARANCE = 0.0025
"""Slack per side between the widest span a template closes across and the opening."""
MAX_WIDTH = MAX_OPENING - 2 * WIDTH_CLEARANCE
"""Widest object span a template may close across, metres (the robustness score tells how
much pose error the remaining slack leaves)."""
SIDE_CLEARANCE = 0.015
"""Opening beyond the expected width, per side, metres (room for pose errors)."""
RIM_DEPTH = 0.02
"""How far below a rim its pinch grasps, metres..."""
RIM_DEPTH_FRACTION = 0.3
"""...but no deeper than this fraction of the height (a shallow bowl's floor is near)."""
TOP_DEPTH = 0.015
"""How far below a top face or a can's lid the top grasps reach, metres."""
RIM_TILT_MIN = np.deg2rad(15.0)
"""Largest lean of a rim wall from the fingers' closing plane that a pinch holds well, rad
(a steeper one slides out from between fingers of friction 0.5 or less)."""
RIM_TILT_STEP = np.deg2rad(15.0)
"""Steps of the hand's tilt along a leaning rim wall, rad."""
NECK_MIN_STEP = 0.003
"""A neck ring is proposed only where the neck is this much narrower than the body ring."""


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
    too_wide: int = 0
    """Templates left out (before the symmetry copies) because their span is wider than
    ``MAX_WIDTH``."""

    def __len__(self) -> int:
        return len(self.width)

    def of_kinds(self, kinds: tuple[str, ...]) -> GraspTemplates:
        """The templates whose kind is one of ``kinds`` (all of them for an empty tuple)."""
        if not kinds:
            return self
        keep = np.array([n in kinds for n in self.name], dtype=bool)
        return GraspTemplates(
            T_obj_grasp=self.T_obj_grasp[keep],
            width=self.width[keep],
            opening=self.opening[keep],
            depth=self.depth[keep],
            prior=self.prior[keep],
            contact_lo=self.contact_lo[keep],
            contact_hi=self.contact_hi[keep],
            name=tuple(n for n, k in zip(self.name, keep) if k),
            too_wide=self.too_wide,
        )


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


def _side_ring(raw: _Raw, *, shape: ShapePrior, z: float, step: float, name: str) -> None:
    """Approach horizontally towards the body's axis from a ring of azimuths at height z,
    closing tangential: the fingers span the widest diameter their pads (+-1 cm about z)
    cover. No tilted approaches: tilting the hand towards a body that reaches above the
    grasp puts the hand's lower edge into it."""
    radius = shape.profile.max_between(z - FINGER_HALF_WIDTH, z + FINGER_HALF_WIDTH)
    centre = np.array([shape.axis_x, 0.0, z])
    for azimuth in _ring(step):
        radial = np.array([np.cos(azimuth), np.sin(azimuth), 0.0])
        tangent = np.array([-np.sin(azimuth), np.cos(azimuth), 0.0])
        R = grasp_rotation(approach=-radial, closing=tangent)
        raw.add(make_T(R, centre), 2 * radius, radius, 1.0, name)


def _top_ring(raw: _Raw, *, shape: ShapePrior, step: float, name: str) -> None:
    """Approach straight down onto the axis, ``TOP_DEPTH`` below the top, closing across
    the widest diameter the fingertips pass; closing directions on a half ring (the finger
    swap adds the other half)."""
    top = 0.5 * shape.size[2]
    z = top - min(TOP_DEPTH, 0.5 * shape.size[2])
    width = 2 * shape.profile.max_between(z - FINGER_Z[1], top)
    for angle in _ring(step, np.pi):
        closing = np.array([np.cos(angle), np.sin(angle), 0.0])
        R = grasp_rotation(approach=np.array([0.0, 0.0, -1.0]), closing=closing)
        raw.add(make_T(R, np.array([shape.axis_x, 0.0, z])), width, top - z, 1.0, name)


def _rim_ring(raw: _Raw, *, shape: ShapePrior, step: float, skip_half_angle: float) -> None:
    """Pinch the rim wall ``RIM_DEPTH`` down from the rim (its radius and slope from the
    profile) from a ring of azimuths, closing across the wall. Where the wall leans out (a
    conical bowl) the hand also tilts with it, by steps of ``RIM_TILT_STEP`` up to the lean,
    approaching along the wall and closing along its normal: vertical fingers squeezing a
    wall leaning more than ``RIM_TILT_MIN`` push it out from between them, hence the lower
    prior of those; a fully tilted hand may meet the table beside a shallow bowl. Azimuths
    within ``skip_half_angle`` of +x are left out (where a mug's handle is)."""
    top = 0.5 * shape.size[2]
    depth = min(RIM_DEPTH, RIM_DEPTH_FRACTION * shape.size[2])
    lean = float(np.arctan2(shape.profile.at(top) - shape.profile.at(top - depth), depth))
    tilts = np.append(np.arange(0.0, lean - 1e-9, RIM_TILT_STEP), max(lean, 0.0))
    for tilt in np.unique(np.round(tilts, 6)):
        prior = 1.0 if lean - tilt <= RIM_TILT_MIN else 0.5
        z = top - depth * np.cos(tilt)
        # Mid-wall: half the wall's thickness inside the outer surface, along the closing
        # direction (r, z) = (cos, -sin); the prior's wall is ``wall`` thick horizontally.
        half = 0.5 * shape.wall * np.cos(tilt)
        r_mid = float(shape.profile.at(z)) - half * np.cos(tilt)
        z_mid = z + half * np.sin(tilt)
        for azimuth in _ring(step):
            if min(azimuth, 2 * np.pi - azimuth) < skip_half_angle:
                continue
            radial = np.array([np.cos(azimuth), np.sin(azimuth), 0.0])
            down = np.array([0.0, 0.0, -1.0])
            approach = np.cos(tilt) * down - np.sin(tilt) * radial
            closing = np.cos(tilt) * radial + np.sin(tilt) * down
            R = grasp_rotation(approach=approach, closing=closing)
            origin = r_mid * radial + np.array([shape.axis_x, 0.0, z_mid])
            raw.add(make_T(R, origin), shape.wall * np.cos(tilt), depth, prior, "rim")


def _handle(raw: _Raw, shape: ShapePrior) -> None:
    """A mug's handle pinched across its width (y) at the outer bar, approached from
    outside along -x, level or from 45 deg above; a handle hold swings, hence the lower
    prior."""
    line = shape.handle_centreline()
    if line is None:
        return
    bar_x, z_mid = line[1, 0], 0.5 * (line[1, 1] + line[2, 1])
    for elevation in (0.0, np.pi / 4):
        approach = np.array([-np.cos(elevation), 0.0, -np.sin(elevation)])
        R = grasp_rotation(approach=approach, closing=np.array([0.0, 1.0, 0.0]))
        origin = np.array([bar_x, 0.0, z_mid])
        raw.add(make_T(R, origin), shape.handle.width, 0.5 * shape.handle.thickness, 0.5, "handle")


def _neck_height(shape: ShapePrior) -> float:
    """The narrowest level of the upper half whose finger pads stay below the top."""
    top = 0.5 * shape.size[2] - FINGER_HALF_WIDTH
    z = np.linspace(0.0, max(top, 0.0), 32)
    return float(z[np.argmin(shape.profile.at(z))])


def _body_height(shape: ShapePrior) -> float:
    """The height of a side grasp across a vessel's body: the one of the lower half, nearest
    the middle, where the hand's face (+-3.2 cm about the grasp) meets the narrowest body, so
    that a rim wider than the opening stays clear of the palm."""
    half, reach = 0.5 * shape.size[2], HAND_HALF_EXTENTS[0]
    z = np.linspace(0.0, min(-half + reach, 0.0), 16)
    widest = np.array([shape.profile.max_between(v - reach, v + reach) for v in z])
    return float(z[np.flatnonzero(widest <= widest.min() + 5e-4)[0]])


BOX_OFFSET_STEP = 0.02
"""Spacing of a box face's off-centre grasps along the face, metres."""
BOX_OFFSET_PRIOR = 0.8
"""Prior of an off-centre box grasp (the face's centre one has 1): taken where the centre
is blocked, e.g. by the table under an object overhanging its edge."""
EDGE_PINCH_STEP = np.deg2rad(15.0)
"""Azimuth spacing of a box's edge pinches about its thinnest axis, radians."""
CORNER_ANGLES = np.deg2rad([-45.0, -30.0, -15.0, 0.0, 15.0, 30.0, 45.0])
"""Approaches of a box's corner pinches about the corner's bisector, radians."""
CORNER_DEPTH = 0.02
"""How far inside the corner a corner pinch's grasp point lies along its approach, metres:
the pads (2.1 cm wide) then hold the corner's wedge."""
EDGE_PINCH_PRIOR = 0.6
"""Prior of an edge pinch (the face grasps have 0.8-1): the pads hold a strip along the
box's rim, so it is taken where no face grasp is (a flat box overhanging the table's edge,
reached from beside the table towards the robot)."""
CORNER_PINCH_PRIOR = 0.5
"""Prior of a corner pinch: the pads hold a corner's wedge, less than an edge's strip; and
below the edge pinches, so that they are the first the planner's IK batches try."""


def _box(raw: _Raw, size: np.ndarray) -> None:
    """Per face (approach along -a) and closing axis c: the grasp at the face's centre and,
    along the face's third axis b, off-centre ones every ``BOX_OFFSET_STEP`` as far as the
    fingers stay on the face."""
    axes = "xyz"
    for a in range(3):
        for c in range(3):
            if c == a:
                continue
            b = 3 - a - c
            depth = min(TOP_DEPTH, 0.5 * size[a])
            approach, closing = -np.eye(3)[a], np.eye(3)[c]
            origin = (0.5 * size[a] - depth) * np.eye(3)[a]
            R = grasp_rotation(approach=approach, closing=closing)
            name = f"box_{axes[a]}_across_{axes[c]}"
            raw.add(make_T(R, origin), size[c], depth, 1.0, name)
            reach = 0.5 * size[b] - FINGER_HALF_WIDTH - 0.005
            for offset in np.arange(BOX_OFFSET_STEP, reach + 1e-9, BOX_OFFSET_STEP):
                for sign in (1.0, -1.0):
                    shifted = origin + sign * offset * np.eye(3)[b]
                    raw.add(make_T(R, shifted), size[c], depth, BOX_OFFSET_PRIOR, name)
    _box_edge_pinches(raw, size)


def _box_edge_pinches(raw: _Raw, size: np.ndarray) -> None:
    """Pinches across the box's thinnest axis c, approached within the plane of the other
    two (a, b): from every ``EDGE_PINCH_STEP`` of azimuth between the face normals (those
    are the face grasps), the grasp point ``TOP_DEPTH`` inside the rim where the approach
    line through the centre meets it ('box_edge'); and at each corner, approached about its
    bisector, ``CORNER_DEPTH`` inside it ('box_corner'). A flat box overhanging the table's
    edge by a few centimetres is taken this way, the approach turned towards the robot:
    from straight outside the edge the pre-grasp lies beyond the arm's reach, along the edge
    the hand body needs twice the overhang (``tests/grasping/test_overhang_grasp.py``)."""
    c = int(np.argmin(size))
    a, b = (k for k in range(3) if k != c)
    for psi in np.arange(0.0, 2 * np.pi - 1e-9, EDGE_PINCH_STEP):
        cos, sin = float(np.cos(psi)), float(np.sin(psi))
        if min(abs(cos), abs(sin)) < 1e-6:
            continue
        outward = cos * np.eye(3)[a] + sin * np.eye(3)[b]
        rim = min(0.5 * size[a] / abs(cos), 0.5 * size[b] / abs(sin))
        depth = min(TOP_DEPTH, 0.5 * rim)
        R = grasp_rotation(approach=-outward, closing=np.eye(3)[c])
        raw.add(make_T(R, (rim - depth) * outward), size[c], depth, EDGE_PINCH_PRIOR, "box_edge")
    # A box turned to the table's edge overhangs by a corner: pinches of each corner,
    # approached about its bisector.
    for sa in (1.0, -1.0):
        for sb in (1.0, -1.0):
            corner = 0.5 * (sa * size[a] * np.eye(3)[a] + sb * size[b] * np.eye(3)[b])
            bisector = np.arctan2(sb, sa)
            for angle in bisector + CORNER_ANGLES:
                outward = np.cos(angle) * np.eye(3)[a] + np.sin(angle) * np.eye(3)[b]
                R = grasp_rotation(approach=-outward, closing=np.eye(3)[c])
                origin = corner - CORNER_DEPTH * outward
                raw.add(make_T(R, origin), size[c], CORNER_DEPTH, CORNER_PINCH_PRIOR, "box_corner")


def _raw_templates(shape: ShapePrior, step: float) -> _Raw:
    raw = _Raw([], [], [], [], [])
    category = shape.category
    if category == "mug":
        _rim_ring(raw, shape=shape, step=step, skip_half_angle=np.deg2rad(40.0))
        _handle(raw, shape)
    elif category == "cup":
        _rim_ring(raw, shape=shape, step=step, skip_half_angle=0.0)
        _side_ring(raw, shape=shape, z=_body_height(shape), step=step, name="side")
    elif category == "bowl":
        _rim_ring(raw, shape=shape, step=step, skip_half_angle=0.0)
    elif category == "bottle":
        body_z = -0.2 * shape.size[2]
        _side_ring(raw, shape=shape, z=body_z, step=step, name="side")
        neck_z = _neck_height(shape)
        if shape.profile.at(neck_z) < shape.profile.at(body_z) - NECK_MIN_STEP:
            _side_ring(raw, shape=shape, z=neck_z, step=step, name="neck")
        _top_ring(raw, shape=shape, step=step, name="top")
    elif category == "can":
        _side_ring(raw, shape=shape, z=0.0, step=step, name="side")
        _top_ring(raw, shape=shape, step=step, name="top")
    elif category == "box":
        _box(raw, shape.size)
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
    *,
    category: str,
    size: np.ndarray,
    symmetry: Symmetry,
    ring_step: float = RING_STEP,
    shape: ShapePrior | None = None,
) -> GraspTemplates:
    """The grasp templates of one object.

    Args:
        category: category name ('mug', 'cup', 'bowl', 'bottle', 'can', 'box').
        size: (3,) bbox extents of the canonical frame, metres (the estimated size).
        symmetry: the object's symmetry (the estimate's); templates are copied through it.
        ring_step: angular spacing of template rings, radians.
        shape: the object's shape prior (of this category and size, e.g. fitted to the
            observed points); the size-only template if None.
    Returns:
        The G templates that close on the shape prior; G may be 0 (an object too wide for
        the gripper everywhere: ``too_wide`` counts the spans left out).
    """
    size = np.asarray(size, dtype=float)
    if shape is None:
        shape = ShapePrior(category, size)
    if shape.category != category or not np.allclose(shape.size, size):
        raise ValueError("the shape prior is of another category or size than the templates")
    raw = _raw_templates(shape, ring_step)
    keep = np.asarray(raw.width, dtype=float) <= MAX_WIDTH
    too_wide = int(np.sum(~keep))
    if not keep.any():
        return _empty(too_wide)
    T = np.stack(raw.T)[keep]
    arrays = [np.asarray(v, dtype=float)[keep] for v in (raw.width, raw.depth, raw.prior)]
    names = [n for n, k in zip(raw.name, keep) if k]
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
    closure = check_closure(T_obj_grasp=T_all, opening=opening, shape=shape)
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
        too_wide=too_wide,
    )


def _unique_poses(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop exact duplicates (a symmetry copy that lands on another template)."""
    keys = np.round(T[:, :3, :].reshape(len(T), -1), 6)
    _, index = np.unique(keys, axis=0, return_index=True)
    index = np.sort(index)
    return T[index], index


def _empty(too_wide: int = 0) -> GraspTemplates:
    z = np.zeros(0)
    return GraspTemplates(np.zeros((0, 4, 4)), z, z, z, z, z, z, (), too_wide)
