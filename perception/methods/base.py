"""What every generative method shares: its options, its candidates and its interface.

A method pairs a training objective with its sampler, over the same networks (point
encoder, category embedding, velocity field). The methods import this module and nothing
of the registry (:mod:`perception.methods.registry`), which imports them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, Protocol

import torch

from perception.networks import RFMPoseModel
from perception.symmetry import Symmetry

__all__ = [
    "Candidates",
    "LikelihoodMode",
    "Method",
    "ObjectiveConfig",
    "SamplerConfig",
    "Shard",
    "drawn_rows",
]

LikelihoodMode = Literal["hutchinson", "exact", "none"]

Shard = tuple[int, int]
"""(rank, world) of a data-parallel run: this process holds rows ``rank * B`` to
``(rank + 1) * B`` of a global batch of ``world * B`` objects."""


def drawn_rows(B: int, shard: Shard | None) -> tuple[int, slice]:
    """The batch size a loss draws its randomness for, and the rows of the draws that are
    this process's: a rank of a data-parallel run (``shard``) draws for the whole global
    batch and keeps its own rows, so that the ranks together use exactly the draws one
    process would, and every rank's generator stays in step with it. ``B``: the rows this
    process holds; None: a single process, all of them."""
    if shard is None:
        return B, slice(None)
    rank, world = shard
    return B * world, slice(rank * B, (rank + 1) * B)


@dataclass(frozen=True)
class ObjectiveConfig:
    """Training-objective options shared by the methods."""

    draws: int = 16
    """K: (time, noise) draws per object, all sharing one point feature."""
    ot_pairing: bool = True
    """Pair each noise sample with the symmetric-equivalent target nearest to it."""
    late_bias: float = 0.0
    """Time density proportional to s**late_bias (0: uniform; > 0 favours the data end)."""
    translation_weight: float = 1.0
    """lambda, the weight of the translation term of the loss."""


@dataclass(frozen=True)
class SamplerConfig:
    """How candidates are drawn at inference."""

    steps: int = 10
    """Solver steps from noise to data."""
    solver: Literal["euler", "midpoint"] = "euler"
    """Integration scheme ('midpoint' costs two field evaluations per step)."""
    likelihood: LikelihoodMode = "hutchinson"
    """Divergence for the log-likelihoods: one-probe 'hutchinson', 'exact', or 'none'."""


@dataclass(frozen=True)
class Candidates:
    """Pose candidates in the model's normalised frame."""

    R: torch.Tensor
    """(B, M, 3, 3) rotations, camera frame."""
    t: torch.Tensor
    """(B, M, 3) translations, normalised units relative to the points' centroid."""
    log_likelihood: torch.Tensor | None
    """(B, M) log densities in the normalised frame, or None when not computed."""


class Method(Protocol):
    """A training objective with its sampler."""

    output_dims: tuple[int, int]
    """Sizes of the velocity network's (rotation, translation) outputs."""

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
        -> (scalar loss, logged components). ``shard``: the rows of a data-parallel global
        batch these are (:func:`drawn_rows`); None for a single process. The draws come
        from ``generator`` (a CPU one) and move to ``cond``'s device."""
        ...

    def sample(
        self,
        model: RFMPoseModel,
        cond: torch.Tensor,
        *,
        num_candidates: int,
        config: SamplerConfig,
        generator: torch.Generator | None,
    ) -> Candidates:
        """cond: (B, C) -> M = num_candidates candidates per object."""
        ...
