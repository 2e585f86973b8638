"""SO(3) geometry: exp/log round trips near 0 and pi, Haar sampling, distances, conversions."""

from __future__ import annotations

import math

import pytest
import torch
from scipy.spatial.transform import Rotation

from perception.so3 import (
    Exp,
    Log,
    chordal_mean,
    geodesic_distance,
    geodesic_interpolate,
    hat,
    project_to_so3,
    quat_wxyz_to_rotmat,
    random_rotation,
    rotmat_to_quat_wxyz,
    vee,
)

DTYPES = [torch.float32, torch.float64]
# Round-trip tolerance per dtype (absolute, radians).
TOL = {torch.float32: 2e-6, torch.float64: 1e-12}


def _unit(num: int, gen: torch.Generator, dtype: torch.dtype) -> torch.Tensor:
    v = torch.randn(num, 3, generator=gen, dtype=torch.float64)
    return (v / v.norm(dim=-1, keepdim=True)).to(dtype)


def _assert_rotations(R: torch.Tensor, atol: float) -> None:
    eye = torch.eye(3, dtype=R.dtype)
    assert torch.allclose(R.transpose(-1, -2) @ R, eye.expand_as(R), atol=atol)
    assert torch.allclose(torch.linalg.det(R), torch.ones(R.shape[:-2], dtype=R.dtype), atol=atol)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-6, 1e-4, 1e-2, 0.5, 2.0])
def test_log_exp_round_trip_small_and_medium(dtype, angle):
    gen = torch.Generator().manual_seed(0)
    w = _unit(64, gen, dtype) * angle
    assert torch.allclose(Log(Exp(w)), w, atol=TOL[dtype], rtol=0)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("gap", [1e-1, 1e-2, 1e-3])
def test_log_exp_round_trip_near_pi(dtype, gap):
    # float32 cannot tell pi - 1e-4 from pi well enough to fix the axis sign below ~1e-3.
    gen = torch.Generator().manual_seed(1)
    w = _unit(64, gen, dtype) * (math.pi - gap)
    assert torch.allclose(Log(Exp(w)), w, atol=10 * TOL[dtype], rtol=0)


@pytest.mark.parametrize("gap", [1e-5, 1e-7, 0.0])
def test_log_near_and_at_pi_float64(gap):
    gen = torch.Generator().manual_seed(2)
    w = _unit(64, gen, torch.float64) * (math.pi - gap)
    w_back = Log(Exp(w))
    # At pi the axis sign is arbitrary; the rotation and the angle are not.
    assert torch.allclose(w_back.norm(dim=-1), w.norm(dim=-1), atol=1e-9)
    assert torch.allclose(Exp(w_back), Exp(w), atol=1e-12)


@pytest.mark.parametrize("dtype", DTYPES)
def test_exp_matches_scipy_and_is_a_rotation(dtype):
    gen = torch.Generator().manual_seed(3)
    w = torch.randn(100, 3, generator=gen, dtype=torch.float64) * 2
    R = Exp(w.to(dtype))
    _assert_rotations(R, atol=TOL[dtype] * 10)
    expected = torch.from_numpy(Rotation.from_rotvec(w.numpy()).as_matrix())
    assert torch.allclose(R.double(), expected, atol=TOL[dtype] * 10)


def test_exp_derivative_at_zero_is_hat():
    # The likelihood differentiates Exp at 0; the derivative along e_i must be hat(e_i).
    J = torch.autograd.functional.jacobian(Exp, torch.zeros(3, dtype=torch.float64))
    for i in range(3):
        assert torch.allclose(J[..., i], hat(torch.eye(3, dtype=torch.float64)[i]))
    assert torch.isfinite(J).all()


def test_exp_gradcheck_away_from_and_at_zero():
    for w in (torch.tensor([0.3, -0.2, 1.1]), torch.tensor([1e-4, 0.0, -2e-4])):
        w = w.double().requires_grad_(True)
        assert torch.autograd.gradcheck(Exp, (w,))


def test_hat_vee_cross():
    gen = torch.Generator().manual_seed(4)
    w, v = torch.randn(2, 10, 3, generator=gen, dtype=torch.float64)
    assert torch.allclose(hat(w) @ v[..., None], torch.linalg.cross(w, v)[..., None])
    assert torch.allclose(vee(hat(w)), w)


@pytest.mark.parametrize("shape", [(), (7,), (2, 3, 4)])
def test_any_batch_shape(shape):
    gen = torch.Generator().manual_seed(5)
    R = random_rotation(shape, generator=gen, dtype=torch.float64)
    assert R.shape == (*shape, 3, 3)
    assert Log(R).shape == (*shape, 3)
    assert geodesic_distance(R, R).shape == shape
    assert rotmat_to_quat_wxyz(R).shape == (*shape, 4)


@pytest.mark.parametrize("dtype", DTYPES)
def test_random_rotations_are_rotations_and_haar(dtype):
    gen = torch.Generator().manual_seed(6)
    R = random_rotation((20000,), generator=gen, dtype=dtype)
    _assert_rotations(R, atol=TOL[dtype] * 10)
    # Haar: E[R] = 0, and the angle has CDF (theta - sin theta) / pi.
    assert R.double().mean(0).abs().max() < 0.03
    angle = geodesic_distance(torch.eye(3, dtype=dtype), R).double().sort().values
    cdf = (angle - angle.sin()) / math.pi
    empirical = torch.arange(1, len(angle) + 1, dtype=torch.float64) / len(angle)
    assert (cdf - empirical).abs().max() < 0.015  # KS, far above the 1% critical value


def test_geodesic_distance_exact_near_pi():
    gen = torch.Generator().manual_seed(7)
    angles = torch.tensor([1e-7, 1e-3, 1.0, math.pi - 1e-3, math.pi - 1e-7], dtype=torch.float64)
    w = _unit(5, gen, torch.float64) * angles[:, None]
    R0 = random_rotation((5,), generator=gen, dtype=torch.float64)
    assert torch.allclose(geodesic_distance(R0, R0 @ Exp(w)), angles, atol=1e-9, rtol=0)


def test_geodesic_interpolation_endpoints_and_midpoint():
    gen = torch.Generator().manual_seed(8)
    R0, R1 = random_rotation((2, 50), generator=gen, dtype=torch.float64)
    ones = torch.ones(50, dtype=torch.float64)
    assert torch.allclose(geodesic_interpolate(R0, R1, 0 * ones), R0, atol=1e-12)
    assert torch.allclose(geodesic_interpolate(R0, R1, ones), R1, atol=1e-10)
    mid = geodesic_interpolate(R0, R1, 0.5 * ones)
    d = geodesic_distance(R0, R1)
    assert torch.allclose(geodesic_distance(R0, mid), d / 2, atol=1e-9)
    assert torch.allclose(geodesic_distance(mid, R1), d / 2, atol=1e-9)


def test_quaternion_order_and_round_trip():
    R_z90 = torch.tensor(Rotation.from_euler("z", 90, degrees=True).as_matrix())
    quat_wxyz = rotmat_to_quat_wxyz(R_z90)
    assert torch.allclose(quat_wxyz, torch.tensor([math.sqrt(0.5), 0, 0, math.sqrt(0.5)]).double())
    gen = torch.Generator().manual_seed(9)
    R = random_rotation((100,), generator=gen, dtype=torch.float64)
    q = rotmat_to_quat_wxyz(R)
    assert (q[:, 0] >= 0).all()
    assert torch.allclose(quat_wxyz_to_rotmat(q), R, atol=1e-12)
    scipy_xyzw = torch.from_numpy(Rotation.from_matrix(R.numpy()).as_quat())
    scipy_wxyz = scipy_xyzw[:, [3, 0, 1, 2]] * scipy_xyzw[:, 3:].sign()
    assert torch.allclose(q, scipy_wxyz, atol=1e-12)


def test_projection_and_chordal_mean():
    gen = torch.Generator().manual_seed(10)
    R = random_rotation((), generator=gen, dtype=torch.float64)
    noisy = R + 0.01 * torch.randn(3, 3, generator=gen, dtype=torch.float64)
    _assert_rotations(project_to_so3(noisy), atol=1e-12)
    assert geodesic_distance(project_to_so3(noisy), R) < 0.02
    # Symmetric spread about R: the mean is R.
    w = 0.2 * _unit(1, gen, torch.float64)
    spread = torch.stack([R @ Exp(w[0]), R @ Exp(-w[0])])
    assert geodesic_distance(chordal_mean(spread), R) < 1e-9
    weights = torch.tensor([1.0, 0.0], dtype=torch.float64)
    assert geodesic_distance(chordal_mean(spread, weights), spread[0]) < 1e-9
