"""Fusion: the dominant mode wins, modes never blend, symmetric spreads fuse correctly."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from perception.fusion import FusionConfig, fuse
from perception.so3 import Exp, geodesic_distance, random_rotation
from perception.symmetry import Symmetry
from perception.symmetry_ops import symmetric_rotation_error

F64 = torch.float64


def _cloud(R: torch.Tensor, num: int, spread: float, gen: torch.Generator) -> torch.Tensor:
    """``num`` rotations scattered about R by ~``spread`` rad."""
    return R @ Exp(spread * torch.randn(num, 3, generator=gen, dtype=F64))


def _two_modes(seed: int):
    gen = torch.Generator().manual_seed(seed)
    R_a = random_rotation((), generator=gen, dtype=F64)
    R_b = R_a @ Exp(torch.tensor([0.0, math.pi / 2, 0.0], dtype=F64))  # 90 deg away
    R = torch.cat([_cloud(R_a, 30, 0.03, gen), _cloud(R_b, 20, 0.03, gen)])
    t = torch.cat([torch.zeros(30, 3, dtype=F64), torch.ones(20, 3, dtype=F64)])
    return R, t, R_a, R_b


@pytest.mark.parametrize("method", ["likelihood", "cluster"])
def test_two_modes_give_a_pose_in_the_larger_one(method):
    R, t, R_a, R_b = _two_modes(0)
    # Likelihoods independent of the mode: the larger mode must win.
    log_lik = torch.randn(50, generator=torch.Generator().manual_seed(5), dtype=F64)
    result = fuse(R, t, log_lik, symmetry=Symmetry.none(), config=FusionConfig(method=method))
    assert geodesic_distance(result.R, R_a) < 0.03
    assert torch.allclose(result.t, torch.zeros(3, dtype=F64))
    assert result.members[:30].any() and not result.members[30:].any()


def test_likelihood_ranking_picks_the_likelier_mode():
    R, t, R_a, R_b = _two_modes(1)
    # The smaller mode is far likelier: after ranking, only it survives the top 40%.
    log_lik = torch.cat([torch.zeros(30), torch.full((20,), 5.0)]).double()
    result = fuse(R, t, log_lik, symmetry=Symmetry.none(), config=FusionConfig(top_fraction=0.4))
    assert geodesic_distance(result.R, R_b) < 0.03
    assert result.members.sum() == 20


def test_plain_mean_blends_the_modes():
    # The ablation: averaging everything lands between the modes, in neither.
    R, t, R_a, R_b = _two_modes(2)
    result = fuse(R, t, None, symmetry=Symmetry.none(), config=FusionConfig(method="mean"))
    assert geodesic_distance(result.R, R_a) > 0.3 and geodesic_distance(result.R, R_b) > 0.3


def _symmetric_spread(symmetry: Symmetry, seed: int):
    gen = torch.Generator().manual_seed(seed)
    R_true = random_rotation((), generator=gen, dtype=F64)
    g = torch.from_numpy(symmetry.sample(60, np.random.default_rng(seed)))
    return R_true, _cloud(R_true, 60, 0.03, gen) @ g


@pytest.mark.parametrize(
    "symmetry",
    [Symmetry.box(), Symmetry.continuous(flip=True), Symmetry.continuous(flip=False)],
    ids=["box", "can", "bottle"],
)
def test_candidates_across_equivalent_modes_fuse_into_one(symmetry):
    R_true, R = _symmetric_spread(symmetry, 3)
    t = torch.zeros(60, 3, dtype=F64)
    for method in ("likelihood", "cluster"):
        config = FusionConfig(method=method)
        result = fuse(R, t, torch.zeros(60, dtype=F64), symmetry=symmetry, config=config)
        assert symmetric_rotation_error(result.R, R_true, symmetry=symmetry) < 0.03
        # Nearly all (kept) candidates join the one mode once symmetry is accounted for.
        kept = 60 * (config.top_fraction if method == "likelihood" else 1.0)
        assert result.members.sum() >= 0.8 * kept
    if symmetry.kind == "discrete":
        mean = fuse(R, t, None, symmetry=symmetry, config=FusionConfig(method="mean"))
        assert symmetric_rotation_error(mean.R, R_true, symmetry=symmetry) > 0.2


def test_likelihood_fusion_needs_likelihoods():
    R, t, _, _ = _two_modes(4)
    with pytest.raises(ValueError, match="log-likelihood"):
        fuse(R, t, None, symmetry=Symmetry.none())
    nan = torch.full((50,), float("nan"), dtype=F64)
    with pytest.raises(ValueError, match="log-likelihood"):
        fuse(R, t, nan, symmetry=Symmetry.none())
