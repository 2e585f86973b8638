"""Fusion of pose candidates into one pose, respecting the object's symmetry.

The likelihood recipe (GenPose++ with likelihood ranking in place of an energy network):
keep the top fraction of candidates by log-likelihood, find the dominant mode on SO(3) by
clustering with the symmetry-aware distance, map the members of that mode onto the
symmetric representative nearest the mode's centre, and average (chordal L2 mean for
rotations, arithmetic mean for translations).

The clustering picks the candidate with the most neighbours within ``radius`` (ties go to
the likelier one) and takes its neighbourhood as the cluster. Unlike single-linkage
clustering (DBSCAN with one sample per core), it cannot chain two modes together through
a few candidates that sit between them, so the fused pose is never a blend of modes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import torch

from perception.so3 import chordal_mean
from perception.symmetry import Symmetry
from perception.symmetry_ops import nearest_equivalent, symmetric_rotation_error

__all__ = ["DEFAULT_FUSION", "FusionConfig", "FusionMethod", "FusionResult", "fuse"]

FusionMethod = Literal["likelihood", "cluster", "mean"]
"""'likelihood': rank, keep the top fraction, cluster, average; 'cluster': the same on all
candidates (no ranking); 'mean': plain chordal mean of all candidates (the ablation that
shows why symmetric modes must not be averaged blindly)."""


@dataclass(frozen=True)
class FusionConfig:
    """How candidates become one pose."""

    method: FusionMethod = "likelihood"
    """'likelihood', 'cluster' or 'mean' (see :data:`FusionMethod`)."""
    top_fraction: float = 0.4
    """'likelihood': fraction of candidates kept by log-likelihood (at least one)."""
    radius: float = 0.2
    """Neighbourhood radius of the clustering, radians of symmetry-aware distance."""
    refine_boxes: bool = True
    """A box's fused pose is then refined against its observed points
    (``perception.refine``), and its candidates moved with it."""


DEFAULT_FUSION = FusionConfig()
"""The default recipe: likelihood ranking, top 40%, 0.2 rad neighbourhoods, boxes refined."""


@dataclass(frozen=True)
class FusionResult:
    """The fused pose of one object."""

    R: torch.Tensor
    """(3, 3) fused rotation."""
    t: torch.Tensor
    """(3,) fused translation."""
    members: torch.Tensor
    """(M,) bool, the candidates that were averaged."""


def fuse(
    R: torch.Tensor,
    t: torch.Tensor,
    log_likelihood: torch.Tensor | None,
    *,
    symmetry: Symmetry,
    config: FusionConfig = DEFAULT_FUSION,
) -> FusionResult:
    """Fuses the M candidates of one object.

    R: (M, 3, 3); t: (M, 3); log_likelihood: (M,), required by the 'likelihood' method
    -> :class:`FusionResult`.
    """
    num = R.shape[0]
    if config.method == "mean":
        return FusionResult(
            R=chordal_mean(R), t=t.mean(dim=0), members=torch.ones(num, dtype=torch.bool)
        )
    if config.method not in ("likelihood", "cluster"):
        raise ValueError(f"unknown fusion method {config.method!r}")
    if config.method == "likelihood":
        if log_likelihood is None or not torch.isfinite(log_likelihood).all():
            raise ValueError("likelihood fusion needs finite log-likelihoods for all candidates")
        keep = max(1, math.ceil(config.top_fraction * num))
        order = torch.argsort(log_likelihood, descending=True, stable=True)[:keep]
    else:
        order = torch.arange(num)
    R_kept = R[order]
    distance = symmetric_rotation_error(R_kept[:, None], R_kept[None, :], symmetry=symmetry)
    neighbours = distance < config.radius
    # Kept candidates are sorted by likelihood (or index), and argmax returns the first
    # maximum, so ties in neighbour count go to the likelier candidate.
    centre = int(neighbours.sum(dim=1).argmax())
    chosen = order[neighbours[centre]]
    mapped = nearest_equivalent(R[chosen], reference=R_kept[centre], symmetry=symmetry)
    members = torch.zeros(num, dtype=torch.bool)
    members[chosen] = True
    return FusionResult(R=chordal_mean(mapped), t=t[chosen].mean(dim=0), members=members)
