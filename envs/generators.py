"""Procedural generators, one per category: random parameters -> mesh + exact convex pieces.

Every generator takes an explicit ``np.random.Generator`` and builds its shape in a
construction frame (z up, the symmetry axis on z, a mug's handle towards +x, bottom at
z = 0); ``envs.categories`` moves it to the canonical frame (bbox centre at the origin).

The families are wide on purpose (real objects vary far more than a few parameters): each
draws a *style* first (a mug's handle shape, a bottle's shoulder, a box's proportions) and
then its dimensions; ``envs.categories`` documents the size range of every category. Not
every instance can be held by the 8 cm gripper in every rest pose (a cereal-like box lying
on its face is wider than the opening): the planner decides that from the estimate. A
shape whose own symmetry differs from its category's (a box whose two short sides tie, a
cube, a gable-top carton) says so in ``Shape.symmetry``.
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
from perception.symmetry import Symmetry


def _u(rng: np.random.Generator, low: float, high: float) -> float:
    return float(rng.uniform(low, high))


def _style(rng: np.random.Generator, weights: dict[str, float]) -> str:
    names = list(weights)
    p = np.array([weights[n] for n in names], dtype=float)
    return names[int(rng.choice(len(names), p=p / p.sum()))]


def _vessel(outer: np.ndarray, wall: float, floor: float):
    """Open-topped vessel whose outside runs along ``outer`` (r, z) from the bottom rim
    (z = 0) to the lip: (profile polygon, convex pieces). The floor is solid up to ``floor``."""
    # The wall starts at the floor's top: cut the outside there.
    z = outer[:, 1]
    r_floor = float(np.interp(floor, z, outer[:, 0]))
    wall_outer = np.vstack([[r_floor, floor], outer[z > floor + 1e-6]])
    inner = offset_curve(wall_outer, wall)
    inner[:, 1] = wall_outer[:, 1]
    inner[:, 0] = np.maximum(inner[:, 0], 0.25 * wall_outer[:, 0])
    below = outer[z < floor - 1e-6]
    profile = np.vstack([[[0.0, 0.0]], below, wall_outer, inner[::-1], [[0.0, floor]]])
    bottom = np.vstack([[[0.0, 0.0]], below, [[r_floor, floor], [0.0, floor]]])
    pieces = []
    # The floor: one convex piece per band of the outside below the floor top.
    rows = np.vstack([below, [[r_floor, floor]]])
    if len(rows) >= 2:
        for (r0, z0), (r1, z1) in zip(rows[:-1], rows[1:]):
            pieces += revolved_pieces(np.array([[0.0, z0], [r0, z0], [r1, z1], [0.0, z1]]))
    else:
        pieces += revolved_pieces(bottom)
    pieces += wall_pieces(wall_outer, inner)
    return profile, pieces


def _straight_outer(radius_bottom: float, radius_top: float, height: float, n: int = 4):
    s = np.linspace(0.0, 1.0, n)
    return np.column_stack([radius_bottom + (radius_top - radius_bottom) * s, height * s])


def _handle(
    rng: np.random.Generator, radius: float, radius_top: float, height: float, wall: float
) -> tuple[list[np.ndarray], dict]:
    """A mug handle along +x welded to the wall: a superellipse arc between two attachments.

    Styles: 'c' (round C), 'd' (squarish D), 'square' (angular), 'ear' (a small loop near
    the top), 'tall' (spanning nearly the whole height)."""
    style = _style(rng, {"c": 1.0, "d": 1.0, "square": 0.7, "ear": 0.6, "tall": 0.6})
    thickness = _u(rng, 0.006, 0.014)
    width = _u(rng, 0.008, 0.02)
    squareness = {
        "c": _u(rng, 1.7, 2.4),
        "d": _u(rng, 2.5, 4.0),
        "square": _u(rng, 5.0, 9.0),
        "ear": _u(rng, 1.8, 3.0),
        "tall": _u(rng, 2.0, 4.0),
    }[style]
    top = height - _u(rng, 0.008, 0.022)
    if style == "ear":
        span = _u(rng, 0.025, 0.04)
        reach = _u(rng, 0.016, 0.026)
    elif style == "tall":
        span = top - _u(rng, 0.006, 0.014)
        reach = _u(rng, 0.02, 0.035)
    else:
        span = (top - _u(rng, 0.012, 0.03)) * _u(rng, 0.7, 1.0)
        reach = _u(rng, 0.018, 0.038)
    span = min(span, top - 0.004)
    bottom = top - span
    s = np.linspace(0.0, np.pi, 13)
    half = 0.5 * span
    z = 0.5 * (top + bottom) + half * np.sign(np.cos(s)) * np.abs(np.cos(s)) ** (2 / squareness)
    # Both ends start inside the wall so that the handle is welded to the body.
    wall_x = radius + (z / height) * (radius_top - radius) - 0.5 * wall
    x = wall_x + reach * np.abs(np.sin(s)) ** (2 / squareness)
    pieces = swept_pieces(np.column_stack([x, z]), thickness, width)
    params = dict(
        handle_style=style,
        handle_thickness=thickness,
        handle_width=width,
        handle_top=top,
        handle_bottom=bottom,
        handle_reach=reach,
        handle_squareness=squareness,
    )
    return pieces, params


def mug(rng: np.random.Generator) -> Shape:
    """A mug: straight, tapered or flared hollow body (thin or thick walls), a solid floor
    and a handle along +x of one of several shapes (``_handle``)."""
    radius = _u(rng, 0.028, 0.055)
    flare = _u(rng, -0.15, 0.2)
    height = _u(rng, 0.06, 0.13)
    wall = _u(rng, 0.0025, 0.01)
    floor = _u(rng, 0.005, 0.014)
    radius_top = radius * (1 + flare)
    profile, pieces = _vessel(_straight_outer(radius, radius_top, height), wall, floor)
    handle, handle_params = _handle(rng, radius, radius_top, height, wall)
    visual = union_mesh([revolve(profile)] + [hull_mesh(v) for v in handle])
    params = dict(radius=radius, flare=flare, height=height, wall=wall, floor=floor)
    params.update(handle_params)
    return Shape(visual=visual, pieces=pieces + handle, params=params)


def cup(rng: np.random.Generator) -> Shape:
    """A cup without a handle: straight or tapered (a tumbler, a paper cup, a beaker),
    sometimes with a rolled rim; at least ~0.7 times as tall as it is wide at the top."""
    style = _style(rng, {"straight": 1.0, "tapered": 1.5, "rolled": 0.8})
    radius_top = _u(rng, 0.028, 0.05)
    taper = 0.0 if style == "straight" else _u(rng, 0.08, 0.35)
    radius_bottom = radius_top * (1 - taper)
    height = max(_u(rng, 0.06, 0.15), 1.4 * radius_top)
    wall = _u(rng, 0.0015, 0.008)
    floor = _u(rng, 0.004, 0.012)
    outer = _straight_outer(radius_bottom, radius_top, height)
    if style == "rolled":
        # A bead just under the lip, a little wider than the wall below it.
        bead = _u(rng, 0.0015, 0.003)
        z_bead = height - _u(rng, 0.003, 0.006)
        r_bead = float(np.interp(z_bead, outer[:, 1], outer[:, 0]))
        outer = np.vstack(
            [
                outer[outer[:, 1] < z_bead - 1e-6],
                [[r_bead + bead, z_bead], [radius_top + bead, height]],
            ]
        )
    profile, pieces = _vessel(outer, wall, floor)
    params = dict(
        style=style,
        radius_top=radius_top,
        radius_bottom=radius_bottom,
        height=height,
        wall=wall,
        floor=floor,
    )
    return Shape(visual=revolve(profile), pieces=pieces, params=params)


def bowl(rng: np.random.Generator) -> Shape:
    """A bowl: a flat floor and a curved (or nearly conical) wall up to a thin rim; at most
    half as tall as it is wide."""
    style = _style(rng, {"round": 1.5, "conical": 0.7, "deep": 0.8})
    radius = _u(rng, 0.05, 0.12)
    floor_radius = radius * _u(rng, 0.25, 0.6)
    ratio = {"round": _u(rng, 0.25, 0.4), "conical": _u(rng, 0.2, 0.35), "deep": _u(rng, 0.4, 0.5)}
    height = 2 * radius * ratio[style]
    wall = _u(rng, 0.0025, 0.008)
    phi = np.linspace(0.0, np.pi / 2, 6)
    if style == "conical":
        w = phi / (np.pi / 2)
        rz = np.column_stack([floor_radius + (radius - floor_radius) * w, height * w])
    else:
        power = _u(rng, 0.7, 1.4)
        rz = np.column_stack(
            [
                floor_radius + (radius - floor_radius) * np.sin(phi) ** power,
                height * (1 - np.cos(phi)),
            ]
        )
    inner = offset_curve(rz, wall)
    inner[-1, 1] = height
    inner[:, 0] = np.maximum(inner[:, 0], 0.0)
    profile = np.vstack([[0.0, 0.0], rz, inner[::-1], [0.0, inner[0, 1]]])
    bottom = np.array([[0.0, 0.0], rz[0], inner[0], [0.0, inner[0, 1]]])
    pieces = revolved_pieces(bottom) + wall_pieces(rz, inner)
    params = dict(style=style, radius=radius, floor_radius=floor_radius, height=height, wall=wall)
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
    """A bottle: a chamfered body (straight or with a waist), a shoulder (round, conical or
    short and flat), a neck (short or wine-long) and a cap; 'jar' is squat with a wide neck."""
    style = _style(rng, {"round": 1.2, "conical": 1.0, "flat": 0.6, "wine": 0.8, "jar": 0.5})
    if style == "jar":
        radius = _u(rng, 0.025, 0.045)
        height = radius * _u(rng, 2.2, 3.2)
        neck_radius = radius * _u(rng, 0.6, 0.8)
        body = height * _u(rng, 0.65, 0.78)
        shoulder = height * _u(rng, 0.06, 0.1)
        cap = height * _u(rng, 0.1, 0.16)
    else:
        radius = _u(rng, 0.02, 0.045)
        height = max(_u(rng, 0.12, 0.32), 4.0 * radius)
        neck_radius = _u(rng, 0.009, min(0.018, 0.7 * radius))
        long_neck = style == "wine"
        body = height * (_u(rng, 0.45, 0.58) if long_neck else _u(rng, 0.45, 0.7))
        shoulder = height * {"flat": _u(rng, 0.03, 0.07)}.get(style, _u(rng, 0.08, 0.2))
        cap = _u(rng, 0.012, 0.03)
    cap_radius = neck_radius + _u(rng, 0.0, 0.004)
    chamfer = _u(rng, 0.001, 0.006)
    waist = _u(rng, 0.04, 0.14) if style in ("round", "conical") and rng.random() < 0.3 else 0.0
    z_body = np.linspace(chamfer, body, 5)
    r_body = radius * (1 - waist * np.sin(np.pi * (z_body - chamfer) / max(body - chamfer, 1e-6)))
    t = np.linspace(0.0, 1.0, 5)[1:]
    if style in ("conical", "flat", "jar"):
        r_shoulder = radius + (neck_radius - radius) * t
    else:
        r_shoulder = neck_radius + (radius - neck_radius) * np.cos(t * np.pi / 2)
    neck_top = height - cap
    neck_start = min(body + shoulder, neck_top - 0.003)
    outline = np.vstack(
        [
            [[radius - chamfer, 0.0]],
            np.column_stack([r_body, z_body]),
            np.column_stack([r_shoulder, body + (neck_start - body) * t]),
            [[neck_radius, neck_top], [cap_radius, neck_top], [cap_radius, height]],
        ]
    )
    profile, pieces = _solid_of_revolution(outline)
    params = dict(
        style=style,
        radius=radius,
        height=height,
        chamfer=chamfer,
        waist=waist,
        body=body,
        shoulder=neck_start - body,
        neck_radius=neck_radius,
        cap_radius=cap_radius,
        cap=cap,
    )
    return Shape(visual=revolve(profile), pieces=pieces, params=params)


def can(rng: np.random.Generator) -> Shape:
    """A can, alike at both ends (symmetric under the flip): chamfered ('plain'), or necked
    in towards a beaded rim at each end ('rimmed', a drinks or food can)."""
    style = _style(rng, {"plain": 1.0, "rimmed": 1.3})
    radius = _u(rng, 0.022, 0.037)
    height = _u(rng, 0.045, 0.17)
    if style == "plain":
        chamfer = _u(rng, 0.002, 0.006)
        outline = np.array(
            [
                [radius - chamfer, 0.0],
                [radius, chamfer],
                [radius, height - chamfer],
                [radius - chamfer, height],
            ]
        )
        params = dict(style=style, radius=radius, height=height, chamfer=chamfer)
    else:
        neck_in = _u(rng, 0.002, 0.006)
        neck = _u(rng, 0.004, 0.012)
        rim = _u(rng, 0.002, 0.004)
        bead = _u(rng, 0.0005, 0.0015)
        r_rim = radius - neck_in + bead
        lower = [
            [r_rim - 0.001, 0.0],
            [r_rim, 0.001],
            [r_rim, rim],
            [radius - neck_in, rim + 0.0005],
            [radius, rim + neck],
        ]
        upper = [[r, height - z] for r, z in reversed(lower)]
        outline = np.array(lower + upper)
        params = dict(style=style, radius=radius, height=height, neck_in=neck_in, rim=rim)
    profile, pieces = _solid_of_revolution(outline)
    return Shape(visual=revolve(profile), pieces=pieces, params=params)


BOX_MIN_GAP = 0.01
"""Minimum difference between two extents of a box meant to be distinct, metres: keeps
its canonical axes (x longest, z shortest) identifiable, so that its symmetry group really
has 4 elements. Extents meant to tie are exactly equal and the shape declares the larger
group."""


def _distinct(rng: np.random.Generator, z_range, y_max: float, x_max: float) -> np.ndarray:
    z = _u(rng, *z_range)
    y = _u(rng, z + BOX_MIN_GAP, max(y_max, z + BOX_MIN_GAP + 1e-3))
    x = _u(rng, y + BOX_MIN_GAP, max(x_max, y + BOX_MIN_GAP + 1e-3))
    return np.array([x, y, z])


def _gable_carton(rng: np.random.Generator) -> Shape:
    """A gable-top carton lying along x: a square-section body, a roof along -x whose ridge
    runs along y, and a thin seam fin on the ridge. Only the 180 deg turn about x maps it
    onto itself."""
    w = _u(rng, 0.05, 0.075)
    body = _u(rng, 0.1, 0.22)
    roof = _u(rng, 0.015, 0.3 * w + 0.01)
    fin = _u(rng, 0.004, 0.012)
    fin_t = 0.003
    h = 0.5 * w
    body_v = np.array([[x, y, z] for x in (0.0, body) for y in (-h, h) for z in (-h, h)])
    # The roof: a triangular prism from the body's x = 0 face out to the ridge at -roof.
    roof_v = np.array(
        [[0.0, y, z] for y in (-h, h) for z in (-h, h)] + [[-roof, y, 0.0] for y in (-h, h)]
    )
    fin_v = np.array(
        [[x, y, z] for x in (-roof - fin, -0.7 * roof) for y in (-h, h) for z in (-fin_t, fin_t)]
    )
    pieces = [body_v, roof_v, fin_v]
    visual = union_mesh([hull_mesh(v) for v in pieces])
    params = dict(style="gable", extent_x=body + roof + fin, extent_y=w, extent_z=w, roof=roof)
    # Canonical z must be the shortest extent: the body is square, so z ties y; the ridge
    # (along y) breaks the tie, and the group is the turn about x alone.
    return Shape(visual=visual, pieces=pieces, params=params, symmetry=Symmetry.cyclic("x", 2))


def box(rng: np.random.Generator) -> Shape:
    """A box, extents x >= y >= z, of one of several styles: 'plain' (three distinct
    extents, 4-element group), 'flat' (cereal-like, thin and wider than the gripper),
    'square' (the two short sides tie: a carton, a toothpaste box; dihedral group of 8 about
    x), 'tile' (the two long sides tie: dihedral group about z), 'cube' (24 rotations) and
    'gable' (a gable-top carton: only the turn about its long axis)."""
    style = _style(
        rng, {"plain": 2.5, "flat": 1.0, "square": 1.5, "tile": 1.0, "cube": 1.0, "gable": 1.2}
    )
    if style == "gable":
        return _gable_carton(rng)
    symmetry = None
    if style == "plain":
        extents = _distinct(rng, (0.02, 0.07), 0.11, 0.22)
    elif style == "flat":
        z = _u(rng, 0.02, 0.045)
        y = _u(rng, 0.085, 0.17)
        x = _u(rng, y + BOX_MIN_GAP, max(0.26, y + 0.02))
        extents = np.array([x, y, z])
    elif style == "square":
        side = _u(rng, 0.03, 0.075)
        extents = np.array([_u(rng, side + 0.03, 0.24), side, side])
        symmetry = Symmetry.dihedral("x", 4)
    elif style == "tile":
        side = _u(rng, 0.05, 0.12)
        extents = np.array([side, side, _u(rng, 0.015, min(0.05, side - 0.02))])
        symmetry = Symmetry.dihedral("z", 4)
    else:
        side = _u(rng, 0.035, 0.075)
        extents = np.array([side, side, side])
        symmetry = Symmetry.octahedral()
    shape = box_shape(extents)
    shape.params = dict(style=style, extent_x=extents[0], extent_y=extents[1], extent_z=extents[2])
    shape.symmetry = symmetry
    return shape
