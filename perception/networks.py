"""Networks of the estimator: point encoder, conditioning, velocity field and scale network.

Everything runs on a CPU (plain linear layers, no custom or CUDA-only ops). The model owns
its input normalisation: points are centred on their centroid ``c`` and divided by a fixed
metric factor (so that the size of the object stays visible to the networks), and a
predicted translation maps back as ``t_cam = c + metric_scale * t``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
from torch import nn

__all__ = ["ModelConfig", "PointEncoder", "RFMPoseModel", "ScaleNet", "VelocityNet"]


@dataclass(frozen=True)
class ModelConfig:
    """Architecture and normalisation of :class:`RFMPoseModel`; stored in checkpoints."""

    num_categories: int
    """Number of categories of the embedding (the checkpoint stores their names)."""
    num_points: int = 512
    """Points per object fed to the encoder (inputs are subsampled to this count)."""
    encoder_dims: tuple[int, ...] = (64, 128, 256)
    """Widths of the shared per-point MLP; the last is the point-feature size."""
    category_dim: int = 32
    """Size of the learned category embedding."""
    time_dim: int = 64
    """Size of the sinusoidal time embedding (even)."""
    field_hidden: int = 512
    """Width of the velocity-field MLP."""
    field_layers: int = 3
    """Hidden layers of the velocity-field MLP."""
    scale_hidden: int = 128
    """Width of the two hidden layers of the scale network."""
    metric_scale: float = 0.1
    """Metres per normalised unit: points are divided by it, translations multiplied."""
    prior_sigma: float = 1.0
    """Std of the Gaussian translation prior, normalised units."""
    output_dims: tuple[int, int] = (3, 3)
    """Sizes of the field's (rotation, translation) outputs; (3, 3) for SO(3) x R^3."""

    def to_dict(self) -> dict:
        return asdict(self)

    @staticmethod
    def from_dict(d: dict) -> ModelConfig:
        known = {k: v for k, v in d.items() if k in ModelConfig.__dataclass_fields__}
        for key in ("encoder_dims", "output_dims"):
            if key in known:
                known[key] = tuple(known[key])
        return ModelConfig(**known)


class PointEncoder(nn.Module):
    """PointNet: a shared per-point MLP then a max-pool. (B, N, 3) -> (B, D).

    With gradients on, only the points that win some channel's max receive any (typically
    a few dozen of the N): the MLP runs once without a graph to find them, then again with
    a graph on those points alone. Same value and gradient, about half the training cost.
    """

    def __init__(self, dims: tuple[int, ...]) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        for d_in, d_out in zip((3, *dims[:-1]), dims):
            layers += [nn.Linear(d_in, d_out), nn.ReLU()]
        # No activation after the last layer: the max-pool of a signed feature carries more.
        self.mlp = nn.Sequential(*layers[:-1])

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        if not torch.is_grad_enabled():
            return self.mlp(points).amax(dim=-2)
        with torch.no_grad():
            winner = self.mlp(points).argmax(dim=-2)  # (B, D) point index per channel
        # Deduplicate each row's winners: unique[b, :U] lists them, slot[b, d] finds d's.
        sorted_winner, order = winner.sort(dim=-1)
        new = torch.ones_like(sorted_winner, dtype=torch.bool)
        new[:, 1:] = sorted_winner[:, 1:] != sorted_winner[:, :-1]
        rank = new.cumsum(dim=-1) - 1
        unique = torch.zeros(
            winner.shape[0], int(rank.max()) + 1, dtype=torch.long, device=winner.device
        )
        unique.scatter_(1, rank, sorted_winner)
        slot = torch.empty_like(winner).scatter_(1, order, rank)
        features = self.mlp(torch.gather(points, 1, unique[..., None].expand(-1, -1, 3)))
        return torch.gather(features, 1, slot[:, None, :]).squeeze(1)


class SinusoidalEmbedding(nn.Module):
    """Time s in [0, 1] -> (..., dim) sines and cosines at geometric frequencies 1..1000."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        freqs = torch.exp(torch.linspace(0.0, math.log(1000.0), dim // 2))
        self.register_buffer("freqs", freqs, persistent=False)

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        angles = s[..., None] * self.freqs
        return torch.cat((angles.sin(), angles.cos()), dim=-1)


class VelocityNet(nn.Module):
    """The velocity field ``v(R, t, s | condition)``: an MLP on a sum of three projections.

    The condition (point feature and category embedding), the time embedding and the pose
    (R as 9 numbers, t) are each mapped linearly to the hidden width and summed, which
    equals one linear layer on their concatenation. Splitting it lets the condition's part
    be computed once per object and the time's once per solver step, rather than once per
    candidate (or per training draw).
    """

    def __init__(self, cond_dim: int, cfg: ModelConfig) -> None:
        super().__init__()
        self.time = SinusoidalEmbedding(cfg.time_dim)
        self.context = nn.Linear(cond_dim, cfg.field_hidden)
        self.time_proj = nn.Linear(cfg.time_dim, cfg.field_hidden, bias=False)
        self.pose = nn.Linear(9 + 3, cfg.field_hidden, bias=False)
        hidden: list[nn.Module] = [nn.SiLU()]
        for _ in range(cfg.field_layers - 1):
            hidden += [nn.Linear(cfg.field_hidden, cfg.field_hidden), nn.SiLU()]
        self.hidden = nn.Sequential(*hidden)
        self.out = nn.Linear(cfg.field_hidden, sum(cfg.output_dims))
        self.split = cfg.output_dims[0]

    def forward(
        self, context: torch.Tensor, s: torch.Tensor, R: torch.Tensor, t: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """context: (..., H) from :meth:`context`, broadcastable to the pose batch;
        s: (...) or (); R: (..., 3, 3); t: (..., 3) -> v_R (..., 3) body frame, v_t (..., 3).
        """
        pre = context + self.time_proj(self.time(s)) + self.pose(torch.cat((R.flatten(-2), t), -1))
        v = self.out(self.hidden(pre))
        return v[..., : self.split], v[..., self.split :]

    def forward_with_tangents(
        self,
        context: torch.Tensor,
        s: torch.Tensor,
        R: torch.Tensor,
        t: torch.Tensor,
        dR: torch.Tensor,
        dt: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The field and its directional derivatives along T input tangents (forward mode).

        The primal and the T tangents go through each layer as one stacked matmul, which on
        a CPU costs far less than autograd's forward or reverse mode for the same numbers.
        Arguments as :meth:`forward`, plus dR: (T, ..., 3, 3), dt: (T, ..., 3)
        -> v (..., O) and dv (T, ..., O), O = sum(output_dims), rotation part first.
        """
        pre = context + self.time_proj(self.time(s)) + self.pose(torch.cat((R.flatten(-2), t), -1))
        d_pre = nn.functional.linear(torch.cat((dR.flatten(-2), dt), -1), self.pose.weight)
        stack = torch.cat((pre.expand_as(d_pre[:1]), d_pre))  # (1 + T, ..., H)
        for layer in (*self.hidden, self.out):
            if isinstance(layer, nn.Linear):
                stack = nn.functional.linear(stack, layer.weight)
                stack[0] += layer.bias
            else:  # SiLU: d/dx x sigmoid(x) = sigmoid(x) (1 + x (1 - sigmoid(x)))
                x = stack[0]
                sig = torch.sigmoid(x)
                slope = sig * (1.0 + x * (1.0 - sig))
                stack = torch.cat(((x * sig)[None], stack[1:] * slope))
        return stack[0], stack[1:]


class ScaleNet(nn.Module):
    """Box extents from the point feature, category and a rotation estimate.

    Outputs ``log(size / metric_scale)`` so that the output is O(1); (..., C), (..., 3, 3)
    -> (..., 3).
    """

    def __init__(self, cond_dim: int, cfg: ModelConfig) -> None:
        super().__init__()
        h = cfg.scale_hidden
        self.mlp = nn.Sequential(
            nn.Linear(cond_dim + 9, h), nn.SiLU(), nn.Linear(h, h), nn.SiLU(), nn.Linear(h, 3)
        )

    def forward(self, cond: torch.Tensor, R: torch.Tensor) -> torch.Tensor:
        return self.mlp(torch.cat((cond, R.flatten(-2)), dim=-1))


class RFMPoseModel(nn.Module):
    """Encoder + category embedding + velocity field + scale network, with normalisation."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.encoder = PointEncoder(cfg.encoder_dims)
        self.category = nn.Embedding(cfg.num_categories, cfg.category_dim)
        cond_dim = cfg.encoder_dims[-1] + cfg.category_dim
        self.field = VelocityNet(cond_dim, cfg)
        self.scale = ScaleNet(cond_dim, cfg)

    def normalise(self, points_cam: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """points_cam: (..., N, 3) metres -> points (..., N, 3) normalised, centroid (..., 3)."""
        centroid = points_cam.mean(dim=-2)
        return (points_cam - centroid[..., None, :]) / self.cfg.metric_scale, centroid

    def condition(self, points: torch.Tensor, category_index: torch.Tensor) -> torch.Tensor:
        """Normalised points (B, N, 3) and categories (B,) -> condition (B, C)."""
        return torch.cat((self.encoder(points), self.category(category_index)), dim=-1)

    def to_camera(self, t: torch.Tensor, centroid: torch.Tensor) -> torch.Tensor:
        """Normalised translation (..., 3) -> metres in the camera frame (..., 3)."""
        return centroid + self.cfg.metric_scale * t

    def from_camera(self, t_cam: torch.Tensor, centroid: torch.Tensor) -> torch.Tensor:
        """Inverse of :meth:`to_camera`."""
        return (t_cam - centroid) / self.cfg.metric_scale

    def size(self, cond: torch.Tensor, R: torch.Tensor) -> torch.Tensor:
        """Extents (..., 3) in metres for condition (..., C) and rotation (..., 3, 3)."""
        return self.cfg.metric_scale * torch.exp(self.scale(cond, R))
