"""Initial rotations for template alignment: principal axes x cube group / symmetry.

The principal axes of an object's observed points say little about which template axis is
which, or its sign; every assignment (a rotation of the cube group) is a hypothesis, and a
category's symmetry makes some of them the same hypothesis.
"""

from __future__ import annotations

import itertools

import numpy as np

from perception.symmetry import Symmetry


def _cube_group() -> np.ndarray:
    """(24, 3, 3) signed permutation matrices of determinant +1."""
    mats = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((-1.0, 1.0), repeat=3):
            Q = np.zeros((3, 3))
            Q[range(3), perm] = signs
            if np.linalg.det(Q) > 0:
                mats.append(Q)
    return np.stack(mats)


def hat(v: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3, 3) cross-product matrices."""
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([z, -w, y, w, z, -x, -y, x, z], axis=-1).reshape(*v.shape[:-1], 3, 3)


def exp_so3(w: np.ndarray) -> np.ndarray:
    """Rodrigues: (3,) rotation vector (rad) -> (3, 3)."""
    angle = np.linalg.norm(w)
    if angle < 1e-12:
        return np.eye(3)
    K = hat(w / angle)
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)


def initial_rotations(symmetry: Symmetry, yaws_per_quarter: int) -> np.ndarray:
    """(H, 3, 3) rotations Q, relative to the principal axes, one per distinct hypothesis."""
    cube = _cube_group()
    kept: list[np.ndarray] = []
    if symmetry.kind == "axis":
        # Only where the axis points matters (up to sign with a flip).
        axis = np.asarray(symmetry.axis, dtype=np.float64)
        for Q in cube:
            d = Q @ axis
            if not any(
                np.allclose(d, K @ axis) or (symmetry.flip and np.allclose(d, -(K @ axis)))
                for K in kept
            ):
                kept.append(Q)
        return np.stack(kept)
    group = symmetry.rotation_matrices()
    for Q in cube:
        if not any(np.allclose(Q @ g, K, atol=1e-6) for K in kept for g in group):
            kept.append(Q)
    yaws = np.arange(yaws_per_quarter) * (0.5 * np.pi / yaws_per_quarter)
    return np.stack([Q @ exp_so3(np.array([0.0, 0.0, a])) for Q in kept for a in yaws])


def principal_axes(points: np.ndarray) -> np.ndarray:
    """(3, 3) right-handed principal axes (columns, descending variance) of (N, 3) points."""
    _, vecs = np.linalg.eigh(np.cov(points.T))
    E = vecs[:, ::-1].copy()
    if np.linalg.det(E) < 0:
        E[:, 2] *= -1
    return E
