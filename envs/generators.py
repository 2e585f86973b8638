"""Procedural generators, one per category: random parameters -> mesh + exact convex pieces.

Every generator takes an explicit ``np.random.Generator`` and builds its shape in a
construction frame (z up, the symmetry axis on z, a mug's handle towards +x, bottom at
z = 0); ``envs.categories`` moves it to the canonical frame (bbox centre at the origin).
Parameter ranges are chosen so that the Panda's 8 cm gripper can hold every instance: a
mug or bowl by its rim (one finger inside, the wall a few millimetres thick) or a mug by
its ~1 cm handle, a can or bottle across a body under 7 cm, a box across its narrow side.
"""

from __future__ import annotations

import numpy as np

from envs.shapes import (
    Shape,
    box_shape,
    hull_mesh,
    offset_curve,
    revolve,
    revolved_pieces,
    swept_pieces,
    union_mesh,
    wall_pieces,
)


def _u(rng: np.random.Generator, low: float, high: float) -> float:
    return float(rng.uniform(low, high))


def _cup_body(radius_bottom: float, radius_top: float, height: float, wall: float, floor: float):
    """Open-topped straight-walled vessel: (profile polygon, convex pieces)."""
    outer = np.array([[radius_bottom + (radius_top - radius_bottom) * floor / height, floor]])
    outer = np.vstack([outer, [[radius_top, height]]])
    inner = offset_curve(outer, wall)
    inner[:, 1] = outer[:, 1]
    profile = np.array(
        [[0.0, 0.0], [radius_bottom, 0.0], outer[1], inner[1], inner[0], [0.0, floor]]
    )
    bottom = np.array([[0.0, 0.0], [radius_bottom, 0.0], outer[0], [0.0, floor]])
    pieces = revolved_pieces(bottom) + wall_pieces(outer, inner)
    return profile, pieces


def mug(rng: np.random.Generator) -> Shape:
    """A mug: tapered hollow body, solid floor, a C- or D-shaped handle along +x."""
    radius = _u(rng, 0.034, 0.045)
    flare = _u(rng, 0.0, 0.12)
    height = _u(rng, 0.075, 0.11)
    wall = _u(rng, 0.003, 0.006)
    floor = _u(rng, 0.006, 0.010)
    profile, pieces = _cup_body(radius, radius * (1 + flare), height, wall, floor)

    handle_thickness = _u(rng, 0.008, 0.012)
    handle_width = _u(rng, 0.010, 0.016)
    z_top = height - _u(rng, 0.012, 0.022)
    z_bottom = _u(rng, 0.015, 0.03)
    reach = _u(rng, 0.022, 0.034)
    squareness = _u(rng, 2.0, 4.0)
    s = np.linspace(0.0, np.pi, 11)
    # Superellipse arc from the top attachment out and back down to the bottom one; both
    # ends start inside the wall so the handle is welded to the body.
    half_span = 0.5 * (z_top - z_bottom)
    z = 0.5 * (z_top + z_bottom) + half_span * np.sign(np.cos(s)) * np.abs(np.cos(s)) ** (
        2 / squareness
    )
    wall_x = radius + (z / height) * radius * flare - 0.5 * wall
    x = wall_x + reach * np.abs(np.sin(s)) ** (2 / squareness)
    handle = swept_pieces(np.column_stack([x, z]), handle_thickness, handle_width)

    visual = union_mesh([revolve(profile)] + [hull_mesh(v) for v in handle])
    params = dict(
        radius=radius,
        flare=flare,
        height=height,
        wall=wall,
        floor=floor,
        handle_thickness=handle_thickness,
        handle_width=handle_width,
        handle_top=z_top,
        handle_bottom=z_bottom,
        handle_reach=reach,
        handle_squareness=squareness,
    )
    return Shape(visual=visual, pieces=pieces + handle, params=params)


def bowl(rng: np.random.Generator) -> Shape:
    """A bowl: flat floor and an elliptically curved wall up to a thin rim."""
    radius = _u(rng, 0.055, 0.08)
    floor_radius = radius * _u(rng, 0.35, 0.55)
    height = _u(rng, 0.04, 0.07)
    wall = _u(rng, 0.003, 0.006)
    phi = np.linspace(0.0, np.pi / 2, 5)
    outer = np.column_stack(
        [floor_radius + (radius - floor_radius) * np.sin(phi), height * (1 - np.cos(phi))]
    )
    inner = offset_curve(outer, wall)
    inner[-1, 1] = height
    profile = np.vstack([[0.0, 0.0], outer, inner[::-1], [0.0, inner[0, 1]]])
    bottom = np.array([[0.0, 0.0], outer[0], inner[0], [0.0, inner[0, 1]]])
    pieces = revolved_pieces(bottom) + wall_pieces(outer, inner)
    params = dict(radius=radius, floor_radius=floor_radius, height=height, wall=wall)
    return Shape(visual=revolve(profile), pieces=pieces, params=params)


def _solid_of_revolution(outline_rz: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    """Closed profile and per-band convex pieces for a solid whose outline (r, z) runs from
    the bottom rim to the top rim with non-decreasing z."""
    profile = np.vstack([[0.0, outline_rz[0, 1]], outline_rz, [0.0, outline_rz[-1, 1]]])
    pieces = []
    for (r0, z0), (r1, z1) in zip(outline_rz[:-1], outline_rz[1:]):
        if z1 - z0 > 1e-9:
            pieces += revolved_pieces(np.array([[0.0, z0], [r0, z0], [r1, z1], [0.0, z1]]))
    return profile, pieces


def bottle(rng: np.random.Generator) -> Shape:
    """A bottle: chamfered cylindrical body, curved shoulder, neck and a slightly wider cap."""
    radius = _u(rng, 0.025, 0.034)
    height = _u(rng, 0.15, 0.23)
    chamfer = _u(rng, 0.002, 0.005)
    body = height * _u(rng, 0.45, 0.6)
    shoulder = height * _u(rng, 0.1, 0.18)
    neck_radius = _u(rng, 0.011, 0.015)
    cap_radius = neck_radius + _u(rng, 0.001, 0.003)
    cap = _u(rng, 0.015, 0.025)
    t = np.linspace(0.0, 1.0, 5)[1:]
    shoulder_rz = np.column_stack(
        [neck_radius + (radius - neck_radius) * np.cos(t * np.pi / 2), body + shoulder * t]
    )
    outline = np.vstack(
        [
            [[radius - chamfer, 0.0], [radius, chamfer], [radius, body]],
            shoulder_rz,
            [[neck_radius, height - cap], [cap_radius, height - cap], [cap_radius, height]],
        ]
    )
    profile, pieces = _solid_of_revolution(outline)
    params = dict(
        radius=radius,
        height=height,
        chamfer=chamfer,
        body=body,
        shoulder=shoulder,
        neck_radius=neck_radius,
        cap_radius=cap_radius,
        cap=cap,
    )
    return Shape(visual=revolve(profile), pieces=pieces, params=params)


def can(rng: np.random.Generator) -> Shape:
    """A can: a cylinder with equal chamfers top and bottom (symmetric under the flip)."""
    radius = _u(rng, 0.026, 0.034)
    height = _u(rng, 0.07, 0.13)
    chamfer = _u(rng, 0.003, 0.006)
    outline = np.array(
        [
            [radius - chamfer, 0.0],
            [radius, chamfer],
            [radius, height - chamfer],
            [radius - chamfer, height],
        ]
    )
    profile, pieces = _solid_of_revolution(outline)
    params = dict(radius=radius, height=height, chamfer=chamfer)
    return Shape(visual=revolve(profile), pieces=pieces, params=params)


BOX_MIN_GAP = 0.012
"""Minimum difference between a box's sorted extents, metres: keeps its canonical axes (x
longest, z shortest) identifiable, so that its symmetry group really has 4 elements."""


def box(rng: np.random.Generator) -> Shape:
    """A box with sorted extents x > y > z, each at least ``BOX_MIN_GAP`` apart.

    y stays under 7 cm so that a box lying flat (z up) can still be grasped across y from
    the top by the 8 cm gripper; on any other face z (under 5 cm) is horizontal."""
    z = _u(rng, 0.03, 0.05)
    y = _u(rng, z + BOX_MIN_GAP, 0.07)
    x = _u(rng, y + BOX_MIN_GAP, 0.15)
    shape = box_shape(np.array([x, y, z]))
    shape.params = dict(extent_x=x, extent_y=y, extent_z=z)
    return shape
