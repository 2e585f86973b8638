"""Log-likelihood of sampled poses by the instantaneous change of variables.

Along a sampling path, ``log p1(x1) = log p0(x0) - integral_0^1 div v(x_s, s) ds``.

The tangent space of SO(3) x R^3 is 6-D. In the body-frame basis ``E_i(R) = R hat(e_i)``
(orthonormal for the metric in which a rotation vector's norm is its angle) the divergence
is ``sum_i d/d eps_i v_i(R Exp(eps_R), t + eps_t)`` at ``eps = 0``: left-invariant fields on
SO(3) are themselves divergence-free, so no correction term appears. The derivative only
needs ``Exp`` to first order, so the perturbation is applied as ``R (I + hat(eps_R))``,
which has the same derivative at 0 and skips the Rodrigues formula.

- ``exact``: the trace of the full 6 x 6 Jacobian (six forward-mode tangents, or one
  backward pass over six replicas).
- ``hutchinson``: ``z . (J z)`` with one Rademacher probe per sample (unbiased, one JVP or
  one VJP).

A field that implements :class:`TangentField` (the estimator's network does) is
differentiated in forward mode by its own ``jvp``; any other callable through autograd.

The prior is ``p0(R, t) = 1 / (8 pi^2) * N(t; 0, sigma^2 I)``: 8 pi^2 is the volume of SO(3)
in that metric.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import partial
from typing import Literal, Protocol, runtime_checkable

import torch

from perception.methods.solver import Solution, SolverMethod, VelocityField, solve
from perception.so3 import hat

__all__ = [
    "DivergenceMethod",
    "TangentField",
    "exact_divergence",
    "hutchinson_divergence",
    "jacobian_trace",
    "log_gaussian",
    "log_prior",
    "rademacher",
    "solve_with_log_likelihood",
]

DivergenceMethod = Literal["exact", "hutchinson"]

LOG_HAAR = -math.log(8.0 * math.pi**2)
"""Log density of the uniform distribution on SO(3) (volume 8 pi^2)."""


def log_gaussian(x: torch.Tensor, sigma: float) -> torch.Tensor:
    """Log density of the isotropic N(0, sigma^2 I) at x (..., D) -> (...)."""
    dim = x.shape[-1]
    return -0.5 * (x * x).sum(-1) / sigma**2 - 0.5 * dim * math.log(2.0 * math.pi * sigma**2)


def log_prior(t0: torch.Tensor, *, sigma: float) -> torch.Tensor:
    """``log p0(R0, t0)``: the Haar term plus an isotropic Gaussian on t0.

    t0: (..., 3) normalised frame -> (...).
    """
    return LOG_HAAR + log_gaussian(t0, sigma)


@runtime_checkable
class TangentField(Protocol):
    """A velocity field that also computes its directional derivatives (forward mode).

    Networks that can push tangents through their layers cheaply implement ``jvp``; the
    divergences below then use it instead of autograd.
    """

    def __call__(
        self, R: torch.Tensor, t: torch.Tensor, s: float
    ) -> tuple[torch.Tensor, torch.Tensor]: ...

    def jvp(
        self, R: torch.Tensor, t: torch.Tensor, s: float, dR: torch.Tensor, dt: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """R: (..., 3, 3); t: (..., 3); dR: (T, ..., 3, 3); dt: (T, ..., 3)
        -> v (..., 6), dv (T, ..., 6): the field and its derivatives along the T tangents."""
        ...


def _body_tangents(R: torch.Tensor, directions: torch.Tensor):
    """Tangents ``(R hat(d_R), d_t)`` at R for directions (T, ..., 6) in the body basis."""
    return R @ hat(directions[..., :3]), directions[..., 3:]


def _perturbed_field(field: VelocityField, R: torch.Tensor, t: torch.Tensor, s: float):
    """The field as a function of a tangent perturbation ``eps (..., 6)`` at (R, t)."""

    def f(eps: torch.Tensor) -> torch.Tensor:
        eye = torch.eye(3, dtype=R.dtype, device=R.device)
        v_R, v_t = field(R @ (eye + hat(eps[..., :3])), t + eps[..., 3:], s)
        return torch.cat((v_R, v_t), dim=-1)

    return f


def _split(v: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    return v[..., :3], v[..., 3:]


def _grad(output: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
    # A field that ignores its input (e.g. constant) leaves no graph to eps: zero divergence.
    if not output.requires_grad:
        return torch.zeros_like(eps)
    (grad,) = torch.autograd.grad(output, eps, allow_unused=True)
    return torch.zeros_like(eps) if grad is None else grad


def jacobian_trace(
    f: Callable[[torch.Tensor], torch.Tensor],
    x: torch.Tensor,
    *,
    probe: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``f(x)`` and the trace of its Jacobian, for a row-wise map f: (..., D) -> (..., D).

    Exact (``probe`` None): x is replicated D times and copy i perturbed along e_i only, so
    one backward pass of ``sum_i f_i(copy i)`` yields every diagonal entry (the rows do not
    interact); on a CPU that is several times faster than D separate VJPs or than
    ``torch.func`` forward mode. With a ``probe`` z (..., D): the Hutchinson estimate
    ``z . (J^T z)`` from one VJP. -> f(x) (..., D), trace (...).
    """
    with torch.enable_grad():
        if probe is None:
            shape = (x.shape[-1], *x.shape)
            eps = torch.zeros(shape, dtype=x.dtype, device=x.device, requires_grad=True)
            y = f(x + eps)
            grad = _grad(torch.diagonal(y, dim1=0, dim2=-1).sum(), eps)
            return y[0].detach(), torch.diagonal(grad, dim1=0, dim2=-1).sum(-1)
        eps = torch.zeros(x.shape, dtype=x.dtype, device=x.device, requires_grad=True)
        y = f(x + eps)
        return y.detach(), (probe * _grad((y * probe).sum(), eps)).sum(-1)


def rademacher(
    shape: tuple[int, ...],
    *,
    dtype: torch.dtype,
    generator: torch.Generator | None,
    device: torch.device | None = None,
) -> torch.Tensor:
    """Random +-1 entries (the Hutchinson probe of least variance), drawn from ``generator``
    (a CPU one) and moved to ``device``."""
    return (torch.randint(0, 2, shape, generator=generator).to(dtype) * 2.0 - 1.0).to(device)


def exact_divergence(
    field: VelocityField, R: torch.Tensor, t: torch.Tensor, s: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The field and its exact divergence on SO(3) x R^3.

    A :class:`TangentField` pushes the six basis tangents through in one stacked forward
    pass; any other field goes through :func:`jacobian_trace` (autograd).

    R: (..., 3, 3); t: (..., 3) -> v_R (..., 3), v_t (..., 3), div (...).
    """
    if isinstance(field, TangentField):
        basis = torch.eye(6, dtype=t.dtype, device=t.device).reshape(6, *([1] * (t.dim() - 1)), 6)
        v, dv = field.jvp(R, t, s, *_body_tangents(R, basis.expand(6, *t.shape[:-1], 6)))
        return (*_split(v), torch.diagonal(dv, dim1=0, dim2=-1).sum(-1))
    zero = torch.zeros((*t.shape[:-1], 6), dtype=t.dtype, device=t.device)
    v, div = jacobian_trace(_perturbed_field(field, R, t, s), zero)
    return (*_split(v), div)


def hutchinson_divergence(
    field: VelocityField,
    R: torch.Tensor,
    t: torch.Tensor,
    s: float,
    *,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The field and a one-probe Hutchinson estimate of its divergence, ``z . (J z)``.

    z is Rademacher, drawn fresh at every call: one JVP (a :class:`TangentField`) or one
    VJP (``z . J^T z``, the same number) per call.
    R: (..., 3, 3); t: (..., 3) -> v_R (..., 3), v_t (..., 3), div (...).
    """
    z = rademacher((*t.shape[:-1], 6), dtype=t.dtype, generator=generator, device=t.device)
    if isinstance(field, TangentField):
        v, dv = field.jvp(R, t, s, *_body_tangents(R, z[None]))
        return (*_split(v), (z * dv[0]).sum(-1))
    v, div = jacobian_trace(_perturbed_field(field, R, t, s), torch.zeros_like(z), probe=z)
    return (*_split(v), div)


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
    start: float = 0.0,
    log_density0: torch.Tensor | None = None,
) -> tuple[Solution, torch.Tensor]:
    """Integrates the field from prior samples and returns each end point's log density.

    R0: (..., 3, 3) and t0: (..., 3) drawn from the prior with ``sigma``
    -> (:class:`Solution`, log p1 (...)). A warm start (``start`` > 0) begins at states
    drawn from another density, whose log (...) at each start state ``log_density0`` gives;
    the end points' log densities are then those of that start density carried by the flow.
    """
    if (start > 0.0) != (log_density0 is not None):
        raise ValueError("a warm start (start > 0) needs log_density0, and only it takes one")
    if divergence == "exact":
        evaluator = exact_divergence
    elif divergence == "hutchinson":
        evaluator = partial(hutchinson_divergence, generator=generator)
    else:
        raise ValueError(f"unknown divergence {divergence!r}; expected 'exact' or 'hutchinson'")
    solution = solve(field, R0, t0, steps=steps, method=method, divergence=evaluator, start=start)
    log_p0 = log_prior(t0, sigma=sigma) if log_density0 is None else log_density0
    return solution, log_p0 - solution.divergence_integral
