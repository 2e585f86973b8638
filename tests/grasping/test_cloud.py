"""Point-cloud helpers: normals face the camera, curvature axes follow a cylinder, and the
closing region measures what lies between the fingers."""

from __future__ import annotations

import numpy as np
import pytest

from geometry.rigid import make_T
from grasping.antipodal_frames import antipodal_pairs, farthest_points
from grasping.closing_region import closing_region
from grasping.cloud import surface_points, voxel_thin
from grasping.frames import grasp_rotation


def _cap(rng, radius: float = 0.05, num: int = 800) -> np.ndarray:
    """Points on the upper half of a sphere at the origin."""
    v = rng.normal(size=(num, 3))
    v[:, 2] = np.abs(v[:, 2])
    return radius * v / np.linalg.norm(v, axis=1, keepdims=True)


def test_normals_face_the_viewpoint_and_are_the_sphere_normals() -> None:
    points = _cap(np.random.default_rng(0))
    above = np.array([0.0, 0.0, 1.0])
    surface = surface_points(points, viewpoint=above)
    truth = points / np.linalg.norm(points, axis=1, keepdims=True)
    assert np.all(np.sum(surface.normals * (above - points), axis=1) > 0.0)
    assert np.quantile(np.sum(surface.normals * truth, axis=1), 0.05) > 0.95
    # Inside a bowl (the camera above the sphere's centre), the normals point inwards.
    inside = surface_points(-points + [0.0, 0.0, 0.06], viewpoint=[0.0, 0.0, 0.3])
    assert np.median(inside.normals[:, 2]) > 0.5
    unit = np.linalg.norm(surface.normals, axis=1)
    np.testing.assert_allclose(unit, 1.0, atol=1e-9)
    np.testing.assert_allclose(np.sum(surface.axes * surface.normals, axis=1), 0.0, atol=1e-9)


def test_the_curvature_axis_of_a_cylinder_is_its_axis() -> None:
    rng = np.random.default_rng(1)
    a, z = rng.uniform(-1.2, 1.2, 1500), rng.uniform(0.0, 0.1, 1500)
    points = np.stack([0.03 * np.cos(a), 0.03 * np.sin(a), z], axis=-1)
    surface = surface_points(points, neighbours=16, viewpoint=[1.0, 0.0, 0.05])
    assert np.median(np.abs(surface.axes[:, 2])) > 0.9
    assert np.median(surface.flatness) > 0.5


def test_too_few_points_for_normals_is_an_error() -> None:
    with pytest.raises(ValueError, match="at least 3"):
        surface_points(np.zeros((2, 3)))


def _top_face(width: float, length: float, spacing: float = 0.003) -> np.ndarray:
    """A box's top face (width along x, length along y) at height 0.05."""
    gx, gy = np.meshgrid(
        np.arange(-width / 2, width / 2 + 1e-9, spacing),
        np.arange(-length / 2, length / 2 + 1e-9, spacing),
    )
    return np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, 0.05)], axis=-1)


def _top_down(closing: np.ndarray, origin=(0.0, 0.0, 0.03)) -> np.ndarray:
    R = grasp_rotation(approach=np.array([0.0, 0.0, -1.0]), closing=np.asarray(closing, float))
    return make_T(R, np.asarray(origin, dtype=float))


def test_the_closing_region_measures_the_span_and_the_boundary() -> None:
    surface = surface_points(_top_face(0.05, 0.12), viewpoint=[0.3, 0.0, 0.5])
    diagonal = np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0)
    T = np.stack([_top_down([1.0, 0.0, 0.0]), _top_down(diagonal, (0.012, 0.045, 0.03))])
    region = closing_region(T, np.zeros((2, 2)), surface)
    assert region.found.all()
    assert region.width[0] == pytest.approx(0.05, abs=0.004)
    # Seen only from above, the walls the fingers meet are unseen; their boundary is
    # straight across the pads, or a corner pinched diagonally.
    assert not region.seen.any()
    assert np.all(region.edge_alignment[0] > 0.95)
    assert np.nanmin(region.edge_alignment[1]) < 0.85
    assert region.bounded[0].all()
    # The part is centred between the fingers.
    T_obj = np.linalg.inv(T[0]) @ region.T_world_grasp[0]
    assert abs(T_obj[1, 3]) < 0.003
    empty = closing_region(
        _top_down([1.0, 0.0, 0.0], (0.3, 0.3, 0.03))[None], np.zeros((1, 2)), surface
    )
    assert not empty.found.any() and np.isnan(empty.width).all()


def test_antipodal_pairs_lie_inside_both_friction_cones() -> None:
    rng = np.random.default_rng(2)
    a, z = rng.uniform(0.0, 2 * np.pi, 2000), rng.uniform(0.0, 0.05, 2000)
    points = np.stack([0.03 * np.cos(a), 0.03 * np.sin(a), z], axis=-1)
    surface = surface_points(points, neighbours=16)
    cos_cone = np.cos(np.arctan(0.5))
    seeds = farthest_points(points, 64)
    seed, partner = antipodal_pairs(surface, seeds, cos_cone=cos_cone, max_width=0.075)
    assert len(seed) >= 32
    d = points[partner] - points[seed]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    assert np.all(-np.sum(surface.normals[seed] * d, axis=1) >= cos_cone - 1e-6)
    assert np.all(np.sum(surface.normals[partner] * d, axis=1) >= cos_cone - 1e-6)
    assert np.all(np.linalg.norm(points[partner] - points[seed], axis=1) <= 0.075)


def test_a_voxel_index_thins_every_subset_as_voxel_thin_does() -> None:
    from grasping.cloud import VoxelIndex

    rng = np.random.default_rng(0)
    points = rng.uniform(-0.3, 0.3, (5000, 3))
    index = VoxelIndex(points, 0.02)
    np.testing.assert_array_equal(index.thin(), voxel_thin(points, 0.02))
    for k in range(5):
        keep = rng.random(len(points)) < 0.2 * (k + 1)
        np.testing.assert_array_equal(index.thin(keep), voxel_thin(points[keep], 0.02))
    assert index.thin(np.zeros(len(points), bool)).shape == (0, 3)
    assert VoxelIndex(np.zeros((0, 3)), 0.01).thin().shape == (0, 3)
