"""Refining a box's fused pose against its observed points.

The flow's candidates for a box are good to a few degrees when it is clearly oblong, and
diffuse when it is nearly a cube or a square tile: with 8 or 24 equivalent poses the fused
mode is an average over several of them (20-30 degrees off). A box is the one category
whose surface is known exactly from its estimated size, so the fused pose is refined by
Gauss-Newton on the points' distances to the box's faces (its signed distance function
taken face by face: each point belongs to the face it is nearest). The estimated size is
kept; the trimmed fit ignores points that are not on the box (a carton's gable top, a
neighbour's edge left in the mask).

The refinement is local (it converges from within about 30 degrees of a face-aligned pose)
and keeps a pose only when it lowers the trimmed residual.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from perception.evaluation.metrics import geodesic_angle
from perception.so3 import Exp

BOXES = frozenset({"box"})
"""Categories whose surface is their bounding box: the ones refined."""


@dataclass(frozen=True)
class BoxFit:
    """The outcome of :func:`refine_box_pose`."""

    T_cam_obj: np.ndarray
    """(4, 4) the refined pose (the input pose where ``accepted`` is False)."""
    rms_before_m: float
    """Trimmed RMS point-to-face distance at the input pose, metres."""
    rms_after_m: float
    """The same at the returned pose."""
    accepted: bool
    """Whether the refined pose replaced the input one."""


def _face_residuals(q: np.ndarray, half: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Object-frame points (N, 3), half extents (3,) -> residual (N,), face axis (N,),
    outward sign (N,). The face of a point is the one whose plane it is nearest to inside
    the box, or farthest beyond outside it (the max over axes of |q_k| - h_k)."""
    gap = np.abs(q) - half
    axis = np.argmax(gap, axis=1)
    rows = np.arange(len(q))
    sign = np.where(q[rows, axis] >= 0.0, 1.0, -1.0)
    return gap[rows, axis], axis, sign


def _trimmed_rms(r: np.ndarray, keep: float) -> float:
    n = max(1, int(round(keep * len(r))))
    return float(np.sqrt(np.mean(np.sort(r**2)[:n])))


def refine_box_pose(
    points_cam: np.ndarray,
    T_cam_obj: np.ndarray,
    size: np.ndarray,
    *,
    iterations: int = 15,
    keep: float = 0.8,
    damping: float = 1e-4,
    max_rotation_rad: float = 0.7,
) -> BoxFit:
    """Refine ``T_cam_obj`` (4, 4) of a box of extents ``size`` (3,) against its observed
    ``points_cam`` (N, 3), metres.

    Each iteration keeps the ``keep`` fraction of points nearest the surface, linearises
    their point-to-face residuals in a perturbation of the pose in the object's frame and
    takes the damped Gauss-Newton step. A result that turned more than
    ``max_rotation_rad`` from the input or did not lower the trimmed RMS is refused.
    """
    p = np.asarray(points_cam, dtype=np.float64)
    T0 = np.asarray(T_cam_obj, dtype=np.float64)
    half = 0.5 * np.asarray(size, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 6:
        raise ValueError(f"points_cam must be (N >= 6, 3), got {p.shape}")
    if T0.shape != (4, 4) or half.shape != (3,) or not np.all(half > 0):
        raise ValueError("T_cam_obj must be (4, 4) and size three positive extents")
    R, t = T0[:3, :3].copy(), T0[:3, 3].copy()
    n_keep = max(6, int(round(keep * len(p))))
    before = _trimmed_rms(_face_residuals((p - t) @ R, half)[0], keep)
    scale = float(np.max(half))  # translation in units of the box, so both blocks weigh alike
    for _ in range(iterations):
        q = (p - t) @ R  # R^T (p - t), row-wise
        r, axis, sign = _face_residuals(q, half)
        use = np.argsort(np.abs(r))[:n_keep]
        q, r, axis, sign = q[use], r[use], axis[use], sign[use]
        e = np.zeros_like(q)
        e[np.arange(len(q)), axis] = sign
        # q' = exp(w)^T (q - d) for R' = R exp(w), t' = t + R d: dr/dw = e x q, dr/dd = -e.
        J = np.concatenate((np.cross(e, q), -e * scale), axis=1)
        H = J.T @ J
        step = -np.linalg.solve(H + damping * np.trace(H) / 6.0 * np.eye(6), J.T @ r)
        R = R @ Exp(torch.from_numpy(step[:3])).numpy()
        t = t + R @ (step[3:] * scale)
        if np.linalg.norm(step) < 1e-7:
            break
    after = _trimmed_rms(_face_residuals((p - t) @ R, half)[0], keep)
    if not (
        np.all(np.isfinite(R))
        and after < before
        and geodesic_angle(T0[:3, :3], R) <= max_rotation_rad
    ):
        return BoxFit(T0.copy(), before, before, False)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return BoxFit(T, before, after, True)
