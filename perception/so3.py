"""Geometry of SO(3): exp and log maps, Haar sampling, distances, interpolation, conversions.

Every function accepts any leading batch dimensions ``...`` and works in float32 or float64.
Rotation vectors are axis * angle in radians. Quaternions name their order: ``quat_wxyz``.
``roma`` supplies the quaternion-based log (accurate near 0 and near pi) and the Procrustes
projection; this module adds what it lacks: an exp that is smooth at 0 for autograd and
forward-mode differentiation, a seeded Haar sampler, a distance accurate near pi and the
wxyz conversions.
"""

from __future__ import annotations

import roma
import torch

__all__ = [
    "Exp",
    "Log",
    "chordal_mean",
    "geodesic_distance",
    "geodesic_interpolate",
    "hat",
    "project_to_so3",
    "quat_wxyz_to_rotmat",
    "random_rotation",
    "rotmat_to_quat_wxyz",
    "vee",
]

# Below this squared angle the Taylor series of sin(x)/x and (1 - cos x)/x^2 are used: at
# 1e-4 rad^2 their next terms (x^6/5040, x^6/40320) are below float64 resolution.
_SMALL_ANGLE_SQ = 1e-4


def hat(w: torch.Tensor) -> torch.Tensor:
    """Skew-symmetric matrix of a 3-vector, ``hat(w) @ v == cross(w, v)``.

    w: (..., 3) -> (..., 3, 3).
    """
    x, y, z = w.unbind(-1)
    zero = torch.zeros_like(x)
    rows = (zero, -z, y, z, zero, -x, -y, x, zero)
    return torch.stack(rows, dim=-1).unflatten(-1, (3, 3))


def vee(W: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`hat`, taken on the skew part of ``W`` (tolerates round-off).

    W: (..., 3, 3) -> (..., 3).
    """
    S = 0.5 * (W - W.transpose(-1, -2))
    return torch.stack((S[..., 2, 1], S[..., 0, 2], S[..., 1, 0]), dim=-1)


def Exp(w: torch.Tensor) -> torch.Tensor:
    """Rotation matrix of a rotation vector (Rodrigues), smooth at the identity.

    The coefficients are written as functions of the squared angle so that first and
    higher derivatives are exact at ``w = 0`` (the likelihood differentiates ``R Exp(eps)``
    at ``eps = 0``).

    w: (..., 3) radians -> (..., 3, 3).
    """
    theta_sq = (w * w).sum(-1)
    small = theta_sq < _SMALL_ANGLE_SQ
    # Evaluate the closed form only on safe inputs, so that its gradient is never NaN.
    theta = torch.sqrt(torch.where(small, torch.ones_like(theta_sq), theta_sq))
    a_big = torch.sin(theta) / theta
    b_big = (1.0 - torch.cos(theta)) / (theta * theta)
    a_small = 1.0 - theta_sq / 6.0 + theta_sq * theta_sq / 120.0
    b_small = 0.5 - theta_sq / 24.0 + theta_sq * theta_sq / 720.0
    a = torch.where(small, a_small, a_big)[..., None, None]
    b = torch.where(small, b_small, b_big)[..., None, None]
    K = hat(w)
    eye = torch.eye(3, dtype=w.dtype, device=w.device)
    return eye + a * K + b * (K @ K)


def Log(R: torch.Tensor) -> torch.Tensor:
    """Rotation vector of a rotation matrix, angle in [0, pi].

    Goes through the unit quaternion (Markley's method, then atan2), which stays accurate
    near pi where the acos / sin formula loses precision. At exactly pi the sign of the
    axis is arbitrary.

    R: (..., 3, 3) -> (..., 3) radians.
    """
    return roma.rotmat_to_rotvec(R)


def geodesic_distance(R1: torch.Tensor, R2: torch.Tensor) -> torch.Tensor:
    """Angle of ``R1^T R2`` in [0, pi], accurate near 0 and near pi.

    R1, R2: (..., 3, 3), broadcastable -> (...) radians.
    """
    return torch.linalg.vector_norm(Log(R1.transpose(-1, -2) @ R2), dim=-1)


def geodesic_interpolate(R0: torch.Tensor, R1: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """Point at fraction ``s`` of the shortest geodesic, ``R0 Exp(s Log(R0^T R1))``.

    R0, R1: (..., 3, 3); s: (...) -> (..., 3, 3).
    """
    omega = Log(R0.transpose(-1, -2) @ R1)
    return R0 @ Exp(s[..., None] * omega)


def random_rotation(
    shape: tuple[int, ...],
    *,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Rotations drawn from the Haar (uniform) measure on SO(3).

    A normalised 4-D Gaussian is uniform on the unit sphere, hence a uniform quaternion.

    shape: the batch shape ``(...)`` -> (..., 3, 3).
    """
    q = torch.randn((*shape, 4), generator=generator, dtype=dtype, device=device)
    return quat_wxyz_to_rotmat(q / torch.linalg.vector_norm(q, dim=-1, keepdim=True))


def rotmat_to_quat_wxyz(R: torch.Tensor) -> torch.Tensor:
    """Unit quaternion (w, x, y, z) of a rotation matrix, sign chosen so that w >= 0.

    R: (..., 3, 3) -> (..., 4).
    """
    quat_wxyz = roma.quat_xyzw_to_wxyz(roma.rotmat_to_unitquat(R))
    return torch.where(quat_wxyz[..., :1] < 0, -quat_wxyz, quat_wxyz)


def quat_wxyz_to_rotmat(quat_wxyz: torch.Tensor) -> torch.Tensor:
    """Rotation matrix of a unit quaternion (w, x, y, z); the input is not renormalised.

    quat_wxyz: (..., 4) -> (..., 3, 3).
    """
    return roma.unitquat_to_rotmat(roma.quat_wxyz_to_xyzw(quat_wxyz))


def project_to_so3(M: torch.Tensor) -> torch.Tensor:
    """Nearest rotation in Frobenius norm (special orthogonal Procrustes):
    ``U diag(1, 1, det(U V^T)) V^T`` from the SVD ``M = U S V^T``.

    torch's 3 x 3 SVD is about 12 times faster on the CPU than roma's quaternion-eigenvector
    form (50 against 590 us for one matrix) and agrees with it to float rounding; fusion
    calls this once or twice per object.

    M: (..., 3, 3) -> (..., 3, 3).
    """
    U, _, Vh = torch.linalg.svd(M)
    sign = torch.det(U @ Vh)
    U = torch.cat((U[..., :2], U[..., 2:] * sign[..., None, None]), dim=-1)
    return U @ Vh


def chordal_mean(R: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
    """Chordal L2 mean: the rotation nearest the (weighted) average matrix.

    R: (..., M, 3, 3); weights: (..., M), non-negative, or None for equal weights
    -> (..., 3, 3).
    """
    if weights is None:
        mean = R.mean(dim=-3)
    else:
        w = weights / weights.sum(dim=-1, keepdim=True)
        mean = (w[..., None, None] * R).sum(dim=-3)
    return project_to_so3(mean)
