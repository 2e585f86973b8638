"""Depth-image clean-up before depth points are trusted as obstacles.

Stereo and time-of-flight cameras return *flying pixels* at depth discontinuities: pixels
whose depth lies between the nearer surface and the farther one, a thin veil of points in
free space beside every silhouette (``envs.sensor.DepthSensor`` models them). Planning
treats every observed point as an obstacle, so such a veil beside an object blocks the
fingers' path to it. ``flying_pixels`` finds them the usual way: a pixel whose two
opposite neighbours (left and right, or above and below) are one nearer and one farther
than it, each by more than the jump threshold, lies on no surface.
"""

from __future__ import annotations

import numpy as np

FLYING_JUMP = 0.01
"""Least depth step to each of two opposite neighbours that marks a flying pixel, metres."""
FLYING_JUMP_RELATIVE = 0.02
"""The step grows with depth (stereo noise does, with its square): 2% of the pixel's depth,
about four times the D435 model's axial noise at 1 m at our camera's resolution, far less
than the gap between an object and what lies behind it."""


def flying_pixels(
    depth: np.ndarray, jump: float = FLYING_JUMP, relative: float = FLYING_JUMP_RELATIVE
) -> np.ndarray:
    """(H, W) bool: the valid pixels of ``depth`` (metres, 0 = no return) that lie between
    two opposite 4-neighbours, one nearer and one farther by more than
    ``max(jump, relative * depth)``.

    A neighbour without a return does not count (a pixel beside a hole is not flying).
    """
    depth = np.asarray(depth, dtype=np.float32)
    if depth.ndim != 2:
        raise ValueError(f"depth must be (H, W), got shape {depth.shape}")
    if not jump > 0 or not relative >= 0:
        raise ValueError(f"need jump > 0 m and relative >= 0, got {jump} and {relative}")
    valid = depth > 0
    padded = np.pad(depth, 1, mode="constant")
    centre = padded[1:-1, 1:-1]
    step = np.maximum(jump, relative * centre)
    flying = np.zeros(depth.shape, dtype=bool)
    for (dv0, du0), (dv1, du1) in (((0, -1), (0, 1)), ((-1, 0), (1, 0))):
        a = padded[1 + dv0 : padded.shape[0] - 1 + dv0, 1 + du0 : padded.shape[1] - 1 + du0]
        b = padded[1 + dv1 : padded.shape[0] - 1 + dv1, 1 + du1 : padded.shape[1] - 1 + du1]
        both = (a > 0) & (b > 0)
        between = ((a < centre - step) & (b > centre + step)) | (
            (b < centre - step) & (a > centre + step)
        )
        flying |= both & between
    return flying & valid
