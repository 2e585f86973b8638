"""The box refinement: it recovers a face-aligned pose from tens of degrees off, keeps a
good pose where it is, refuses fits that do not improve, and rejects bad input."""

from __future__ import annotations

import numpy as np
import pytest

from perception.baselines.hypotheses import exp_so3
from perception.evaluation.metrics import rotation_error
from perception.refine import refine_box_pose
from perception.symmetry import Symmetry, symmetry_from_size


def _visible_surface(size: np.ndarray, T: np.ndarray, rng, n: int = 1500, noise: float = 1e-3):
    """Points on the faces of a box (extents ``size``, pose ``T``) that a camera at the
    origin sees, with Gaussian depth-like noise."""
    half = size / 2
    points = []
    while len(points) < n:
        k, s = rng.integers(3), rng.choice([-1.0, 1.0])
        q = rng.uniform(-half, half)
        q[k] = s * half[k]
        p = T[:3, :3] @ q + T[:3, 3]
        if (T[:3, :3][:, k] * s) @ -p > 0:
            points.append(p)
    return np.asarray(points) + rng.normal(0.0, noise, (n, 3))


def _pose(rng, distance: float = 0.7) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = exp_so3(rng.normal(size=3))
    T[:3, 3] = [rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), distance]
    return T


def _perturbed(T: np.ndarray, rng, degrees: float, metres: float) -> np.ndarray:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    out = T.copy()
    out[:3, :3] = T[:3, :3] @ exp_so3(np.radians(degrees) * axis)
    out[:3, 3] += metres * rng.normal(size=3) / np.sqrt(3)
    return out


def _error_deg(size: np.ndarray, R_true: np.ndarray, R: np.ndarray) -> float:
    group = symmetry_from_size(Symmetry.box(), size)
    return float(np.degrees(rotation_error(R_true, R, group)))


@pytest.mark.parametrize(
    "size",
    [np.array([0.08, 0.08, 0.08]), np.array([0.16, 0.11, 0.035]), np.array([0.1, 0.1, 0.02])],
)
def test_a_pose_tens_of_degrees_off_is_brought_back_to_the_faces(size):
    rng = np.random.default_rng(0)
    for _ in range(10):
        T = _pose(rng)
        points = _visible_surface(size, T, rng)
        start = _perturbed(T, rng, degrees=rng.uniform(10, 25), metres=0.006)
        fit = refine_box_pose(points, start, size * rng.uniform(0.97, 1.03, 3))
        assert fit.accepted and fit.rms_after_m < fit.rms_before_m
        assert fit.rms_after_m < 2e-3  # about the noise, not the start's misfit
        assert _error_deg(size, T[:3, :3], fit.T_cam_obj[:3, :3]) < 2.0
        # The size is 3% off: the centre may be off by half of that along each axis.
        assert np.linalg.norm(fit.T_cam_obj[:3, 3] - T[:3, 3]) < 0.01


def test_a_pose_already_on_the_faces_stays_there():
    rng = np.random.default_rng(1)
    size = np.array([0.14, 0.07, 0.05])
    T = _pose(rng)
    fit = refine_box_pose(_visible_surface(size, T, rng), T, size)
    assert _error_deg(size, T[:3, :3], fit.T_cam_obj[:3, :3]) < 0.5
    assert np.linalg.norm(fit.T_cam_obj[:3, 3] - T[:3, 3]) < 1e-3


def test_a_turn_beyond_the_limit_is_refused_and_the_input_returned():
    rng = np.random.default_rng(2)
    size = np.array([0.08, 0.08, 0.08])
    T = _pose(rng)
    start = _perturbed(T, rng, degrees=20, metres=0.0)
    fit = refine_box_pose(_visible_surface(size, T, rng), start, size, max_rotation_rad=0.05)
    assert not fit.accepted
    np.testing.assert_array_equal(fit.T_cam_obj, start)
    assert fit.rms_after_m == fit.rms_before_m


@pytest.mark.parametrize(
    "points, T, size, message",
    [
        (np.zeros((3, 3)), np.eye(4), np.ones(3), "N >= 6"),
        (np.zeros((10, 2)), np.eye(4), np.ones(3), "N >= 6"),
        (np.zeros((10, 3)), np.eye(3), np.ones(3), "three positive extents"),
        (np.zeros((10, 3)), np.eye(4), np.array([0.1, 0.0, 0.1]), "three positive extents"),
    ],
)
def test_bad_input_is_a_clear_error(points, T, size, message):
    with pytest.raises(ValueError, match=message):
        refine_box_pose(points, T, size)
