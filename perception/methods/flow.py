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

import math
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
    "warm_start",
    "warm_start_log_density",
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


def warm_start(
    R_prev: torch.Tensor,
    t_prev: torch.Tensor,
    *,
    num_candidates: int,
    start: float,
    sigma: float,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """States at time ``start`` on the paths from the prior to a previous estimate.

    Each candidate picks one of the J previous poses at random and takes the path point a
    fresh prior draw would reach at ``start`` on its way there: ``R_s = R0 Exp(s Log(R0^T
    R_j))`` (drawn as ``R_j Exp((1 - s) w)`` with w Haar in exponential coordinates, the
    same law), ``t_s = (1 - s) t0 + s t_j``. That is the training path's marginal with the
    previous pose as the data point, so the flow from ``start`` to 1 only has to correct for
    how the object moved (a tracker's warm start, GenPose's re-noising at a partial time).

    R_prev: (B, J, 3, 3); t_prev: (B, J, 3) normalised -> R_s (B, M, 3, 3), t_s (B, M, 3)
    and their log density (B, M) (:func:`warm_start_log_density`).
    """
    B, J = t_prev.shape[:2]
    shape = (B, num_candidates)
    dtype = t_prev.dtype
    # Along the geodesic, R_j^T R_s = Exp((1 - s) Log(R_j^T R0)), and R_j^T R0 is Haar
    # when R0 is: its rotation vector is drawn directly, from a uniform unit quaternion
    # (angle 2 atan2(|v|, |w|), axis v / |v|), with no matrix logarithm. The draws are
    # made in sample_prior's order (quaternion, then translation).
    q = torch.randn((*shape, 4), generator=generator, dtype=dtype)
    t0 = sigma * torch.randn((*shape, 3), generator=generator, dtype=dtype)
    pick = torch.randint(0, J, shape, generator=generator)
    v = q[..., 1:] * torch.where(q[..., :1] < 0, -1.0, 1.0)
    norm = torch.linalg.vector_norm(v, dim=-1, keepdim=True)
    angle = 2.0 * torch.atan2(norm, q[..., :1].abs())
    omega = angle * v / norm.clamp_min(1e-12)
    R_j = torch.gather(R_prev, 1, pick[..., None, None].expand(*shape, 3, 3))
    t_j = torch.gather(t_prev, 1, pick[..., None].expand(*shape, 3))
    R_s = R_j @ Exp((1.0 - start) * omega)
    t_s = (1.0 - start) * t0 + start * t_j
    log_q = warm_start_log_density(R_s, t_s, R_prev, t_prev, start=start, sigma=sigma)
    return R_s, t_s, log_q


def _angle(Q: torch.Tensor) -> torch.Tensor:
    """Rotation angle in [0, pi] of Q (..., 3, 3): ``atan2(|vee(Q - Q^T)| / 2, (tr Q - 1) / 2)``,
    accurate at 0 and pi and a few times cheaper than the rotation vector."""
    skew = torch.stack(
        (Q[..., 2, 1] - Q[..., 1, 2], Q[..., 0, 2] - Q[..., 2, 0], Q[..., 1, 0] - Q[..., 0, 1]), -1
    )
    cos = 0.5 * (Q.diagonal(dim1=-2, dim2=-1).sum(-1) - 1.0)
    return torch.atan2(0.5 * torch.linalg.vector_norm(skew, dim=-1), cos)


def _log_sinc_sq_half(theta: torch.Tensor) -> torch.Tensor:
    """``log (sin(theta / 2) / (theta / 2))^2``, the Haar measure's volume factor in
    exponential coordinates (``2 (1 - cos theta) / theta^2``), stable at 0."""
    return 2.0 * torch.log(torch.sinc(theta / (2.0 * math.pi)))


def warm_start_log_density(
    R_s: torch.Tensor,
    t_s: torch.Tensor,
    R_prev: torch.Tensor,
    t_prev: torch.Tensor,
    *,
    start: float,
    sigma: float,
) -> torch.Tensor:
    """Log density of :func:`warm_start`'s states (w.r.t. Haar volume x normalised units^3).

    A mixture over the J previous poses with equal weights. For one pose ``(R_j, t_j)``:
    ``t_s ~ N(s t_j, ((1 - s) sigma)^2 I)``; and since ``R_j^T R_s = Exp((1 - s) Log(R_j^T
    R0))``, R_s is a Haar draw pulled toward R_j by the factor c = 1 - s in exponential
    coordinates around R_j, so at angle phi = |Log(R_j^T R_s)| < c pi its density relative
    to Haar is ``f(phi / c) / (c^3 f(phi))`` with ``f(theta) = 2 (1 - cos theta) /
    theta^2`` (zero beyond c pi). Relative to Haar, the rotation part's log is
    ``-3 log c + log f(phi / c) - log f(phi)`` on top of the Haar term's ``-log 8 pi^2``.

    R_s: (B, M, 3, 3); t_s: (B, M, 3); R_prev: (B, J, 3, 3); t_prev: (B, J, 3) -> (B, M).
    """
    c = 1.0 - start
    phi = _angle(R_prev[:, None].transpose(-1, -2) @ R_s[:, :, None])  # (B, M, J)
    log_rot = (
        -math.log(8.0 * math.pi**2)
        - 3.0 * math.log(c)
        + _log_sinc_sq_half(phi / c)
        - _log_sinc_sq_half(phi)
    )
    log_rot = torch.where(phi < c * math.pi, log_rot, torch.full_like(log_rot, -math.inf))
    spread = c * sigma
    offset = t_s[:, :, None] - start * t_prev[:, None]
    log_trans = -0.5 * (offset * offset).sum(-1) / spread**2 - 1.5 * math.log(
        2.0 * math.pi * spread**2
    )
    J = t_prev.shape[1]
    return torch.logsumexp(log_rot + log_trans, dim=-1) - math.log(J)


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
