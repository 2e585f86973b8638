"""Change-of-variables log-likelihood: exact on known flows, divergences vs brute force."""

from __future__ import annotations

import math

import pytest
import torch

from perception.methods.flow import sample_prior
from perception.methods.likelihood import (
    LOG_HAAR,
    exact_divergence,
    hutchinson_divergence,
    log_prior,
    solve_with_log_likelihood,
)
from perception.methods.rfm import ConditionedField
from perception.networks import RFMPoseModel
from perception.so3 import Exp

F64 = torch.float64


def _prior(num: int, seed: int, sigma: float = 1.0):
    return sample_prior(
        (num,), sigma=sigma, generator=torch.Generator().manual_seed(seed), dtype=F64
    )


def _random_field(seed: int):
    """A smooth nonlinear field on SO(3) x R^3 (a small tanh MLP of R, t and s)."""
    gen = torch.Generator().manual_seed(seed)
    W1 = torch.randn(13, 32, generator=gen, dtype=F64) / 3
    W2 = torch.randn(32, 6, generator=gen, dtype=F64) / 4

    def field(R, t, s):
        s_col = torch.full((*t.shape[:-1], 1), s, dtype=t.dtype)
        v = torch.tanh(torch.cat((R.flatten(-2), t, s_col), -1) @ W1) @ W2
        return v[..., :3], v[..., 3:]

    return field


def test_log_prior_value():
    sigma = 0.7
    t0 = torch.tensor([[0.0, 0.0, 0.0], [0.1, -0.2, 0.3]], dtype=F64)
    expected = -math.log(8 * math.pi**2) - 1.5 * math.log(2 * math.pi * sigma**2)
    expected = torch.tensor([expected, expected - 0.5 * 0.14 / sigma**2], dtype=F64)
    assert torch.allclose(log_prior(t0, sigma=sigma), expected)
    assert pytest.approx(-math.log(8 * math.pi**2)) == LOG_HAAR


@pytest.mark.parametrize("divergence", ["exact", "hutchinson"])
def test_zero_field_gives_the_prior_exactly(divergence):
    R0, t0 = _prior(50, 0, sigma=0.5)

    def zero(R, t, s):
        return torch.zeros_like(t), torch.zeros_like(t)

    solution, log_p = solve_with_log_likelihood(
        zero, R0, t0, sigma=0.5, steps=5, divergence=divergence
    )
    assert torch.equal(log_p, log_prior(t0, sigma=0.5))
    assert torch.equal(solution.R, R0)


def test_linear_translation_field_has_its_analytic_density():
    # v_t = A t, v_R = w (left-invariant, divergence-free): t1 = expm(A) t0, density
    # p1(x1) = p0(expm(-A) t1) * exp(-tr A) on the translation part, Haar on the rotation.
    A = torch.tensor([[0.3, 0.5, 0.0], [-0.2, -0.6, 0.1], [0.0, 0.4, 0.9]], dtype=F64)
    w = torch.tensor([0.2, -0.1, 0.3], dtype=F64)
    R0, t0 = _prior(40, 1)

    def field(R, t, s):
        return w.expand_as(t), t @ A.T

    solution, log_p = solve_with_log_likelihood(
        field, R0, t0, sigma=1.0, steps=200, method="midpoint", divergence="exact"
    )
    assert torch.allclose(solution.R, R0 @ Exp(w), atol=1e-9)
    t_back = solution.t @ torch.linalg.matrix_exp(-A).T
    analytic = log_prior(t_back, sigma=1.0) - torch.trace(A)
    assert torch.allclose(log_p, analytic, atol=1e-5)


def _brute_force_divergence(field, R, t, s):
    """Trace of the Jacobian w.r.t. the true chart (R Exp(eps_R), t + eps_t), one sample."""

    def f(eps):
        v_R, v_t = field(R @ Exp(eps[:3]), t + eps[3:], s)
        return torch.cat((v_R, v_t))

    return torch.trace(torch.autograd.functional.jacobian(f, torch.zeros(6, dtype=F64)))


def test_exact_divergence_matches_the_full_jacobian():
    field = _random_field(2)
    R, t = _prior(8, 3)
    v_R, v_t, div = exact_divergence(field, R, t, 0.4)
    ref_R, ref_t = field(R, t, 0.4)
    assert torch.allclose(v_R, ref_R) and torch.allclose(v_t, ref_t)
    brute = torch.stack([_brute_force_divergence(field, R[i], t[i], 0.4) for i in range(8)])
    assert torch.allclose(div, brute, atol=1e-12)
    assert div.abs().min() > 1e-3  # the test field is far from divergence-free


def test_hutchinson_is_unbiased():
    field = _random_field(4)
    R, t = _prior(4, 5)
    exact = exact_divergence(field, R, t, 0.7)[2]
    gen = torch.Generator().manual_seed(6)
    reps = 4000
    estimates = hutchinson_divergence(
        field, R.expand(reps, 4, 3, 3), t.expand(reps, 4, 3), 0.7, generator=gen
    )[2]
    stderr = estimates.std(dim=0) / math.sqrt(reps)
    assert ((estimates.mean(dim=0) - exact).abs() < 4 * stderr + 1e-9).all()


def test_unknown_divergence_is_rejected():
    R0, t0 = _prior(2, 7)
    with pytest.raises(ValueError, match="divergence"):
        solve_with_log_likelihood(_random_field(0), R0, t0, sigma=1.0, steps=2, divergence="x")


def test_forward_mode_network_matches_autograd(tiny_config):
    # The estimator's network pushes tangents itself; it must agree with autograd.
    torch.manual_seed(0)
    model = RFMPoseModel(tiny_config()).double()
    cond = model.condition(torch.randn(2, 40, 3, dtype=F64), torch.tensor([0, 2]))
    fast = ConditionedField(model.field, model.field.context(cond)[:, None])

    def plain(R, t, s):  # the same field without the jvp method
        return fast(R, t, s)

    R, t = sample_prior((2, 5), sigma=1.0, generator=torch.Generator().manual_seed(1), dtype=F64)
    with torch.no_grad():
        v_fast = exact_divergence(fast, R, t, 0.3)
    v_auto = exact_divergence(plain, R, t, 0.3)
    for a, b in zip(v_fast, v_auto):
        assert torch.allclose(a, b, atol=1e-10)
    with torch.no_grad():
        h_fast = hutchinson_divergence(fast, R, t, 0.3, generator=torch.Generator().manual_seed(2))
    h_auto = hutchinson_divergence(plain, R, t, 0.3, generator=torch.Generator().manual_seed(2))
    assert torch.allclose(h_fast[2], h_auto[2], atol=1e-10)
