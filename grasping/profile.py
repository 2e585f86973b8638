"""Radius profiles r(z) of rotationally symmetric objects: a generic template from the
estimated size, or a fit to the observed points in the estimated object frame.

A profile is the outer radius of the object (a cup, bowl, bottle, can, or a mug's body)
about its symmetry axis as a function of the canonical height z (canonical frame: origin
at the bbox centre, +z up along the axis). The template knows only the size and what the
category means (a bottle narrows to a neck, a bowl widens to its rim); the fit bins the
observed points by z, takes a robust upper radius per bin, fills the bins nobody saw from
the observed neighbours (or the template beyond the observed range) and clamps to the
size. A mug's handle is fitted from the points beside its body.

Nothing here knows how the objects were made: the same code serves procedural and
scanned objects.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

REVOLVED = ("cup", "bowl", "bottle", "can", "mug")
"""Categories whose body is rotationally symmetric about canonical z (the mug's body only)."""
VESSELS = ("cup", "bowl", "mug")
"""Open vessels: a wall and a floor around a cavity open at the top."""

PROFILE_BIN = 0.004
"""Height of one profile bin, metres."""
PROFILE_QUANTILE = 0.95
"""Quantile of the points' radii taken as a bin's radius: the outer surface, robust to a
few stray points beyond it."""
MIN_BIN_POINTS = 4
"""A bin with fewer observed points counts as unobserved."""
MIN_RADIUS = 0.002
"""Smallest radius a profile may take, metres."""
BOTTLE_NECK_FRACTION = 0.4
"""Template of a bottle seen by nobody: its neck radius as a fraction of the body radius."""
BOTTLE_SHOULDER = (0.55, 0.75)
"""Template bottle: the shoulder runs between these fractions of the height."""
BOWL_FOOT_FRACTION = 0.6
"""Template bowl: the foot's radius as a fraction of the rim's."""
HANDLE_SECTOR = np.deg2rad(45.0)
"""Half angle about +x of the sector left out of a mug body's fit (where its handle is)."""
HANDLE_GAP = 0.004
"""Points farther than this outside a mug's body are handle points, metres."""
MIN_HANDLE_POINTS = 10
"""Fewer handle points than this: the handle was not seen; the template's is used."""
HANDLE_THICKNESS = 0.01
"""Template handle: thickness of its bar in the xz plane, metres."""
HANDLE_WIDTH = 0.015
"""Template handle: extent along y, metres (a fitted one is at least this wide)."""
HANDLE_SPAN = 0.6
"""Template handle: fraction of the mug's height it spans, centred."""


@dataclass(frozen=True)
class RadiusProfile:
    """Outer radius of a rotationally symmetric part, canonical frame, metres."""

    z: np.ndarray
    """(B,) ascending heights (bin centres, plus both ends of the size)."""
    radius: np.ndarray
    """(B,) radius at each height."""
    observed: np.ndarray
    """(B,) True where the radius comes from observed points."""

    def at(self, z: np.ndarray | float) -> np.ndarray:
        """Radius at heights z (any shape), linear between the nodes."""
        return np.interp(z, self.z, self.radius)

    def max_between(self, z_lo: float, z_hi: float) -> float:
        """Largest radius over [z_lo, z_hi]."""
        inner = self.z[(self.z > z_lo) & (self.z < z_hi)]
        return float(np.max(self.at(np.concatenate([[z_lo, z_hi], inner]))))


@dataclass(frozen=True)
class HandleBar:
    """A mug handle: a bar loop from the body out to the +x face, canonical frame, metres."""

    z_lo: float
    """Height of its lower attachment."""
    z_hi: float
    """Height of its upper attachment."""
    width: float
    """Extent along y."""
    thickness: float
    """Thickness of the bar in the xz plane."""
    observed: bool
    """Whether it was fitted to observed points."""


def body_axis_x(category: str, size: np.ndarray) -> float:
    """Canonical x of the body's axis: 0, except for a mug, whose bbox runs from the body's
    far side (the body radius from the axis) to the handle's outer face."""
    if category != "mug":
        return 0.0
    return float(min(0.5 * size[1] - 0.5 * size[0], 0.0))


def body_radius(category: str, size: np.ndarray) -> float:
    """Largest radius of the body that the size allows, metres."""
    if category == "mug":
        return float(0.5 * size[1])
    return float(0.25 * (size[0] + size[1]))


def _template_radius(category: str, size: np.ndarray, z: np.ndarray) -> np.ndarray:
    """The category template's radius at canonical heights z."""
    r = body_radius(category, size)
    s = np.clip(z / size[2] + 0.5, 0.0, 1.0)
    if category == "bottle":
        lo, hi = BOTTLE_SHOULDER
        shoulder = np.clip((s - lo) / (hi - lo), 0.0, 1.0)
        return r * (1.0 - (1.0 - BOTTLE_NECK_FRACTION) * shoulder)
    if category == "bowl":
        return r * (BOWL_FOOT_FRACTION + (1.0 - BOWL_FOOT_FRACTION) * s)
    return np.full_like(s, r)


def _nodes(size: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bin edges (B + 1,) and profile node heights (B + 2,): the centres and both ends."""
    half = 0.5 * size[2]
    count = max(int(np.ceil(size[2] / PROFILE_BIN)), 2)
    edges = np.linspace(-half, half, count + 1)
    centres = 0.5 * (edges[:-1] + edges[1:])
    return edges, np.concatenate([[-half], centres, [half]])


def template_profile(category: str, size: np.ndarray) -> RadiusProfile:
    """The category template's profile at ``size`` (3,), nothing observed."""
    size = np.asarray(size, dtype=float)
    _, z = _nodes(size)
    radius = np.maximum(_template_radius(category, size, z), MIN_RADIUS)
    return RadiusProfile(z=z, radius=radius, observed=np.zeros(len(z), dtype=bool))


def _in_box(points_obj: np.ndarray, size: np.ndarray, margin: float = 0.01) -> np.ndarray:
    return points_obj[np.all(np.abs(points_obj) <= 0.5 * size + margin, axis=1)]


def fit_profile(category: str, size: np.ndarray, points_obj: np.ndarray) -> RadiusProfile:
    """The profile of a rotationally symmetric part fitted to its observed points.

    Args:
        category: one of ``REVOLVED``.
        size: (3,) estimated bbox extents, metres.
        points_obj: (N, 3) observed points of the object in the estimated canonical frame
            (``inv(T_world_obj) @ p_world``), metres. Points beyond the bbox (by more than
            1 cm) are dropped; a mug's handle sector (around +x) is left out.
    Returns:
        Per bin the ``PROFILE_QUANTILE`` radius where at least ``MIN_BIN_POINTS`` fall in
        it; unobserved bins between observed ones interpolated, beyond them the
        template's; all clamped to [``MIN_RADIUS``, the size's radius].
    """
    size = np.asarray(size, dtype=float)
    template = template_profile(category, size)
    points = _in_box(np.asarray(points_obj, dtype=float).reshape(-1, 3), size)
    dx, dy = points[:, 0] - body_axis_x(category, size), points[:, 1]
    if category == "mug":
        keep = np.abs(np.arctan2(dy, dx)) > HANDLE_SECTOR
        points, dx, dy = points[keep], dx[keep], dy[keep]
    edges, z = _nodes(size)
    index = np.clip(np.searchsorted(edges, points[:, 2]) - 1, 0, len(edges) - 2)
    radii = np.hypot(dx, dy)
    inner = np.full(len(edges) - 1, np.nan)
    for b in np.unique(index):
        in_bin = radii[index == b]
        if len(in_bin) >= MIN_BIN_POINTS:
            inner[b] = np.quantile(in_bin, PROFILE_QUANTILE)
    # Node 0 and node B + 1 are the bottom and top ends: they copy their neighbouring bin.
    radius = np.concatenate([inner[:1], inner, inner[-1:]])
    observed = np.isfinite(radius)
    if not observed.any():
        return template
    seen = np.flatnonzero(observed)
    between = (np.arange(len(z)) > seen[0]) & (np.arange(len(z)) < seen[-1]) & ~observed
    radius[between] = np.interp(z[between], z[observed], radius[observed])
    outside = ~observed & ~between
    radius[outside] = template.radius[outside]
    radius = np.clip(radius, MIN_RADIUS, body_radius(category, size))
    return RadiusProfile(z=z, radius=radius, observed=observed)


def template_handle(size: np.ndarray) -> HandleBar:
    """The template handle of a mug of ``size`` (3,)."""
    half = 0.5 * HANDLE_SPAN * size[2]
    width = min(HANDLE_WIDTH, 0.5 * size[1])
    thickness = min(HANDLE_THICKNESS, 0.25 * size[2])
    return HandleBar(-half, half, float(width), float(thickness), observed=False)


def fit_handle(size: np.ndarray, profile: RadiusProfile, points_obj: np.ndarray) -> HandleBar:
    """A mug's handle from its observed points beside the body (the template's if fewer
    than ``MIN_HANDLE_POINTS`` are): the span in z of those points, their extent in y (at
    least the template's width), the template's thickness.

    Args:
        size: (3,) estimated bbox extents; profile: the body's fitted profile.
        points_obj: (N, 3) observed points in the estimated canonical frame, metres.
    """
    size = np.asarray(size, dtype=float)
    template = template_handle(size)
    points = _in_box(np.asarray(points_obj, dtype=float).reshape(-1, 3), size, margin=0.005)
    dx = points[:, 0] - body_axis_x("mug", size)
    outside = np.hypot(dx, points[:, 1]) > profile.at(points[:, 2]) + HANDLE_GAP
    handle = points[outside & (dx > 0)]
    if len(handle) < MIN_HANDLE_POINTS:
        return template
    top = 0.5 * size[2] - 0.5 * template.thickness
    z_lo, z_hi = np.clip(np.quantile(handle[:, 2], [0.02, 0.98]), -top, top)
    y_lo, y_hi = np.quantile(handle[:, 1], [0.05, 0.95])
    width = float(np.clip(y_hi - y_lo, template.width, 0.5 * size[1]))
    if z_hi - z_lo < template.thickness:
        return template
    return HandleBar(float(z_lo), float(z_hi), width, template.thickness, observed=True)
