"""The robot's own pixels in a depth frame, from its model at its joint state.

A real robot knows where its body is: its link shapes (``envs.arm_geometry``) placed by
forward kinematics at the joint angles its encoders report, and where its base is mounted.
A pixel is the robot's when its deprojected point lies within ``margin`` of a link's hull.
Nothing of the simulator's rendering (its segmentation buffer) is read, so perception can
be handed a frame without one.
"""

from __future__ import annotations

import numpy as np

from envs.arm_geometry import panda_model, points_on_arm
from perception.frames.capture import deproject

ARM_MARGIN = 0.015
"""A point this close to a link's hull is the link's, metres: the hulls hold the visual
meshes, and the depth sensor's noise and flying pixels at the arm's silhouette (a few
millimetres at a metre, docs/sensor.md) must not leave a fringe of arm behind."""


def arm_pixels(
    depth: np.ndarray,
    K: np.ndarray,
    T_world_cam: np.ndarray,
    shape_frames: np.ndarray,
    *,
    margin: float = ARM_MARGIN,
) -> np.ndarray:
    """(H, W) bool: the pixels whose depth point lies on the arm.

    Args:
        depth: (H, W) metres, 0 = no reading (such pixels are never the arm's: nothing
            says where they are).
        K: (3, 3) camera matrix.
        T_world_cam: (4, 4) camera pose, OpenCV convention.
        shape_frames: (L, 4, 4) world poses of the arm's hulls where it stands
            (``PandaModel.shape_frames`` of one configuration).
        margin: see ``ARM_MARGIN``.
    """
    depth = np.asarray(depth)
    out = np.zeros(depth.size, dtype=bool)
    # deproject keeps the pixels with depth in row-major order: those of flatnonzero.
    points = deproject(depth, K) @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]
    out[np.flatnonzero(depth.ravel() > 0)] = points_on_arm(points, shape_frames, margin)
    return out.reshape(depth.shape)


def panda_pixels(depth: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray, panda) -> np.ndarray:
    """``arm_pixels`` of ``panda`` (an ``envs.panda.Panda``) at the joint angles and finger
    opening it reports, its base where it is mounted."""
    frames = panda_model().panda_frames(
        panda, panda.joint_positions()[None], finger_width=panda.finger_width()
    )[0]
    return arm_pixels(depth, K, T_world_cam, frames)
