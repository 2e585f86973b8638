"""The table plane of a depth frame: batched RANSAC, a least-squares refit, and its extent.

Planes are (4,) arrays (n, d) with n a unit normal and n.x + d = 0 for points x on them;
points are (N, 3) metres in the camera frame (OpenCV: x right, y down, z forward).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

_CELL = 0.01
"""Cell of the grid the table's extent is rasterised on, metres."""


def fit_table_plane(
    points: np.ndarray,
    up_cam: np.ndarray | None,
    *,
    distance: float,
    iterations: int,
    sample: int,
    min_fraction: float,
    up_tolerance: float,
    rng: np.random.Generator,
) -> tuple[np.ndarray | None, str]:
    """The table's plane (n, d) with n pointing up, or (None, why not).

    Args:
        points: (N, 3) camera-frame points, metres.
        up_cam: (3,) world +z in the camera frame, or None: then the table is the plane
            holding the most points, its normal turned towards the camera.
        distance: inlier distance, metres.
        iterations: hypotheses, all scored in one batch on ``sample`` drawn points.
        min_fraction: the plane must hold this fraction of ``points``.
        up_tolerance: with ``up_cam``, largest normal-to-up angle, rad.
        rng: the draws.
    """
    subset = points[rng.integers(len(points), size=min(sample, len(points)))]
    triples = subset[rng.integers(len(subset), size=(iterations, 3))]
    normal = np.cross(triples[:, 1] - triples[:, 0], triples[:, 2] - triples[:, 0])
    length = np.linalg.norm(normal, axis=1)
    ok = length > 1e-9
    normal = normal[ok] / length[ok, None]
    origin = triples[ok, 0]
    # Orient each normal towards the camera (the origin): the table's top faces it.
    flip = np.sum(normal * origin, axis=1) > 0
    normal[flip] *= -1
    if up_cam is not None:
        normal[np.sum(normal * up_cam, axis=1) < 0] *= -1
        ok = normal @ up_cam > math.cos(up_tolerance)
        normal, origin = normal[ok], origin[ok]
    if len(normal) == 0:
        return None, "no horizontal plane among the RANSAC hypotheses"
    offset = -np.sum(normal * origin, axis=1)
    # Written out rather than a matrix product: BLAS threads fighting over a busy machine
    # cost more than the product itself.
    signed = offset + subset[:, :1] * normal[:, 0]
    signed += subset[:, 1:2] * normal[:, 1]
    signed += subset[:, 2:] * normal[:, 2]
    scores = np.count_nonzero(np.abs(signed) < distance, axis=0)
    best = int(np.argmax(scores))
    plane = np.append(normal[best], offset[best])
    # Two least-squares refits on all points: RANSAC's three points carry their noise.
    for _ in range(2):
        inliers = points[np.abs(signed_distance(points, plane)) < distance]
        if len(inliers) < 3:
            break
        centre = inliers.mean(axis=0)
        _, vectors = np.linalg.eigh(np.cov((inliers - centre).T))
        n = vectors[:, 0] * (1.0 if vectors[:, 0] @ plane[:3] > 0 else -1.0)
        plane = np.append(n, -n @ centre)
    count = int(np.count_nonzero(np.abs(signed_distance(points, plane)) < distance))
    if count < min_fraction * len(points):
        return None, (
            f"the best plane holds {count} of {len(points)} points (< {100 * min_fraction:.0f}%)"
        )
    if up_cam is not None and plane[:3] @ up_cam < math.cos(up_tolerance):
        return None, "the refitted plane is not horizontal"
    if plane[3] <= 0:
        return None, "the camera is below the plane"
    return plane.astype(np.float64), ""


def signed_distance(points: np.ndarray, plane: np.ndarray) -> np.ndarray:
    """(...,) signed distance of (..., 3) points to ``plane`` (4,), metres (positive on the
    normal's side); written out rather than ``points @ n``, which may start BLAS threads."""
    n = plane[:3]
    return points[..., 0] * n[0] + points[..., 1] * n[1] + points[..., 2] * n[2] + plane[3]


def table_region(
    table_points: np.ndarray, query: np.ndarray, plane: np.ndarray, margin: float
) -> np.ndarray:
    """(M,) bool: which ``query`` points (M, 3) project, along the plane's normal, into
    the convex hull of ``table_points`` (the table seen, (T, 3)) grown by ``margin`` m."""
    if len(table_points) < 3 or len(query) == 0:
        return np.zeros(len(query), bool)
    n = plane[:3]
    e1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    basis = np.stack([e1, np.cross(n, e1)], axis=1)
    table_2d = np.stack([signed_distance(table_points, np.append(e, 0.0)) for e in basis.T], 1)
    query_2d = np.stack([signed_distance(query, np.append(e, 0.0)) for e in basis.T], 1)
    low = table_2d.min(axis=0) - margin - _CELL
    cells = np.ceil((table_2d.max(axis=0) + margin + _CELL - low) / _CELL).astype(int) + 1
    hull = cv2.convexHull(((table_2d - low) / _CELL).astype(np.float32))
    grid = np.zeros((cells[1], cells[0]), np.uint8)
    cv2.fillConvexPoly(grid, np.round(hull).astype(np.int32), 1)
    grow = 2 * math.ceil(margin / _CELL) + 1
    grid = cv2.dilate(grid, np.ones((grow, grow), np.uint8))
    ij = np.floor((query_2d - low) / _CELL).astype(int)
    inside = (ij >= 0).all(axis=1) & (ij[:, 0] < cells[0]) & (ij[:, 1] < cells[1])
    out = np.zeros(len(query), bool)
    out[inside] = grid[ij[inside, 1], ij[inside, 0]] > 0
    return out
