"""ODE solvers on SO(3) x R^3 for a body-frame velocity field.

A step moves the rotation along the group, ``R <- R Exp(ds v_R)``, so every iterate stays
exactly on SO(3), and the translation by ``t <- t + ds v_t``. The solver knows nothing of
the network: it calls ``field(R, t, s) -> (v_R, v_t)`` on the whole batch at once (all
candidates of all objects), and optionally a divergence evaluator supplied by
:mod:`perception.methods.likelihood` to accumulate the log-density change along the way.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import torch

from perception.so3 import Exp

__all__ = ["DivergenceEvaluator", "Solution", "VelocityField", "solve"]

VelocityField = Callable[[torch.Tensor, torch.Tensor, float], tuple[torch.Tensor, torch.Tensor]]
"""``field(R (..., 3, 3), t (..., 3), s) -> (v_R (..., 3) body frame, v_t (..., 3))``."""

DivergenceEvaluator = Callable[
    [VelocityField, torch.Tensor, torch.Tensor, float],
    tuple[torch.Tensor, torch.Tensor, torch.Tensor],
]
"""``evaluate(field, R, t, s) -> (v_R, v_t, div (...))``: the field and its divergence."""

SolverMethod = Literal["euler", "midpoint"]


@dataclass(frozen=True)
class Solution:
    """End point of an integration from s = ``start`` to s = 1."""

    R: torch.Tensor
    """(..., 3, 3) final rotations."""
    t: torch.Tensor
    """(..., 3) final translations."""
    divergence_integral: torch.Tensor | None
    """(...) ``integral_start^1 div v ds`` along each path, or None without an evaluator."""


def solve(
    field: VelocityField,
    R0: torch.Tensor,
    t0: torch.Tensor,
    *,
    steps: int,
    method: SolverMethod = "euler",
    divergence: DivergenceEvaluator | None = None,
    start: float = 0.0,
) -> Solution:
    """Integrates ``field`` from s = ``start`` (0 unless a tracker warm-starts the flow part
    way, :mod:`perception.tracking`) to 1 in ``steps`` equal steps.

    ``euler`` evaluates the field once per step (at the step's start), ``midpoint`` twice
    (the second evaluation at the half step gives a second-order scheme). With a
    ``divergence`` evaluator the divergence is integrated by the same quadrature rule.

    R0: (..., 3, 3); t0: (..., 3), the state at s = ``start`` -> :class:`Solution`.
    """
    if not 0.0 <= start < 1.0:
        raise ValueError(f"start must be a time in [0, 1), got {start!r}")
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    if method not in ("euler", "midpoint"):
        raise ValueError(f"unknown solver method {method!r}; expected 'euler' or 'midpoint'")
    ds = (1.0 - start) / steps
    R, t = R0, t0
    integral = (
        None if divergence is None else torch.zeros(t0.shape[:-1], dtype=t0.dtype, device=t0.device)
    )

    def evaluate(R_: torch.Tensor, t_: torch.Tensor, s_: float):
        if divergence is None:
            return (*field(R_, t_, s_), None)
        return divergence(field, R_, t_, s_)

    for k in range(steps):
        s = start + k * ds
        v_R, v_t, div = evaluate(R, t, s)
        if method == "midpoint":
            R_mid = R @ Exp(0.5 * ds * v_R)
            v_R, v_t, div = evaluate(R_mid, t + 0.5 * ds * v_t, s + 0.5 * ds)
        R = R @ Exp(ds * v_R)
        t = t + ds * v_t
        if integral is not None:
            integral = integral + ds * div
    return Solution(R=R, t=t, divergence_integral=integral)
