"""The score-diffusion baseline: its noise grid and its probability-flow ODE with likelihoods,
checked against data distributions whose scores are known in closed form."""

from __future__ import annotations

import math

import pytest
import torch

from perception.methods.score_diffusion import VESchedule, integrate_pf_ode


def test_grid_runs_from_sigma_max_down_to_zero():
    schedule = VESchedule(sigma_min=0.01, sigma_max=2.0)
    grid = schedule.grid(10)
    assert len(grid) == 11 and grid[0] == 2.0 and grid[-1] == 0.0
    assert grid[-2] == pytest.approx(0.01)
    assert all(a > b for a, b in zip(grid, grid[1:]))
    ratios = [b / a for a, b in zip(grid[:-2], grid[1:-1])]
    assert max(ratios) == pytest.approx(min(ratios))  # geometric
    assert schedule.grid(1) == [2.0, 0.0]
    with pytest.raises(ValueError, match="steps"):
        schedule.grid(0)
    with pytest.raises(ValueError, match="sigma_min < sigma_max"):
        VESchedule(sigma_min=1.0, sigma_max=0.5)


def test_time_input_puts_the_data_end_at_one():
    schedule = VESchedule(sigma_min=0.01, sigma_max=2.0)
    s = schedule.time_input(torch.tensor([0.01, 2.0]))
    assert torch.allclose(s, torch.tensor([1.0, 0.0]), atol=1e-6)
    tau = torch.rand(100, generator=torch.Generator().manual_seed(0))
    assert torch.allclose(schedule.time_input(schedule.sigma(tau)), 1 - tau, atol=1e-5)


def test_point_mass_is_reached_exactly():
    """Data at one point x*: the ideal noise prediction is -(x - x*) / sigma, and Euler in
    sigma shrinks the offset by sigma_next / sigma each step, so the last step lands on x*."""
    gen = torch.Generator().manual_seed(1)
    target = torch.randn(12, generator=gen)
    sigmas = VESchedule().grid(6)
    x0 = sigmas[0] * torch.randn((5, 12), generator=gen)
    x, log_p = integrate_pf_ode(
        lambda x, sigma: -(x - target) / sigma, x0, sigmas, likelihood="none"
    )
    assert log_p is None
    assert torch.allclose(x, target.expand(5, 12), atol=1e-5)


@pytest.mark.parametrize("likelihood", ["exact", "hutchinson"])
def test_gaussian_data_gives_the_analytic_flow_and_density(likelihood):
    """Data N(mu, s0^2 I): the level-sigma marginal is N(mu, (s0^2 + sigma^2) I), the ODE
    scales x - mu by sqrt(s0^2 + sigma^2), and log p rises by D/2 log of the variance ratio."""
    gen = torch.Generator().manual_seed(2)
    dim, s0, mu = 12, 0.3, torch.linspace(-0.5, 0.5, 12, dtype=torch.float64)
    sigma_max, sigma_end = 4.0, 0.05
    sigmas = [sigma_max * (sigma_end / sigma_max) ** (i / 399) for i in range(400)]
    x0 = sigma_max * torch.randn((8, dim), generator=gen, dtype=torch.float64)
    x, log_p = integrate_pf_ode(
        lambda x, sigma: -sigma * (x - mu) / (s0**2 + sigma**2),
        x0,
        sigmas,
        likelihood=likelihood,
        generator=gen,
    )
    shrink = math.sqrt((s0**2 + sigma_end**2) / (s0**2 + sigma_max**2))
    assert torch.allclose((x - mu) / (x0 - mu), torch.full_like(x, shrink), rtol=0.01)
    log_p0 = -0.5 * (x0 * x0).sum(-1) / sigma_max**2 - 0.5 * dim * math.log(
        2 * math.pi * sigma_max**2
    )
    expected_gain = 0.5 * dim * math.log((s0**2 + sigma_max**2) / (s0**2 + sigma_end**2))
    assert torch.allclose(
        log_p - log_p0, torch.full((8,), expected_gain, dtype=torch.float64), rtol=0.01
    )
