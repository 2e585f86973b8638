"""Ablation baseline: Euclidean flow matching, the rotation as a point of R^9.

Same networks, data and training loop as RFMPose; only the geometry differs. The rotation
is its flattened matrix X, moved along straight lines from Gaussian noise and projected onto
SO(3) (nearest rotation) only after integration:

- prior: ``X0 ~ N(0, I_9)``, ``t0 ~ N(0, sigma^2 I)``;
- path: ``X_s = (1 - s) X0 + s X1``, ``t_s = (1 - s) t0 + s t1``; target ``(X1 - X0, t1 - t0)``;
- OT pairing: the symmetric equivalent of X1 nearest X0 in Frobenius norm (the closed
  forms of :mod:`perception.symmetry_ops` hold for any 3 x 3 reference);
- log-likelihood: that of the 12-D flow at the end point before projection, by the
  Euclidean change of variables; a ranking score, not a density on SO(3).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from perception.methods.base import Candidates, ObjectiveConfig, SamplerConfig, Shard, drawn_rows
from perception.methods.flow import sample_times
from perception.methods.likelihood import jacobian_trace, log_gaussian, rademacher
from perception.networks import RFMPoseModel
from perception.so3 import project_to_so3
from perception.symmetry import Symmetry
from perception.symmetry_ops import nearest_equivalent_by_category

__all__ = ["EuclideanFlowMatching"]


class EuclideanFlowMatching:
    """Straight-line conditional flow matching on R^9 x R^3, projected to SO(3) at the end."""

    output_dims = (9, 3)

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
        -> (scalar loss, {"rot", "trans"}), K = ``config.draws`` draws per object;
        ``shard``: see ``Method.loss``."""
        B, K = cond.shape[0], config.draws
        drawn, rows = drawn_rows(B, shard)
        X0 = torch.randn((drawn, K, 3, 3), generator=generator)[rows].to(cond.device)
        t0 = model.cfg.prior_sigma * torch.randn((drawn, K, 3), generator=generator)
        t0 = t0[rows].to(cond.device)
        X1 = R1[:, None].expand(B, K, 3, 3)
        if config.ot_pairing:
            X1 = nearest_equivalent_by_category(
                X1.reshape(-1, 3, 3),
                reference=X0.reshape(-1, 3, 3),
                category_index=symmetry_index.repeat_interleave(K),
                symmetries=symmetries,
            ).reshape(B, K, 3, 3)
        s = sample_times((drawn, K), late_bias=config.late_bias, generator=generator)
        s = s[rows].to(cond.device)
        w = s[..., None, None]
        X_s = (1 - w) * X0 + w * X1
        t1k = t1[:, None].expand(B, K, 3)
        t_s = (1 - s[..., None]) * t0 + s[..., None] * t1k
        v_X, v_t = model.field(model.field.context(cond)[:, None], s, X_s, t_s)
        rot = ((v_X - (X1 - X0).flatten(-2)) ** 2).sum(-1).mean()
        trans = ((v_t - (t1k - t0)) ** 2).sum(-1).mean()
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
        """cond: (B, C) -> :class:`Candidates`; Euler steps in R^12 (the 'midpoint' solver
        option is not offered by this baseline)."""
        if config.solver != "euler":
            raise ValueError("the euclid_fm baseline integrates with 'euler' only")
        B, M = cond.shape[0], num_candidates
        context = model.field.context(cond)[:, None]
        sigma = model.cfg.prior_sigma
        x = torch.cat(
            (
                torch.randn((B, M, 9), generator=generator),
                sigma * torch.randn((B, M, 3), generator=generator),
            ),
            dim=-1,
        ).to(cond.device)
        log_p0 = log_gaussian(x[..., :9], 1.0) + log_gaussian(x[..., 9:], sigma)
        integral = torch.zeros((B, M), device=cond.device)
        ds = 1.0 / config.steps
        for k in range(config.steps):
            s = torch.tensor(k * ds, device=cond.device)

            def f(y: torch.Tensor, s: torch.Tensor = s) -> torch.Tensor:
                v_X, v_t = model.field(context, s, y[..., :9].unflatten(-1, (3, 3)), y[..., 9:])
                return torch.cat((v_X, v_t), dim=-1)

            if config.likelihood == "none":
                v = f(x)
            else:
                probe = None
                if config.likelihood == "hutchinson":
                    probe = rademacher(x.shape, dtype=x.dtype, generator=generator, device=x.device)
                v, div = jacobian_trace(f, x, probe=probe)
                integral = integral + ds * div
            x = x + ds * v
        R = project_to_so3(x[..., :9].unflatten(-1, (3, 3)))
        log_p = None if config.likelihood == "none" else log_p0 - integral
        return Candidates(R=R, t=x[..., 9:], log_likelihood=log_p)
