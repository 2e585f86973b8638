"""Symmetry maths on SO(3) for the specs of :mod:`perception.symmetry`.

An object pose ``R`` is equivalent to ``R g`` for every ``g`` in its symmetry group G (right
multiplication: g acts in the object frame). Three operations use that:

- the OT pairing of the flow: the equivalent of a target nearest to a noise sample,
  ``R1* = argmin_g d(R0, R1 g)``;
- fusion: mapping each candidate onto the representative nearest one reference candidate,
  so that candidates spread across equivalent modes can be averaged;
- the symmetry-aware rotation error of the NOCS protocol.

A continuous axis ``a`` is handled in closed form. With ``K = hat(a)`` and
``M = R0^T R1``, ``tr(M Exp(theta K)) = tr M + sin(theta) tr(MK) + (1 - cos theta) tr(MK^2)``
is maximal (the distance minimal) at ``theta* = atan2(tr(MK), -tr(MK^2))``. A flip doubles
the coset: ``R1 F`` is tried too and the nearer one kept.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from perception.so3 import Exp, geodesic_distance, hat
from perception.symmetry import Symmetry

__all__ = [
    "best_axis_angle",
    "group_matrices",
    "nearest_equivalent",
    "nearest_equivalent_by_category",
    "symmetric_rotation_error",
]


def group_matrices(
    symmetry: Symmetry, *, dtype: torch.dtype = torch.float32, device: torch.device | None = None
) -> torch.Tensor:
    """The elements of a finite symmetry group ('none' gives the identity alone).

    -> (G, 3, 3). Raises ValueError for a continuous axis (use the closed form instead).
    """
    return torch.as_tensor(symmetry.rotation_matrices(), dtype=dtype, device=device)


def _vec(values: Sequence[float], like: torch.Tensor) -> torch.Tensor:
    return torch.as_tensor(values, dtype=like.dtype, device=like.device)


def best_axis_angle(M: torch.Tensor, axis: torch.Tensor) -> torch.Tensor:
    """Angle theta maximising ``tr(M Exp(theta hat(axis)))``, i.e. the rotation about
    ``axis`` that brings ``R1 Exp(theta hat(axis))`` nearest ``R0`` when ``M = R0^T R1``.

    M: (..., 3, 3); axis: (3,) unit -> (...) radians in (-pi, pi].
    """
    K = hat(axis)
    MK = M @ K
    tr_mk = MK.diagonal(dim1=-2, dim2=-1).sum(-1)
    tr_mk2 = (MK @ K).diagonal(dim1=-2, dim2=-1).sum(-1)
    return torch.atan2(tr_mk, -tr_mk2)


def _score(reference: torch.Tensor, R: torch.Tensor) -> torch.Tensor:
    """``tr(reference^T R)``: larger is nearer (for rotations, cos of the angle is affine in it)."""
    return (reference * R).sum(dim=(-1, -2))


def _nearest_on_axis(R: torch.Tensor, reference: torch.Tensor, axis: torch.Tensor) -> torch.Tensor:
    theta = best_axis_angle(reference.transpose(-1, -2) @ R, axis)
    return R @ Exp(theta[..., None] * axis)


def nearest_equivalent(
    R: torch.Tensor, *, reference: torch.Tensor, symmetry: Symmetry
) -> torch.Tensor:
    """The symmetric equivalent ``R g`` of ``R`` nearest to ``reference`` (geodesic distance).

    For the OT pairing call it with ``R = R1`` (target) and ``reference = R0`` (noise); for
    fusion with ``R`` the candidates and ``reference`` the chosen mode. The equivalent is
    found by maximising ``tr(reference^T R g)``, which for rotations is the same as
    minimising the geodesic distance, and for any other 3 x 3 ``reference`` (a Euclidean
    flow's noise) minimises the Frobenius distance.

    R: (..., 3, 3); reference: (..., 3, 3), broadcastable -> (..., 3, 3).
    """
    R, reference = torch.broadcast_tensors(R, reference)
    if symmetry.kind == "axis":
        axis = _vec(symmetry.axis, R)
        best = _nearest_on_axis(R, reference, axis)
        if not symmetry.flip:
            return best
        flip = Exp(torch.pi * _vec(symmetry.flip_axis, R))
        best_flipped = _nearest_on_axis(R @ flip, reference, axis)
        flipped_nearer = _score(reference, best_flipped) > _score(reference, best)
        return torch.where(flipped_nearer[..., None, None], best_flipped, best)
    if symmetry.kind == "none":
        return R.clone()
    G = group_matrices(symmetry, dtype=R.dtype, device=R.device)
    equivalents = R[..., None, :, :] @ G  # (..., G, 3, 3)
    index = _score(reference[..., None, :, :], equivalents).argmax(dim=-1)
    picked = torch.take_along_dim(equivalents, index[..., None, None, None], dim=-3)
    return picked.squeeze(-3)


def nearest_equivalent_by_category(
    R: torch.Tensor,
    *,
    reference: torch.Tensor,
    category_index: torch.Tensor,
    symmetries: Sequence[Symmetry],
) -> torch.Tensor:
    """:func:`nearest_equivalent` for a batch whose rows belong to different categories.

    R, reference: (B, 3, 3); category_index: (B,) int into ``symmetries`` -> (B, 3, 3).
    """
    out = R.clone()
    for index in torch.unique(category_index).tolist():
        rows = category_index == index
        out[rows] = nearest_equivalent(
            R[rows], reference=reference[rows], symmetry=symmetries[index]
        )
    return out


def _angle_between(u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    # atan2 of |u x v| and u . v stays accurate at 0 and pi, where acos does not.
    cross = torch.linalg.vector_norm(torch.linalg.cross(u, v, dim=-1), dim=-1)
    return torch.atan2(cross, (u * v).sum(-1))


def symmetric_rotation_error(
    R_pred: torch.Tensor, R_gt: torch.Tensor, *, symmetry: Symmetry
) -> torch.Tensor:
    """Symmetry-aware rotation error of the NOCS protocol, in radians.

    - 'none': the geodesic angle;
    - 'discrete': the minimum geodesic angle over the group;
    - 'axis': the angle between the predicted and true axes (in the camera frame), with a
      flip the smaller of that angle and its supplement.

    For an axis this equals ``min_g d(R_pred, R_gt g)`` over the continuous group, so the
    error is a distance between symmetry classes; it also serves as the clustering distance
    of the fusion. R_pred, R_gt: (..., 3, 3), broadcastable -> (...).
    """
    if symmetry.kind == "axis":
        axis = _vec(symmetry.axis, R_pred)
        angle = _angle_between(R_pred @ axis, R_gt @ axis)
        return torch.minimum(angle, torch.pi - angle) if symmetry.flip else angle
    if symmetry.kind == "none":
        return geodesic_distance(R_pred, R_gt)
    G = group_matrices(symmetry, dtype=R_pred.dtype, device=R_pred.device)
    distances = geodesic_distance(R_pred[..., None, :, :], R_gt[..., None, :, :] @ G)
    return distances.min(dim=-1).values
