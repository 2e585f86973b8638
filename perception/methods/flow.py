"""The probability path of Riemannian flow matching on SO(3) x R^3, and its training loss.

State ``x = (R, t)``, time ``s`` in [0, 1] (0 noise, 1 data).

- Prior p0: ``R0`` Haar-uniform on SO(3), ``t0 ~ N(0, sigma^2 I)``.
- Path: ``R_s = R0 Exp(s Log(R0^T R1))``, ``t_s = (1 - s) t0 + s t1``.
- Target field, rotation part in the body frame: ``u_R = Log(R_s^T R1) / (1 - s)``,
  ``u_t = t1 - t0``. Along the geodesic ``R_s^T R1 = Exp((1 - s) Log(R0^T R1))``, so
  ``u_R = Log(R0^T R1)`` exactly; :func:`target_field` uses that form, which has no 1/(1 - s)
  blow-up near the data end.
- Loss: ``|v_R - u_R|^2 + lambda |v_t - u_t|^2``.

The symmetry-aware OT pairing replaces ``R1`` by its equivalent nearest ``R0`` before the
path is built (:func:`pair_targets`). This module holds no network: the training loop feeds
it the model's output.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch

from perception.so3 import Exp, Log, random_rotation
from perception.symmetry import Symmetry
from perception.symmetry_ops import nearest_equivalent_by_category

__all__ = [
    "PathSample",
    "cfm_loss",
    "pair_targets",
    "sample_path",
    "sample_prior",
    "sample_times",
    "target_field",
]


def sample_prior(
    shape: tuple[int, ...],
    *,
    sigma: float,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float32,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Draws from the prior: Haar rotations and Gaussian translations (normalised frame).

    shape: batch shape ``(...)`` -> R0 (..., 3, 3), t0 (..., 3).
    """
    R0 = random_rotation(shape, generator=generator, dtype=dtype)
    t0 = sigma * torch.randn((*shape, 3), generator=generator, dtype=dtype)
    return R0, t0


def sample_times(
    shape: tuple[int, ...],
    *,
    late_bias: float = 0.0,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """Training times in [0, 1) with density proportional to ``s ** late_bias``.

    ``late_bias = 0`` is uniform; a positive value favours s near 1, where the fine detail
    of the pose is decided. Drawn as ``u ** (1 / (1 + late_bias))`` with u uniform, and
    clamped below 1 so the path's end point is never its own target.

    -> shape.
    """
    u = torch.rand(shape, generator=generator, dtype=dtype)
    s = u ** (1.0 / (1.0 + late_bias))
    return s.clamp(max=1.0 - 1e-4)


def pair_targets(
    R0: torch.Tensor,
    R1: torch.Tensor,
    *,
    category_index: torch.Tensor,
    symmetries: Sequence[Symmetry],
) -> torch.Tensor:
    """Symmetry-aware Riemannian OT pairing: each noise sample's nearest equivalent target.

    ``R1* = argmin_g d(R0, R1 g)`` per row, with G the row's symmetry: its object's own
    group (a box whose short sides tie has 8), ``symmetries[category_index[row]]``.

    R0, R1: (B, 3, 3); category_index: (B,) index into ``symmetries`` -> R1* (B, 3, 3).
    """
    return nearest_equivalent_by_category(
        R1, reference=R0, category_index=category_index, symmetries=symmetries
    )


def target_field(
    R0: torch.Tensor, t0: torch.Tensor, R1: torch.Tensor, t1: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Conditional target velocity of the geodesic path (constant along it).

    R0, R1: (..., 3, 3); t0, t1: (..., 3) -> u_R (..., 3) body frame, u_t (..., 3).
    """
    return Log(R0.transpose(-1, -2) @ R1), t1 - t0


@dataclass(frozen=True)
class PathSample:
    """A point on the conditional path with its target velocity. Shapes (...)."""

    s: torch.Tensor
    """(...) time."""
    R_s: torch.Tensor
    """(..., 3, 3) rotation at time s."""
    t_s: torch.Tensor
    """(..., 3) translation at time s (normalised frame)."""
    u_R: torch.Tensor  # noqa: N815 (the maths' name)
    """(..., 3) body-frame rotational target velocity."""
    u_t: torch.Tensor
    """(..., 3) translational target velocity."""


def sample_path(
    R0: torch.Tensor, t0: torch.Tensor, R1: torch.Tensor, t1: torch.Tensor, s: torch.Tensor
) -> PathSample:
    """The path point at time s and its target field.

    R0, R1: (..., 3, 3); t0, t1: (..., 3); s: (...) -> :class:`PathSample`.
    """
    u_R, u_t = target_field(R0, t0, R1, t1)
    R_s = R0 @ Exp(s[..., None] * u_R)
    t_s = (1.0 - s[..., None]) * t0 + s[..., None] * t1
    return PathSample(s=s, R_s=R_s, t_s=t_s, u_R=u_R, u_t=u_t)


def cfm_loss(
    v_R: torch.Tensor,
    v_t: torch.Tensor,
    path: PathSample,
    *,
    translation_weight: float = 1.0,
) -> tuple[torch.Tensor, dict[str, float]]:
    """Conditional flow-matching loss ``mean(|v_R - u_R|^2 + lambda |v_t - u_t|^2)``.

    v_R, v_t: (..., 3) predicted velocities -> (scalar loss, {"rot": .., "trans": ..}).
    """
    rot = ((v_R - path.u_R) ** 2).sum(-1).mean()
    trans = ((v_t - path.u_t) ** 2).sum(-1).mean()
    loss = rot + translation_weight * trans
    return loss, {"rot": float(rot.detach()), "trans": float(trans.detach())}
