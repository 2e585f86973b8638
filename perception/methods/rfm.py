"""RFMPose's method: Riemannian flow matching on SO(3) x R^3.

Its probability path and loss are in :mod:`perception.methods.flow`.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from perception.methods.base import Candidates, ObjectiveConfig, SamplerConfig, Shard, drawn_rows
from perception.methods.flow import (
    cfm_loss,
    pair_targets,
    sample_path,
    sample_prior,
    sample_times,
    warm_start,
)
from perception.methods.likelihood import solve_with_log_likelihood
from perception.methods.solver import solve
from perception.networks import RFMPoseModel, VelocityNet
from perception.symmetry import Symmetry

__all__ = ["ConditionedField", "RiemannianFlowMatching"]


class RiemannianFlowMatching:
    """Geodesic conditional flow matching with symmetry-aware OT pairing, Euler sampling
    on the manifold and change-of-variables log-likelihoods."""

    output_dims = (3, 3)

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
        -> (scalar loss, {"rot", "trans"}). Each object gets K = ``config.draws`` draws;
        ``shard``: see ``Method.loss``."""
        B, K = cond.shape[0], config.draws
        drawn, rows = drawn_rows(B, shard)
        R0, t0 = sample_prior((drawn, K), sigma=model.cfg.prior_sigma, generator=generator)
        R0, t0 = R0[rows].to(cond.device), t0[rows].to(cond.device)
        R1k = R1[:, None].expand(B, K, 3, 3)
        if config.ot_pairing:
            paired = pair_targets(
                R0.reshape(-1, 3, 3),
                R1k.reshape(-1, 3, 3),
                category_index=symmetry_index.repeat_interleave(K),
                symmetries=symmetries,
            )
            R1k = paired.reshape(B, K, 3, 3)
        s = sample_times((drawn, K), late_bias=config.late_bias, generator=generator)
        s = s[rows].to(cond.device)
        path = sample_path(R0, t0, R1k, t1[:, None].expand(B, K, 3), s)
        context = model.field.context(cond)[:, None]
        v_R, v_t = model.field(context, s, path.R_s, path.t_s)
        return cfm_loss(v_R, v_t, path, translation_weight=config.translation_weight)

    def sample(
        self,
        model: RFMPoseModel,
        cond: torch.Tensor,
        *,
        num_candidates: int,
        config: SamplerConfig,
        generator: torch.Generator | None,
    ) -> Candidates:
        """cond: (B, C) -> :class:`Candidates` with M = ``num_candidates`` per object, all
        objects and candidates integrated as one batch."""
        B = cond.shape[0]
        context = model.field.context(cond)[:, None]  # (B, 1, H), shared by the candidates
        R0, t0 = sample_prior((B, num_candidates), sigma=model.cfg.prior_sigma, generator=generator)
        R0, t0 = R0.to(cond.device), t0.to(cond.device)
        return _integrate(model, context, R0, t0, config, generator)

    def sample_near(
        self,
        model: RFMPoseModel,
        cond: torch.Tensor,
        R_prev: torch.Tensor,
        t_prev: torch.Tensor,
        *,
        num_candidates: int,
        start: float,
        config: SamplerConfig,
        generator: torch.Generator | None,
    ) -> Candidates:
        """The flow warm-started near previous poses: candidates start at time ``start`` on
        the paths toward them (:func:`perception.methods.flow.warm_start`) and integrate the
        remaining ``config.steps`` steps; their log densities are the warm start's carried
        by the flow.

        cond: (B, C); R_prev: (B, J, 3, 3); t_prev: (B, J, 3) normalised -> M candidates.
        """
        context = model.field.context(cond)[:, None]
        R_s, t_s, log_q = warm_start(
            R_prev,
            t_prev,
            num_candidates=num_candidates,
            start=start,
            sigma=model.cfg.prior_sigma,
            generator=generator,
        )
        # Drawn on the CPU (its generator), integrated where the networks are.
        R_s, t_s, log_q = (x.to(cond.device) for x in (R_s, t_s, log_q))
        return _integrate(
            model, context, R_s, t_s, config, generator, start=start, log_density0=log_q
        )


def _integrate(
    model: RFMPoseModel,
    context: torch.Tensor,
    R: torch.Tensor,
    t: torch.Tensor,
    config: SamplerConfig,
    generator: torch.Generator | None,
    *,
    start: float = 0.0,
    log_density0: torch.Tensor | None = None,
) -> Candidates:
    """The flow from states (R, t) at time ``start`` to 1, with the end points' log
    densities unless ``config.likelihood`` is 'none' (from the prior's at s = 0, or from
    ``log_density0`` for a warm start)."""
    field = ConditionedField(model.field, context)
    if config.likelihood == "none":
        solution = solve(field, R, t, steps=config.steps, method=config.solver, start=start)
        return Candidates(R=solution.R, t=solution.t, log_likelihood=None)
    solution, log_p = solve_with_log_likelihood(
        field,
        R,
        t,
        sigma=model.cfg.prior_sigma,
        steps=config.steps,
        method=config.solver,
        divergence=config.likelihood,
        generator=generator,
        start=start,
        log_density0=log_density0,
    )
    return Candidates(R=solution.R, t=solution.t, log_likelihood=log_p)


class ConditionedField:
    """The velocity network bound to its objects' contexts, as the solver and likelihood
    see it: ``field(R, t, s)``, plus forward-mode tangents (a :class:`TangentField`)."""

    def __init__(self, net: VelocityNet, context: torch.Tensor) -> None:
        self.net, self.context = net, context

    def __call__(self, R: torch.Tensor, t: torch.Tensor, s: float):
        return self.net(self.context, torch.tensor(s, dtype=t.dtype, device=t.device), R, t)

    def jvp(self, R: torch.Tensor, t: torch.Tensor, s: float, dR: torch.Tensor, dt: torch.Tensor):
        return self.net.forward_with_tangents(
            self.context, torch.tensor(s, dtype=t.dtype, device=t.device), R, t, dR, dt
        )
