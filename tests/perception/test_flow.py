"""Probability path, target field, loss, OT pairing and the manifold ODE solver."""

from __future__ import annotations

import pytest
import torch

from perception.methods.flow import (
    cfm_loss,
    pair_targets,
    sample_path,
    sample_prior,
    sample_times,
    target_field,
)
from perception.methods.solver import solve
from perception.so3 import Exp, Log, geodesic_distance, random_rotation
from perception.symmetry import Symmetry

F64 = torch.float64


def _endpoints(num: int, seed: int):
    gen = torch.Generator().manual_seed(seed)
    R0, t0 = sample_prior((num,), sigma=1.0, generator=gen, dtype=F64)
    R1 = random_rotation((num,), generator=gen, dtype=F64)
    t1 = torch.randn(num, 3, generator=gen, dtype=F64)
    return R0, t0, R1, t1


def test_prior_samples():
    gen = torch.Generator().manual_seed(0)
    R0, t0 = sample_prior((4000,), sigma=0.5, generator=gen, dtype=F64)
    assert torch.allclose(
        R0.transpose(-1, -2) @ R0, torch.eye(3, dtype=F64).expand_as(R0), atol=1e-12
    )
    assert torch.allclose(torch.linalg.det(R0), torch.ones(4000, dtype=F64))
    assert abs(t0.std().item() - 0.5) < 0.02


def test_path_hits_its_endpoints():
    R0, t0, R1, t1 = _endpoints(100, 1)
    start = sample_path(R0, t0, R1, t1, torch.zeros(100, dtype=F64))
    end = sample_path(R0, t0, R1, t1, torch.ones(100, dtype=F64))
    assert torch.allclose(start.R_s, R0, atol=1e-12) and torch.allclose(start.t_s, t0)
    assert torch.allclose(end.R_s, R1, atol=1e-10) and torch.allclose(end.t_s, t1)


def test_path_is_the_geodesic_at_constant_speed():
    R0, t0, R1, t1 = _endpoints(100, 2)
    s = torch.rand(100, generator=torch.Generator().manual_seed(3), dtype=F64)
    path = sample_path(R0, t0, R1, t1, s)
    d = geodesic_distance(R0, R1)
    assert torch.allclose(geodesic_distance(R0, path.R_s), s * d, atol=1e-9)
    assert torch.allclose(geodesic_distance(path.R_s, R1), (1 - s) * d, atol=1e-9)


def test_target_field_equals_its_definition():
    # u_R = Log(R_s^T R1) / (1 - s) on the path; the code uses the constant Log(R0^T R1).
    R0, t0, R1, t1 = _endpoints(100, 4)
    s = 0.9 * torch.rand(100, generator=torch.Generator().manual_seed(5), dtype=F64)
    path = sample_path(R0, t0, R1, t1, s)
    definition = Log(path.R_s.transpose(-1, -2) @ R1) / (1 - s[:, None])
    assert torch.allclose(path.u_R, definition, atol=1e-9)
    assert torch.allclose(path.u_t, t1 - t0)
    assert torch.allclose(target_field(R0, t0, R1, t1)[0], path.u_R)


def test_time_sampling():
    gen = torch.Generator().manual_seed(6)
    uniform = sample_times((20000,), generator=gen)
    late = sample_times((20000,), late_bias=2.0, generator=gen)
    assert uniform.min() >= 0 and uniform.max() < 1 and late.max() < 1
    assert abs(uniform.mean().item() - 0.5) < 0.01
    assert abs(late.mean().item() - 0.75) < 0.01  # density 3 s^2 has mean 3/4


def test_loss_is_zero_on_the_target_and_weights_translation():
    R0, t0, R1, t1 = _endpoints(10, 7)
    path = sample_path(R0, t0, R1, t1, torch.full((10,), 0.3, dtype=F64))
    loss, parts = cfm_loss(path.u_R, path.u_t, path)
    assert loss.item() == 0.0 and parts == {"rot": 0.0, "trans": 0.0}
    loss, parts = cfm_loss(path.u_R, path.u_t + 1.0, path, translation_weight=0.5)
    assert parts["trans"] == pytest.approx(3.0) and loss.item() == pytest.approx(1.5)


def test_ot_pairing_shortens_paths_and_can_be_skipped():
    R0, _, R1, _ = _endpoints(300, 8)
    cats = torch.arange(300) % 3
    syms = [Symmetry.continuous(flip=True), Symmetry.box(), Symmetry.none()]
    paired = pair_targets(R0, R1, category_index=cats, symmetries=syms)
    d_raw, d_paired = geodesic_distance(R0, R1), geodesic_distance(R0, paired)
    assert (d_paired <= d_raw + 1e-9).all()
    assert (d_paired[cats != 2] < d_raw[cats != 2] - 1e-3).float().mean() > 0.5
    assert torch.equal(paired[cats == 2], R1[cats == 2])


def _target_velocity(R1: torch.Tensor, t1: torch.Tensor):
    """The marginal-free field that points every state at (R1, t1), arriving at s = 1."""

    def field(R, t, s):
        return Log(R.transpose(-1, -2) @ R1) / (1 - s), (t1 - t) / (1 - s)

    return field


@pytest.mark.parametrize("method", ["euler", "midpoint"])
@pytest.mark.parametrize("steps", [1, 10])
def test_solver_carries_the_prior_sample_to_the_target(method, steps):
    R0, t0, R1, t1 = _endpoints(64, 9)
    solution = solve(_target_velocity(R1, t1), R0, t0, steps=steps, method=method)
    assert torch.allclose(solution.R, R1, atol=1e-9)
    assert torch.allclose(solution.t, t1, atol=1e-9)
    assert solution.divergence_integral is None


def test_solver_zero_and_constant_fields():
    R0, t0, _, _ = _endpoints(32, 10)
    zero = solve(lambda R, t, s: (torch.zeros_like(t), torch.zeros_like(t)), R0, t0, steps=5)
    assert torch.equal(zero.R, R0) and torch.equal(zero.t, t0)
    w = torch.tensor([0.4, -1.0, 2.0], dtype=F64)
    const = solve(lambda R, t, s: (w.expand_as(t), w.expand_as(t)), R0, t0, steps=7)
    assert torch.allclose(const.R, R0 @ Exp(w), atol=1e-12)
    assert torch.allclose(const.t, t0 + w)


def test_solver_stays_on_the_manifold_and_batches_any_shape():
    gen = torch.Generator().manual_seed(11)
    R0, t0 = sample_prior((3, 20), sigma=1.0, generator=gen)
    A = torch.randn(3, 3, generator=gen)

    def field(R, t, s):
        return torch.sin(t @ A + s), torch.cos(R.flatten(-2)[..., :3])

    solution = solve(field, R0, t0, steps=50)
    eye = torch.eye(3).expand_as(solution.R)
    assert solution.R.shape == (3, 20, 3, 3)
    assert torch.allclose(solution.R.transpose(-1, -2) @ solution.R, eye, atol=1e-5)


def test_solver_rejects_bad_options():
    R0, t0, _, _ = _endpoints(2, 12)
    field = _target_velocity(R0, t0)
    with pytest.raises(ValueError, match="steps"):
        solve(field, R0, t0, steps=0)
    with pytest.raises(ValueError, match="rk9"):
        solve(field, R0, t0, steps=2, method="rk9")
