"""Log-likelihood of sampled poses by the instantaneous change of variables.

Along a sampling path, ``log p1(x1) = log p0(x0) - integral_0^1 div v(x_s, s) ds``.

The tangent space of SO(3) x R^3 is 6-D. In the body-frame basis ``E_i(R) = R hat(e_i)``
(orthonormal for the metric in which a rotation vector's norm is its angle) the divergence
is ``sum_i d/d eps_i v_i(R Exp(eps_R), t + eps_t)`` at ``eps = 0``: left-invariant fields on
SO(3) are themselves divergence-free, so no correction term appears. The derivative only
needs ``Exp`` to first order, so the perturbation is applied as ``R (I + hat(eps_R))``,
which has the same derivative at 0 and skips the Rodrigues formula.

- ``exact``: the trace of the full 6 x 6 Jacobian (one backward pass over six replicas).
- ``hutchinson``: ``z . (J^T z)`` with one Rademacher probe per sample (unbiased, one VJP).

The prior is ``p0(R, t) = 1 / (8 pi^2) * N(t; 0, sigma^2 I)``: 8 pi^2 is the volume of SO(3)
in that metric.
"""

from __future__ import annotations

import math
from functools import partial
from typing import Literal

import torch

from perception.so3 import hat
from perception.solver import Solution, SolverMethod, VelocityField, solve

__all__ = [
    "DivergenceMethod",
    "exact_divergence",
    "hutchinson_divergence",
    "log_prior",
    "solve_with_log_likelihood",
]

DivergenceMethod = Literal["exact", "hutchinson"]

LOG_HAAR = -math.log(8.0 * math.pi**2)
"""Log density of the uniform distribution on SO(3) (volume 8 pi^2)."""


def log_prior(t0: torch.Tensor, *, sigma: float) -> torch.Tensor:
    """``log p0(R0, t0)``: the Haar term plus an isotropic Gaussian on t0.

    t0: (..., 3) normalised frame -> (...).
    """
    gauss = -0.5 * (t0 * t0).sum(-1) / sigma**2 - 1.5 * math.log(2.0 * math.pi * sigma**2)
    return LOG_HAAR + gauss


def _perturbed_field(field: VelocityField, R: torch.Tensor, t: torch.Tensor, s: float):
    """The field as a function of a tangent perturbation ``eps (..., 6)`` at (R, t)."""

    def f(eps: torch.Tensor) -> torch.Tensor:
        eye = torch.eye(3, dtype=R.dtype)
        v_R, v_t = field(R @ (eye + hat(eps[..., :3])), t + eps[..., 3:], s)
        return torch.cat((v_R, v_t), dim=-1)

    return f


def _split(v: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    return v[..., :3].detach(), v[..., 3:].detach()


def _grad(output: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
    # A field that ignores its input (e.g. constant) leaves no graph to eps: zero divergence.
    if not output.requires_grad:
        return torch.zeros_like(eps)
    (grad,) = torch.autograd.grad(output, eps, allow_unused=True)
    return torch.zeros_like(eps) if grad is None else grad


def exact_divergence(
    field: VelocityField, R: torch.Tensor, t: torch.Tensor, s: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The field and its exact divergence on SO(3) x R^3.

    The batch is replicated six times and copy i is perturbed along direction i only; one
    backward pass of ``sum_i v_i(copy i)`` then yields every diagonal Jacobian entry
    (the copies do not interact). On a CPU this is several times faster than six separate
    VJPs or than forward-mode AD.

    R: (..., 3, 3); t: (..., 3) -> v_R (..., 3), v_t (..., 3), div (...).
    """
    R6 = R.expand(6, *R.shape)
    t6 = t.expand(6, *t.shape)
    with torch.enable_grad():
        eps = torch.zeros((6, *t.shape[:-1], 6), dtype=t.dtype, requires_grad=True)
        v = _perturbed_field(field, R6, t6, s)(eps)
        grad = _grad(torch.diagonal(v, dim1=0, dim2=-1).sum(), eps)
    div = torch.diagonal(grad, dim1=0, dim2=-1).sum(-1)
    return (*_split(v[0]), div)


def hutchinson_divergence(
    field: VelocityField,
    R: torch.Tensor,
    t: torch.Tensor,
    s: float,
    *,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The field and a one-probe Hutchinson estimate of its divergence, ``z . (J^T z)``.

    z is Rademacher (+-1 entries), drawn fresh at every call; one VJP per call.
    R: (..., 3, 3); t: (..., 3) -> v_R (..., 3), v_t (..., 3), div (...).
    """
    z = torch.randint(0, 2, (*t.shape[:-1], 6), generator=generator).to(t.dtype) * 2.0 - 1.0
    with torch.enable_grad():
        eps = torch.zeros(z.shape, dtype=t.dtype, requires_grad=True)
        v = _perturbed_field(field, R, t, s)(eps)
        grad = _grad((v * z).sum(), eps)
    return (*_split(v), (z * grad).sum(-1))


def solve_with_log_likelihood(
    field: VelocityField,
    R0: torch.Tensor,
    t0: torch.Tensor,
    *,
    sigma: float,
    steps: int,
    method: SolverMethod = "euler",
    divergence: DivergenceMethod = "exact",
    generator: torch.Generator | None = None,
) -> tuple[Solution, torch.Tensor]:
    """Integrates the field from prior samples and returns each end point's log density.

    R0: (..., 3, 3) and t0: (..., 3) drawn from the prior with ``sigma``
    -> (:class:`Solution`, log p1 (...)).
    """
    if divergence == "exact":
        evaluator = exact_divergence
    elif divergence == "hutchinson":
        evaluator = partial(hutchinson_divergence, generator=generator)
    else:
        raise ValueError(f"unknown divergence {divergence!r}; expected 'exact' or 'hutchinson'")
    solution = solve(field, R0, t0, steps=steps, method=method, divergence=evaluator)
    return solution, log_prior(t0, sigma=sigma) - solution.divergence_integral
