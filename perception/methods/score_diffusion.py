"""Baseline: score-based diffusion in the style of GenPose / GenPose++.

Same networks, data and training loop as RFMPose; the generative process is a variance-
exploding SDE on R^9 x R^3 (the rotation as its flattened matrix, as in the Euclidean flow
baseline, so the two baselines differ only in the process; GenPose used a 6-D rotation):

- noise levels: ``sigma(tau) = sigma_min (sigma_max / sigma_min) ** tau``, tau in [0, 1];
  the network sees ``s = 1 - tau`` (s = 1 at the data end, the convention of the flows);
- training: denoising score matching with the weight sigma^2, written as noise prediction:
  ``x_sigma = x + sigma z`` and ``|| n(x_sigma, sigma) + z ||^2``, the score being
  ``n / sigma``; the input is scaled by ``1 / sqrt(sigma_data^2 + sigma^2)`` so the network
  sees unit-size inputs at every level (EDM's preconditioning);
- sampling: the probability-flow ODE ``dx / d sigma = -n(x, sigma)``, integrated by Euler
  from sigma_max down a geometric grid to sigma_min and a last step to 0 (the denoised
  estimate), then projected onto SO(3);
- ranking: the log-likelihood of the ODE by the change of variables,
  ``log p(x_end) = log N(x_start; 0, sigma_max^2 I) + sum_i div f(x_i, sigma_i) (sigma_i -
  sigma_{i+1})`` with ``f = -n``; GenPose++ trains a separate energy network for this,
  the flow's own likelihood needs no second model.

The symmetry-aware OT pairing and the late time bias are flow-matching options; diffusion
has no noise-target coupling to pair, so this method ignores them and learns the
symmetric modes as they come in the data.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import torch

from perception.methods.base import (
    Candidates,
    LikelihoodMode,
    ObjectiveConfig,
    SamplerConfig,
    Shard,
    drawn_rows,
)
from perception.methods.likelihood import jacobian_trace, log_gaussian, rademacher
from perception.networks import RFMPoseModel
from perception.so3 import project_to_so3
from perception.symmetry import Symmetry

__all__ = ["ScoreDiffusion", "VESchedule", "integrate_pf_ode"]

NoisePredictor = Callable[[torch.Tensor, float], torch.Tensor]
"""``n(x, sigma)``: x (..., D) at noise level sigma -> predicted unit noise (..., D)."""


class VESchedule:
    """The variance-exploding noise levels and their map to the network's time input."""

    def __init__(self, sigma_min: float = 0.005, sigma_max: float = 4.0) -> None:
        if not 0.0 < sigma_min < sigma_max:
            raise ValueError(f"need 0 < sigma_min < sigma_max, got {sigma_min}, {sigma_max}")
        self.sigma_min, self.sigma_max = sigma_min, sigma_max
        self._log_ratio = math.log(sigma_max / sigma_min)

    def sigma(self, tau: torch.Tensor) -> torch.Tensor:
        """tau (...) in [0, 1] -> sigma (...)."""
        return self.sigma_min * torch.exp(tau * self._log_ratio)

    def time_input(self, sigma: torch.Tensor) -> torch.Tensor:
        """sigma (...) -> the network's s = 1 - tau (...) in [0, 1]."""
        return 1.0 - torch.log(sigma / self.sigma_min) / self._log_ratio

    def grid(self, steps: int) -> list[float]:
        """``steps`` levels from sigma_max down to sigma_min (geometric), then 0:
        ``steps`` Euler intervals in all."""
        if steps < 1:
            raise ValueError(f"steps must be >= 1, got {steps}")
        if steps == 1:
            return [self.sigma_max, 0.0]
        ratio = self.sigma_min / self.sigma_max
        return [self.sigma_max * ratio ** (i / (steps - 1)) for i in range(steps)] + [0.0]


def integrate_pf_ode(
    predict_noise: NoisePredictor,
    x: torch.Tensor,
    sigmas: Sequence[float],
    *,
    likelihood: LikelihoodMode,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Euler steps of ``dx / d sigma = -n(x, sigma)`` along the decreasing ``sigmas``.

    x: (..., D) drawn at sigmas[0] from N(0, sigmas[0]^2 I). -> (x at sigmas[-1] (..., D),
    log density (...) by the change of variables, or None for likelihood 'none').
    """
    log_p = None if likelihood == "none" else log_gaussian(x, sigmas[0])
    for sigma, sigma_next in zip(sigmas[:-1], sigmas[1:]):
        d_sigma = sigma_next - sigma
        if log_p is None:
            x = x - d_sigma * predict_noise(x, sigma)
            continue
        probe = None
        if likelihood == "hutchinson":
            probe = rademacher(x.shape, dtype=x.dtype, generator=generator, device=x.device)
        n, div_n = jacobian_trace(lambda y, sigma=sigma: predict_noise(y, sigma), x, probe=probe)
        # f = -n, and log p changes by -div f * d_sigma = div n * d_sigma.
        log_p = log_p + div_n * d_sigma
        x = x - d_sigma * n
    return x, log_p


class ScoreDiffusion:
    """VE-SDE score model, probability-flow ODE sampling, likelihood ranking."""

    output_dims = (9, 3)

    def __init__(self, schedule: VESchedule | None = None, *, sigma_data: float = 0.5) -> None:
        self.schedule = schedule or VESchedule()
        self.sigma_data = sigma_data
        """Typical spread of the data (rotation-matrix entries have std 0.58 for uniform
        rotations, normalised translations less), for the input scaling."""

    def _predict(
        self,
        model: RFMPoseModel,
        context: torch.Tensor,
        x: torch.Tensor,
        sigma: torch.Tensor | float,
    ) -> torch.Tensor:
        """x (..., 12) at levels sigma (broadcastable to x[..., 0]) -> n (..., 12)."""
        sigma = torch.as_tensor(sigma, dtype=x.dtype, device=x.device)
        c_in = torch.rsqrt(self.sigma_data**2 + sigma**2)[..., None]
        x_in = c_in * x
        n_X, n_t = model.field(
            context,
            self.schedule.time_input(sigma),
            x_in[..., :9].unflatten(-1, (3, 3)),
            x_in[..., 9:],
        )
        return torch.cat((n_X, n_t), dim=-1)

    def loss(
        self,
        model: RFMPoseModel,
        cond: torch.Tensor,
        R1: torch.Tensor,
        t1: torch.Tensor,
        symmetry_index: torch.Tensor,
        *,
        symmetries: Sequence[Symmetry],
        config: ObjectiveConfig,
        generator: torch.Generator | None,
        shard: Shard | None = None,
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """cond: (B, C); R1: (B, 3, 3); t1: (B, 3) normalised; symmetry_index: (B,), each
        row's group in ``symmetries`` (its object's own)
        -> (scalar loss, {"rot", "trans"}), K = ``config.draws`` noise levels per object;
        ``shard``: see ``Method.loss``."""
        B, K = cond.shape[0], config.draws
        drawn, rows = drawn_rows(B, shard)
        x1 = torch.cat((R1.flatten(-2), t1), dim=-1)[:, None].expand(B, K, 12)
        u = torch.rand((drawn, K), generator=generator)[rows].to(cond.device)
        sigma = self.schedule.sigma(u)
        z = torch.randn((drawn, K, 12), generator=generator)[rows].to(cond.device)
        n = self._predict(
            model, model.field.context(cond)[:, None], x1 + sigma[..., None] * z, sigma
        )
        err = (n + z) ** 2
        rot = err[..., :9].sum(-1).mean()
        trans = err[..., 9:].sum(-1).mean()
        loss = rot + config.translation_weight * trans
        return loss, {"rot": float(rot.detach()), "trans": float(trans.detach())}

    def sample(
        self,
        model: RFMPoseModel,
        cond: torch.Tensor,
        *,
        num_candidates: int,
        config: SamplerConfig,
        generator: torch.Generator | None,
    ) -> Candidates:
        """cond: (B, C) -> :class:`Candidates`; ``config.steps`` Euler steps of the
        probability-flow ODE (the 'midpoint' solver is not offered by this baseline)."""
        if config.solver != "euler":
            raise ValueError("the score_diffusion baseline integrates with 'euler' only")
        B, M = cond.shape[0], num_candidates
        context = model.field.context(cond)[:, None]
        sigmas = self.schedule.grid(config.steps)
        x = (sigmas[0] * torch.randn((B, M, 12), generator=generator)).to(cond.device)
        x, log_p = integrate_pf_ode(
            lambda y, sigma: self._predict(model, context, y, sigma),
            x,
            sigmas,
            likelihood=config.likelihood,
            generator=generator,
        )
        R = project_to_so3(x[..., :9].unflatten(-1, (3, 3)))
        return Candidates(R=R, t=x[..., 9:], log_likelihood=log_p)
