"""Shape priors: an approximate signed distance to an object known by its category, its
estimated size and, where the camera saw it, its observed points.

The planner never sees a mesh. Each category has a generic template parameterised by the
bbox size alone: a box; a can (a cylinder); a bottle (a body narrowing to a neck); a cup,
bowl or mug body (an open vessel with a nominal wall and floor); a mug's handle (a bar loop
from the body to the +x face). For the rotationally symmetric parts a radius profile r(z)
fitted to the observed points in the estimated object frame replaces the template's
(``grasping.profile``), and a mug's handle extent comes from the points beside its body.

Rotationally symmetric parts are an (r, z) profile polygon whose exact 2-D signed distance
is tabulated on a 1 mm grid once per plan, so that the millions of probe points of a plan
cost one bilinear lookup each (torch ``grid_sample``, float32).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from grasping.profile import (
    REVOLVED,
    VESSELS,
    HandleBar,
    RadiusProfile,
    body_axis_x,
    fit_handle,
    fit_profile,
    template_handle,
    template_profile,
)

GRID_STEP = 1e-3
"""Resolution of the tabulated signed distances, metres."""
VESSEL_WALL = 0.004
"""Wall of an open vessel, metres. The size does not tell it; a rim pinch opens 3 cm wider
than the wall it expects, so walls up to ~1.5 cm thicker still fit between its fingers."""
VESSEL_FLOOR = 0.006
"""Floor of an open vessel, metres (at most a third of its height)."""
SIMPLIFY_TOLERANCE = 5e-4
"""Largest deviation of the simplified profile polygon from the fitted one, metres: fewer
edges keep the per-plan tabulation cheap."""
CATEGORIES = (*REVOLVED, "box")
"""Categories with a shape prior."""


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


def simplify_polyline(line_uv: np.ndarray, tolerance: float) -> np.ndarray:
    """The (m, 2) subset of an open (n, 2) polyline's vertices (both ends kept) within
    ``tolerance`` of it everywhere (Ramer-Douglas-Peucker)."""
    keep = np.zeros(len(line_uv), dtype=bool)
    keep[[0, -1]] = True
    stack = [(0, len(line_uv) - 1)]
    while stack:
        a, b = stack.pop()
        if b <= a + 1:
            continue
        e, w = line_uv[b] - line_uv[a], line_uv[a + 1 : b] - line_uv[a]
        t = np.clip((w @ e) / max(float(e @ e), 1e-18), 0.0, 1.0)
        d = np.linalg.norm(w - t[:, None] * e, axis=1)
        k = int(np.argmax(d))
        if d[k] > tolerance:
            keep[a + 1 + k] = True
            stack += [(a, a + 1 + k), (a + 1 + k, b)]
    return line_uv[keep]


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
    """Approximate signed distance of one object of a category and a size.

    Call with canonical-frame coordinates x, y, z (torch tensors of one shape, metres) for
    signed distances of that shape (negative inside, metres), or use ``distance`` with
    (..., 3) numpy points. ``ShapePrior(category, size)`` is the size-only template;
    ``ShapePrior.from_points`` fits the profile (and a mug's handle) to observed points.
    """

    def __init__(
        self,
        category: str,
        size: np.ndarray,
        *,
        profile: RadiusProfile | None = None,
        handle: HandleBar | None = None,
    ) -> None:
        """
        Args:
            category: a name in ``CATEGORIES``.
            size: (3,) bbox extents of the canonical frame, metres.
            profile: the body's radius profile (rotationally symmetric categories); the
                template's if None.
            handle: a mug's handle; the template's if None.
        """
        if category not in CATEGORIES:
            raise ValueError(f"no shape prior for category {category!r}")
        self.category = category
        self.size = np.asarray(size, dtype=float)
        self.axis_x = body_axis_x(category, self.size)
        """Canonical x of the body's axis (0 except for a mug)."""
        self.profile: RadiusProfile | None = None
        """The body's outer radius profile (None for a box)."""
        self.handle: HandleBar | None = None
        """A mug's handle (None otherwise)."""
        self.wall = VESSEL_WALL if category in VESSELS else 0.0
        """The vessel's wall, metres (0 for a solid)."""
        if category in REVOLVED:
            self.profile = profile or template_profile(category, self.size)
        if category == "mug":
            self.handle = handle or template_handle(self.size)
        self._sdf = self._build_box() if category == "box" else self._build_revolved()

    @classmethod
    def from_points(cls, category: str, size: np.ndarray, points_obj: np.ndarray) -> ShapePrior:
        """The prior with its profile (and a mug's handle) fitted to observed points.

        Args:
            category, size: as for the constructor.
            points_obj: (N, 3) observed points of the object in its estimated canonical
                frame, metres; with none, or for a box, this is the template.
        """
        points_obj = np.asarray(points_obj, dtype=float).reshape(-1, 3)
        if category not in REVOLVED or len(points_obj) == 0:
            return cls(category, size)
        profile = fit_profile(category, size, points_obj)
        handle = fit_handle(size, profile, points_obj) if category == "mug" else None
        return cls(category, size, profile=profile, handle=handle)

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

    def _profile_polygon(self) -> np.ndarray:
        """(n, 2) closed (r, z) polygon of the body, construction frame (bottom at z = 0):
        the outer profile, and for a vessel the wall's inside back down to the floor."""
        height = self.size[2]
        outer = np.column_stack([self.profile.radius, self.profile.z + 0.5 * height])
        outer = simplify_polyline(outer, SIMPLIFY_TOLERANCE)
        if self.category not in VESSELS:
            return np.vstack([[0.0, 0.0], outer, [0.0, height]])
        floor = min(VESSEL_FLOOR, height / 3)
        z_in = np.concatenate([[floor], outer[outer[:, 1] > floor, 1]])
        r_out = np.interp(z_in, outer[:, 1], outer[:, 0])
        r_in = np.maximum(r_out - self.wall, 0.3 * r_out)
        inner = np.column_stack([r_in, z_in])[::-1]
        return np.vstack([[0.0, 0.0], outer, inner, [0.0, floor]])

    def _build_revolved(self) -> Sdf:
        polygon = self._profile_polygon()
        pad = 0.01
        lo = np.array([0.0, -pad])
        hi = np.array([polygon[:, 0].max() + pad, self.size[2] + pad])
        grid = _Grid2D(lambda uv: polygon_sdf(uv, polygon), lo, hi)
        axis_x, z_shift = self.axis_x, 0.5 * self.size[2]

        def body(x: torch.Tensor, y: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
            return grid(torch.hypot(x - axis_x, y), z + z_shift)

        if self.handle is None:
            return body
        handle = self._build_handle()
        if handle is None:
            return body

        def sdf(x: torch.Tensor, y: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
            return torch.minimum(body(x, y, z), handle(x, y, z))

        return sdf

    def handle_centreline(self) -> np.ndarray | None:
        """(4, 2) canonical (x, z) centreline of a mug's handle bar: from the body wall at
        its lower attachment out to the +x face, up, and back to the wall; None where the
        body leaves no room for one (the size is the body's alone)."""
        h = self.handle
        x_out = 0.5 * self.size[0] - 0.5 * h.thickness
        wall = self.axis_x + self.profile.at(np.array([h.z_lo, h.z_hi])) - 0.5 * self.wall
        if x_out <= wall.max() + 0.5 * h.thickness:
            return None
        return np.array([[wall[0], h.z_lo], [x_out, h.z_lo], [x_out, h.z_hi], [wall[1], h.z_hi]])

    def _build_handle(self) -> Sdf | None:
        line = self.handle_centreline()
        if line is None:
            return None
        half_thickness = 0.5 * self.handle.thickness
        pad = 0.01 + self.handle.thickness
        grid = _Grid2D(
            lambda uv: polyline_distance(uv, line) - half_thickness,
            line.min(axis=0) - pad,
            line.max(axis=0) + pad,
        )
        half_width = 0.5 * self.handle.width

        def sdf(x: torch.Tensor, y: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
            d_xz = grid(x, z)
            d_y = y.abs() - half_width
            return torch.hypot(d_xz.clamp(min=0), d_y.clamp(min=0)) + torch.maximum(
                d_xz, d_y
            ).clamp(max=0)

        return sdf
