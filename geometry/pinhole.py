"""The pinhole camera in numpy: depth images to camera-frame points.

Camera frame: OpenCV (x right, y down, z forward), metres; ``K`` the (3, 3) camera matrix.
"""

from __future__ import annotations

import numpy as np

__all__ = ["points_image"]


def points_image(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(H, W, 3) float32 camera-frame points of a (H, W) depth image, metres along the
    optical axis (0 where depth is 0: no reading)."""
    h, w = depth.shape
    u = ((np.arange(w) - K[0, 2]) / K[0, 0]).astype(np.float32)[None, :]
    v = ((np.arange(h) - K[1, 2]) / K[1, 1]).astype(np.float32)[:, None]
    d = depth.astype(np.float32, copy=False)
    return np.stack(np.broadcast_arrays(u * d, v * d, d), axis=-1)
