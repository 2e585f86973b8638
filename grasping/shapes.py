"""Category shape priors: an approximate signed distance to an object known only by its
category and bbox size.

The planner never sees a mesh: it knows the category, the estimated size and the procedural
family the category comes from (a tapered mug with a handle along +x, a bowl with an
elliptic wall, a bottle with shoulder, neck and cap, a chamfered can, a box). Each prior is
that family's shape at mid-range proportions, stretched to the size, in the canonical frame
(origin at the bbox centre, +z up). Rotationally symmetric parts are a (radius, height)
profile polygon whose exact 2-D signed distance is tabulated on a 1 mm grid once per plan,
so that the millions of probe points of a plan cost one bilinear lookup each (torch
``grid_sample``, float32).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

GRID_STEP = 1e-3
"""Resolution of the tabulated signed distances, metres."""
MUG_WALL = 0.0045
MUG_FLARE = 0.06
MUG_FLOOR = 0.008
MUG_HANDLE_THICKNESS = 0.01
MUG_HANDLE_WIDTH = 0.013
MUG_HANDLE_GAP_TOP = 0.017
MUG_HANDLE_BOTTOM = 0.0225
MUG_HANDLE_SQUARENESS = 3.0
BOWL_WALL = 0.0045
BOWL_FLOOR_FRACTION = 0.45
BOTTLE_BODY_FRACTION = 0.575
BOTTLE_SHOULDER_FRACTION = 0.16
BOTTLE_NECK_RADIUS = 0.013
BOTTLE_CAP_RADIUS = 0.015
BOTTLE_CAP_HEIGHT = 0.02
CHAMFER = 0.004
"""Mid-range proportions of the procedural families, metres (fractions of the height where
named so)."""


def polygon_sdf(points_uv: np.ndarray, polygon_uv: np.ndarray) -> np.ndarray:
    """Exact signed distance from (..., 2) points to a simple closed (n, 2) polygon.

    Negative inside; metres. The polygon does not repeat its first vertex.
    """
    p = points_uv
    d2 = np.full(p.shape[:-1], np.inf)
    sign = np.ones(p.shape[:-1])
    for i in range(len(polygon_uv)):
        a, b = polygon_uv[i], polygon_uv[(i + 1) % len(polygon_uv)]
        e, w = b - a, p - a
        t = np.clip((w @ e) / (e @ e), 0.0, 1.0)
        d2 = np.minimum(d2, np.sum((w - t[..., None] * e) ** 2, axis=-1))
        # Winding test (even-odd along +u), as in the standard 2-D polygon SDF.
        c1 = p[..., 1] >= a[1]
        c2 = p[..., 1] < b[1]
        c3 = e[0] * w[..., 1] > e[1] * w[..., 0]
        flip = (c1 & c2 & c3) | (~c1 & ~c2 & ~c3)
        sign = np.where(flip, -sign, sign)
    return sign * np.sqrt(d2)


def polyline_distance(points_uv: np.ndarray, line_uv: np.ndarray) -> np.ndarray:
    """Unsigned distance from (..., 2) points to an open (n, 2) polyline, metres."""
    d2 = np.full(points_uv.shape[:-1], np.inf)
    for a, b in zip(line_uv[:-1], line_uv[1:]):
        e, w = b - a, points_uv - a
        t = np.clip((w @ e) / (e @ e), 0.0, 1.0)
        d2 = np.minimum(d2, np.sum((w - t[..., None] * e) ** 2, axis=-1))
    return np.sqrt(d2)


class _Grid2D:
    """A 2-D signed distance tabulated on a regular grid, read back bilinearly.

    Outside the grid the value at the nearest border cell plus the distance to it is
    returned: an upper bound that stays positive, which is all the probes need there.
    """

    def __init__(self, fn: Callable[[np.ndarray], np.ndarray], lo: np.ndarray, hi: np.ndarray):
        lo = np.asarray(lo, dtype=float)
        shape = np.ceil((np.asarray(hi) - lo) / GRID_STEP).astype(int) + 1
        u = lo[0] + GRID_STEP * np.arange(shape[0])
        v = lo[1] + GRID_STEP * np.arange(shape[1])
        values = fn(np.stack(np.meshgrid(u, v, indexing="ij"), axis=-1))
        self.values = torch.as_tensor(values, dtype=torch.float32)[None, None]
        self.lo = torch.as_tensor(lo, dtype=torch.float32)
        self.hi = torch.as_tensor(lo + GRID_STEP * (shape - 1), dtype=torch.float32)

    def __call__(self, u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        uc = torch.minimum(torch.maximum(u, self.lo[0]), self.hi[0])
        vc = torch.minimum(torch.maximum(v, self.lo[1]), self.hi[1])
        outside = torch.hypot(u - uc, v - vc)
        # grid_sample: the last grid coordinate indexes rows (u), the first columns (v).
        gu = 2 * (uc - self.lo[0]) / (self.hi[0] - self.lo[0]) - 1
        gv = 2 * (vc - self.lo[1]) / (self.hi[1] - self.lo[1]) - 1
        grid = torch.stack([gv.reshape(-1), gu.reshape(-1)], dim=-1)[None, :, None]
        val = torch.nn.functional.grid_sample(
            self.values, grid, mode="bilinear", align_corners=True
        )
        return val.reshape(u.shape) + outside


Sdf = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]


class ShapePrior:
    """Approximate signed distance of one category instance of a given size.

    Call with canonical-frame coordinates x, y, z (torch tensors of one shape, metres) for
    signed distances of that shape (negative inside, metres), or use ``distance`` with
    (..., 3) numpy points.
    """

    def __init__(self, category: str, size: np.ndarray) -> None:
        self.category = category
        self.size = np.asarray(size, dtype=float)
        builders = {
            "box": self._build_box,
            "can": self._build_can,
            "bottle": self._build_bottle,
            "bowl": self._build_bowl,
            "mug": self._build_mug,
        }
        if category not in builders:
            raise ValueError(f"no shape prior for category {category!r}")
        self._sdf = builders[category]()

    def __call__(self, x: torch.Tensor, y: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return self._sdf(x, y, z)

    def distance(self, points_obj: np.ndarray) -> np.ndarray:
        """(...) signed distances of (..., 3) canonical-frame points, metres."""
        p = torch.as_tensor(np.asarray(points_obj), dtype=torch.float32)
        return self._sdf(p[..., 0], p[..., 1], p[..., 2]).double().numpy()

    def _build_box(self) -> Sdf:
        hx, hy, hz = (float(v) for v in 0.5 * self.size)

        def sdf(x: torch.Tensor, y: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
            qx, qy, qz = x.abs() - hx, y.abs() - hy, z.abs() - hz
            outside = torch.sqrt(qx.clamp(min=0) ** 2 + qy.clamp(min=0) ** 2 + qz.clamp(min=0) ** 2)
            return outside + torch.maximum(torch.maximum(qx, qy), qz).clamp(max=0)

        return sdf

    def _revolved(self, profile_rz: np.ndarray, z_shift: float) -> Sdf:
        """sdf of the solid revolving ``profile_rz`` (construction frame, bottom at z = 0)
        about z, with the canonical origin ``z_shift`` above the construction origin."""
        pad = 0.01
        lo = np.array([0.0, profile_rz[:, 1].min() - pad])
        hi = np.array([profile_rz[:, 0].max() + pad, profile_rz[:, 1].max() + pad])
        grid = _Grid2D(lambda uv: polygon_sdf(uv, profile_rz), lo, hi)

        def sdf(x: torch.Tensor, y: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
            return grid(torch.hypot(x, y), z + z_shift)

        return sdf

    def _build_can(self) -> Sdf:
        radius, height = 0.5 * self.size[0], self.size[2]
        c = CHAMFER
        profile = np.array(
            [
                [0, 0],
                [radius - c, 0],
                [radius, c],
                [radius, height - c],
                [radius - c, height],
                [0, height],
            ]
        )
        return self._revolved(profile, 0.5 * height)

    def _build_bottle(self) -> Sdf:
        radius, height = 0.5 * self.size[0], self.size[2]
        body = BOTTLE_BODY_FRACTION * height
        shoulder = BOTTLE_SHOULDER_FRACTION * height
        neck, cap_r, cap = BOTTLE_NECK_RADIUS, BOTTLE_CAP_RADIUS, BOTTLE_CAP_HEIGHT
        t = np.linspace(0.0, 1.0, 5)[1:]
        shoulder_rz = np.column_stack(
            [neck + (radius - neck) * np.cos(t * np.pi / 2), body + shoulder * t]
        )
        outline = np.vstack(
            [
                [[radius - CHAMFER, 0.0], [radius, CHAMFER], [radius, body]],
                shoulder_rz,
                [[neck, height - cap], [cap_r, height - cap], [cap_r, height]],
            ]
        )
        profile = np.vstack([[0.0, 0.0], outline, [0.0, height]])
        return self._revolved(profile, 0.5 * height)

    def _build_bowl(self) -> Sdf:
        radius, height = 0.5 * self.size[0], self.size[2]
        floor_radius = BOWL_FLOOR_FRACTION * radius
        phi = np.linspace(0.0, np.pi / 2, 5)
        outer = np.column_stack(
            [floor_radius + (radius - floor_radius) * np.sin(phi), height * (1 - np.cos(phi))]
        )
        inner = _offset_curve(outer, BOWL_WALL)
        inner[-1, 1] = height
        profile = np.vstack([[0.0, 0.0], outer, inner[::-1], [0.0, inner[0, 1]]])
        return self._revolved(profile, 0.5 * height)

    def _build_mug(self) -> Sdf:
        sx, sy, height = self.size
        r_top = 0.5 * sy
        r_bottom = r_top / (1 + MUG_FLARE)
        floor, wall = MUG_FLOOR, MUG_WALL
        outer = np.array([[r_bottom + (r_top - r_bottom) * floor / height, floor], [r_top, height]])
        inner = _offset_curve(outer, wall)
        inner[:, 1] = outer[:, 1]
        profile = np.array(
            [[0.0, 0.0], [r_bottom, 0.0], outer[1], inner[1], inner[0], [0.0, floor]]
        )
        # The bbox runs from the body's far side (-r_top from the axis) to the handle's outer
        # face, so the body axis sits r_top - sx / 2 from the canonical origin.
        axis_x = float(r_top - 0.5 * sx)
        body = self._revolved(profile, 0.5 * height)

        z_top, z_bottom = height - MUG_HANDLE_GAP_TOP, MUG_HANDLE_BOTTOM
        s = np.linspace(0.0, np.pi, 11)
        half_span = 0.5 * (z_top - z_bottom)
        e = 2 / MUG_HANDLE_SQUARENESS
        z = 0.5 * (z_top + z_bottom) + half_span * np.sign(np.cos(s)) * np.abs(np.cos(s)) ** e
        wall_x = r_bottom + (z / height) * (r_top - r_bottom) - 0.5 * wall
        z_mid = 0.5 * (z_top + z_bottom)
        wall_x_mid = r_bottom + (z_mid / height) * (r_top - r_bottom) - 0.5 * wall
        reach = max(sx - r_top - wall_x_mid - 0.5 * MUG_HANDLE_THICKNESS, 0.0)
        x = wall_x + reach * np.abs(np.sin(s)) ** e
        # Handle centreline in canonical (x, z).
        line = np.column_stack([x + axis_x, z - 0.5 * height])
        pad = 0.01 + MUG_HANDLE_THICKNESS
        grid = _Grid2D(
            lambda uv: polyline_distance(uv, line) - 0.5 * MUG_HANDLE_THICKNESS,
            line.min(axis=0) - pad,
            line.max(axis=0) + pad,
        )
        half_width = 0.5 * MUG_HANDLE_WIDTH

        def sdf(x: torch.Tensor, y: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
            d_body = body(x - axis_x, y, z)
            d_xz = grid(x, z)
            d_y = y.abs() - half_width
            d_handle = torch.hypot(d_xz.clamp(min=0), d_y.clamp(min=0)) + torch.maximum(
                d_xz, d_y
            ).clamp(max=0)
            return torch.minimum(d_body, d_handle)

        return sdf


def _offset_curve(curve_rz: np.ndarray, distance: float) -> np.ndarray:
    """Offset an open (n, 2) polyline by ``distance`` to its left (inwards for a wall traced
    bottom to top on the outside), as the procedural bowl and mug walls are built."""
    tangent = np.gradient(curve_rz, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    left = np.column_stack([-tangent[:, 1], tangent[:, 0]])
    return curve_rz + distance * left
