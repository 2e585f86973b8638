"""Symmetry maths: closed-form axis angle, OT pairing vs brute force, symmetric errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from perception.so3 import Exp, geodesic_distance, random_rotation
from perception.symmetry import Symmetry
from perception.symmetry_ops import (
    best_axis_angle,
    group_matrices,
    nearest_equivalent,
    nearest_equivalent_by_category,
    symmetric_rotation_error,
)

CAN = Symmetry.continuous(flip=True)
BOTTLE = Symmetry.continuous(flip=False)
BOX = Symmetry.box()
MUG = Symmetry.none()
Z = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)


def _rotations(num: int, seed: int) -> torch.Tensor:
    return random_rotation(
        (num,), generator=torch.Generator().manual_seed(seed), dtype=torch.float64
    )


def _axis_coset(R1: torch.Tensor, flip: bool, num_angles: int = 3601) -> torch.Tensor:
    """(B, A, 3, 3): R1 Exp(theta z) on a fine grid of theta (and R1 F Exp(theta z))."""
    theta = torch.linspace(-math.pi, math.pi, num_angles, dtype=torch.float64)
    G = Exp(theta[:, None] * Z)
    if flip:
        G = torch.cat([G, Exp(torch.tensor([math.pi, 0.0, 0.0], dtype=torch.float64)) @ G])
    return R1[:, None] @ G


def test_closed_form_angle_matches_grid_search():
    R0, R1 = _rotations(100, 0), _rotations(100, 1)
    theta = best_axis_angle(R0.transpose(-1, -2) @ R1, Z)
    coset = _axis_coset(R1, flip=False)
    grid_best = geodesic_distance(R0[:, None], coset).min(dim=1).values
    closed = geodesic_distance(R0, R1 @ Exp(theta[:, None] * Z))
    # Grid spacing 0.1 deg: the grid optimum is at most that far from the true one.
    assert (closed <= grid_best + 1e-9).all()
    assert torch.allclose(closed, grid_best, atol=math.radians(0.1))


@pytest.mark.parametrize("symmetry", [CAN, BOTTLE], ids=["can", "bottle"])
def test_axis_pairing_never_farther_and_equals_brute_force(symmetry):
    R0, R1 = _rotations(100, 2), _rotations(100, 3)
    R1_star = nearest_equivalent(R1, reference=R0, symmetry=symmetry)
    d_star = geodesic_distance(R0, R1_star)
    assert (d_star <= geodesic_distance(R0, R1) + 1e-9).all()
    brute = geodesic_distance(R0[:, None], _axis_coset(R1, flip=symmetry.flip)).min(dim=1).values
    assert (d_star <= brute + 1e-9).all()
    assert torch.allclose(d_star, brute, atol=math.radians(0.1))
    # The pairing stays in the class of R1: same axis (up to the flip).
    cos = ((R1_star @ Z) * (R1 @ Z)).sum(-1)
    expected = cos.abs() if symmetry.flip else cos
    assert torch.allclose(expected, torch.ones_like(cos), atol=1e-9)


def test_discrete_pairing_equals_enumeration():
    R0, R1 = _rotations(300, 4), _rotations(300, 5)
    R1_star = nearest_equivalent(R1, reference=R0, symmetry=BOX)
    candidates = R1[:, None] @ group_matrices(BOX, dtype=torch.float64)
    brute = geodesic_distance(R0[:, None], candidates).min(dim=1).values
    assert torch.allclose(geodesic_distance(R0, R1_star), brute, atol=1e-12)
    # R1^T R1* is one of the group's elements.
    g = R1.transpose(-1, -2) @ R1_star
    err = (g[:, None] - group_matrices(BOX, dtype=torch.float64)).abs().amax(dim=(-1, -2))
    assert (err.min(dim=1).values < 1e-9).all()


def test_no_symmetry_pairing_is_identity():
    R0, R1 = _rotations(10, 6), _rotations(10, 7)
    assert torch.equal(nearest_equivalent(R1, reference=R0, symmetry=MUG), R1)


def test_pairing_by_category_routes_rows():
    R0, R1 = _rotations(30, 8), _rotations(30, 9)
    cats = torch.arange(30) % 3
    symmetries = [CAN, BOX, MUG]
    mixed = nearest_equivalent_by_category(
        R1, reference=R0, category_index=cats, symmetries=symmetries
    )
    for index, sym in enumerate(symmetries):
        rows = cats == index
        alone = nearest_equivalent(R1[rows], reference=R0[rows], symmetry=sym)
        assert torch.allclose(mixed[rows], alone)


@pytest.mark.parametrize("symmetry", [CAN, BOTTLE, BOX, MUG], ids=["can", "bottle", "box", "mug"])
def test_symmetric_error_is_zero_on_equivalents(symmetry):
    R = _rotations(50, 10)
    g = torch.from_numpy(symmetry.sample(50, np.random.default_rng(0)))
    err = symmetric_rotation_error(R @ g, R, symmetry=symmetry)
    assert err.abs().max() < 1e-6


@pytest.mark.parametrize("symmetry", [CAN, BOTTLE], ids=["can", "bottle"])
def test_axis_error_equals_distance_to_the_class(symmetry):
    # The NOCS axis error is the geodesic distance to the nearest equivalent pose.
    R0, R1 = _rotations(200, 11), _rotations(200, 12)
    err = symmetric_rotation_error(R0, R1, symmetry=symmetry)
    nearest = geodesic_distance(R0, nearest_equivalent(R1, reference=R0, symmetry=symmetry))
    assert torch.allclose(err, nearest, atol=1e-9)


def test_errors_by_kind():
    R = _rotations(1, 13)[0]
    tilt = Exp(torch.tensor([0.3, 0.0, 0.0], dtype=torch.float64))
    yaw = Exp(torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
    # A yaw about the symmetry axis costs nothing for a can, all of it for a mug.
    assert symmetric_rotation_error(R @ yaw, R, symmetry=CAN) < 1e-9
    assert torch.isclose(
        symmetric_rotation_error(R @ yaw, R, symmetry=MUG), torch.tensor(1.0).double()
    )
    # An upside-down can is the same can; an upside-down bottle is 180 deg off.
    flip = Exp(torch.tensor([math.pi, 0.0, 0.0], dtype=torch.float64))
    assert symmetric_rotation_error(R @ flip @ tilt, R, symmetry=CAN) == pytest.approx(0.3)
    assert symmetric_rotation_error(R @ flip, R, symmetry=BOTTLE) == pytest.approx(math.pi)
    # A box: 180 deg about z is free, 90 deg about z is not.
    quarter = Exp(torch.tensor([0.0, 0.0, math.pi / 2], dtype=torch.float64))
    assert symmetric_rotation_error(R @ quarter, R, symmetry=BOX) == pytest.approx(math.pi / 2)


@pytest.mark.parametrize("symmetry", [CAN, BOX], ids=["can", "box"])
def test_pairing_to_a_matrix_reference_minimises_the_frobenius_distance(symmetry):
    # The Euclidean baseline pairs rotations with Gaussian 3 x 3 noise.
    gen = torch.Generator().manual_seed(14)
    X0 = torch.randn(100, 3, 3, generator=gen, dtype=torch.float64)
    R1 = _rotations(100, 15)
    paired = nearest_equivalent(R1, reference=X0, symmetry=symmetry)
    if symmetry.kind == "axis":
        candidates = _axis_coset(R1, flip=True)
    else:
        candidates = R1[:, None] @ group_matrices(symmetry, dtype=torch.float64)
    brute = (candidates - X0[:, None]).square().sum(dim=(-1, -2)).min(dim=1).values
    found = (paired - X0).square().sum(dim=(-1, -2))
    assert (found <= brute + 1e-9).all()
    assert torch.allclose(found, brute, atol=1e-4)


@pytest.mark.parametrize("axis, order", [("x", 4), ("z", 2), ("y", 6)])
def test_a_dihedral_group_is_a_group_of_2n_rotations_about_its_axis(axis, order):
    group = Symmetry.dihedral(axis, order).rotation_matrices()
    assert len(group) == 2 * order
    # Closed under composition: every product is (numerically) one of the elements.
    for a in group:
        for b in group:
            assert np.min(np.abs(group - a @ b).max(axis=(1, 2))) < 1e-9
    # The turns keep the axis, the flips reverse it.
    k = "xyz".index(axis)
    along = group[:, k, k]
    assert np.allclose(sorted(along), [-1.0] * order + [1.0] * order)
