"""Does a grasp close on an object? Probe the gripper against a category shape prior.

A parallel-jaw grasp, posed in the object's frame, holds the object if

- the closing line between the open fingers passes through the object (the fingers meet
  something when they close),
- neither open finger starts inside the object (the fingers slide past the object on the
  approach instead of landing on it), and
- the hand's front face stays clear of it (the grasp is not deeper than the fingers).

The first and last points of the object along the closing line are where the fingers touch;
the scoring compares them with where the template expects them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from grasping.gripper import closing_line_u, probe_basis
from grasping.shapes import ShapePrior


@dataclass(frozen=True)
class Closure:
    """Result of probing grasps; every field has the grasps' batch shape (...)."""

    closes: np.ndarray
    """True where the grasp closes on the object (line hit, fingers and palm clear)."""
    contact_lo: np.ndarray
    """Grasp-frame y of the first object point on the closing line (right finger's contact),
    metres; NaN where the line misses the object."""
    contact_hi: np.ndarray
    """Grasp-frame y of the last object point (left finger's contact), metres; NaN on a miss."""


def check_closure(
    *,
    T_obj_grasp: np.ndarray,
    opening: np.ndarray,
    shape: ShapePrior,
    clearance: float = 1e-3,
) -> Closure:
    """Probe grasps against a shape prior.

    Args:
        T_obj_grasp: (..., 4, 4) grasp poses in the object's canonical frame.
        opening: (...) finger opening of each grasp before closing, metres (broadcast
            against the batch shape of ``T_obj_grasp``).
        shape: the object's shape prior (canonical frame).
        clearance: how far outside the object the open fingers and the palm must stay,
            metres.
    """
    batch = T_obj_grasp.shape[:-2]
    half = 0.5 * np.broadcast_to(np.asarray(opening, dtype=float), batch).reshape(-1)
    T = torch.as_tensor(T_obj_grasp.reshape(-1, 4, 4), dtype=torch.float32)
    base, shift, num_line, _ = probe_basis()
    # Probes are affine in the opening, so R @ probe = R @ base + (w / 2) R @ shift: two
    # plain matrix products over all grasps at once instead of a batch of tiny ones.
    R = T[:, :3, :3].reshape(-1, 3)
    basis = torch.as_tensor(np.concatenate([base, shift]).T, dtype=torch.float32)
    moved = (R @ basis).reshape(len(T), 3, 2, -1)
    h = torch.as_tensor(half, dtype=torch.float32)[:, None, None]
    points = moved[:, :, 0] + h * moved[:, :, 1] + T[:, :3, 3, None]
    sdf = shape(points[:, 0], points[:, 1], points[:, 2]).numpy()
    inside = sdf[:, :num_line] < 0.0
    clear = np.all(sdf[:, num_line:] > clearance, axis=1)
    hit = inside.any(axis=1)
    t = half[:, None] * closing_line_u()[None]
    t_lo = np.where(inside, t, np.inf).min(axis=1)
    t_hi = np.where(inside, t, -np.inf).max(axis=1)
    # A finger that starts on the object shows up as the line's end point being inside too.
    ends_clear = ~inside[:, 0] & ~inside[:, -1]
    closes = hit & clear & ends_clear
    return Closure(
        closes=closes.reshape(batch),
        contact_lo=np.where(hit, t_lo, np.nan).reshape(batch),
        contact_hi=np.where(hit, t_hi, np.nan).reshape(batch),
    )
