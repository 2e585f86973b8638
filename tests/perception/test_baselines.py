"""The classical baseline recovers known poses of synthetic, partially seen objects."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.transform import Rotation

from perception.baselines import CategoryTemplate, IcpEstimator
from perception.baselines.hypotheses import initial_rotations
from perception.estimator import Classifier, Estimator, PoseEstimate
from perception.evaluation.metrics import rotation_error, symmetric_box_iou
from perception.symmetry import Symmetry

BOX_SIZE = np.array([0.16, 0.10, 0.06])
CAN = Symmetry.continuous(flip=True)


def _box_mesh(size=BOX_SIZE) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=size)


def _can_mesh(radius=0.035, height=0.12) -> trimesh.Trimesh:
    return trimesh.creation.cylinder(radius=radius, height=height, sections=64)


def _pose(rotvec, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


def _observe(mesh, T_cam_obj, rng, *, num=1024, noise=0.001) -> np.ndarray:
    """(num, 3) noisy camera-frame points of the side of a convex mesh the camera sees."""
    points, faces = trimesh.sample.sample_surface(mesh, 20_000, seed=rng)
    points_cam = points @ T_cam_obj[:3, :3].T + T_cam_obj[:3, 3]
    normals_cam = mesh.face_normals[faces] @ T_cam_obj[:3, :3].T
    seen = points_cam[np.einsum("ij,ij->i", normals_cam, points_cam) < 0]
    return seen[rng.choice(len(seen), num)] + rng.normal(0.0, noise, (num, 3))


@pytest.fixture(scope="module")
def estimator() -> IcpEstimator:
    return IcpEstimator(
        {
            "box": CategoryTemplate.from_mesh(_box_mesh(), Symmetry.box()),
            "can": CategoryTemplate.from_mesh(_can_mesh(), CAN),
        }
    )


# Oblique views: the camera sees three faces of the box, or the side and one end of the can.
POSES = [
    _pose((-1.15, 1.09, 2.39), (-0.04, -0.01, 0.79)),
    _pose((1.36, 0.53, 2.28), (0.03, 0.0, 0.57)),
    _pose((-2.42, -1.33, 1.22), (0.0, -0.03, 0.77)),
]


@pytest.mark.parametrize("T_cam_obj", POSES)
def test_recovers_a_box_pose_and_size(estimator, T_cam_obj):
    rng = np.random.default_rng(0)
    scale = np.array([1.1, 0.9, 1.05])  # an instance off the template's nominal size
    true_size = BOX_SIZE * scale
    est = estimator.estimate(_observe(_box_mesh(true_size), T_cam_obj, rng), "box")
    R, R_est = T_cam_obj[:3, :3], est.T_cam_obj[:3, :3]
    assert np.degrees(rotation_error(R, R_est, Symmetry.box())) < 2.0
    assert np.linalg.norm(est.T_cam_obj[:3, 3] - T_cam_obj[:3, 3]) < 0.01
    assert np.abs(est.size / true_size - 1.0).max() < 0.12
    assert symmetric_box_iou(T_cam_obj, true_size, est.T_cam_obj, est.size, Symmetry.box()) > 0.75


def test_an_unseen_depth_keeps_the_templates_aspect(estimator):
    # Face-on, only the box's top is seen: its height comes from the template's proportions.
    T_cam_obj = _pose((0.0, 0.1, 0.05), (0.02, 0.01, 0.6))
    true_size = 1.1 * BOX_SIZE
    est = estimator.estimate(
        _observe(_box_mesh(true_size), T_cam_obj, np.random.default_rng(0)), "box"
    )
    assert (
        np.degrees(rotation_error(T_cam_obj[:3, :3], est.T_cam_obj[:3, :3], Symmetry.box())) < 2.0
    )
    assert np.linalg.norm(est.T_cam_obj[:3, 3] - T_cam_obj[:3, 3]) < 0.005
    np.testing.assert_allclose(est.size / true_size, 1.0, atol=0.05)


@pytest.mark.parametrize("T_cam_obj", POSES)
def test_recovers_a_can_pose_and_size(estimator, T_cam_obj):
    rng = np.random.default_rng(1)
    radius, height = 0.04, 0.11
    true_size = np.array([2 * radius, 2 * radius, height])
    est = estimator.estimate(_observe(_can_mesh(radius, height), T_cam_obj, rng), "can")
    assert np.degrees(rotation_error(T_cam_obj[:3, :3], est.T_cam_obj[:3, :3], CAN)) < 2.0
    assert np.linalg.norm(est.T_cam_obj[:3, 3] - T_cam_obj[:3, 3]) < 0.01
    assert np.abs(est.size / true_size - 1.0).max() < 0.12
    assert est.size[0] == pytest.approx(est.size[1])  # a round cross-section


def test_returns_the_estimators_type_with_ranked_candidates(estimator):
    rng = np.random.default_rng(2)
    est = estimator.estimate(_observe(_box_mesh(), POSES[0], rng), "box", num_candidates=5)
    assert isinstance(est, PoseEstimate)
    assert est.category == "box" and est.symmetry == Symmetry.box()
    assert est.samples_T_cam_obj.shape == (5, 4, 4) and est.log_likelihoods.shape == (5,)
    np.testing.assert_array_equal(est.samples_T_cam_obj[0], est.T_cam_obj)
    assert np.all(np.diff(est.log_likelihoods) <= 0)
    R = est.samples_T_cam_obj[:, :3, :3]
    np.testing.assert_allclose(
        R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-9
    )
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)
    assert est.timing_ms["total"] >= est.timing_ms["screen"] > 0


def test_batch_matches_single_estimates(estimator):
    box = _observe(_box_mesh(), POSES[0], np.random.default_rng(5))
    can = _observe(_can_mesh(), POSES[1], np.random.default_rng(6))
    batch = estimator.estimate_batch([box, can], ["box", "can"], num_candidates=2)
    assert [e.category for e in batch] == ["box", "can"]
    np.testing.assert_array_equal(
        batch[1].T_cam_obj, estimator.estimate(can, "can", num_candidates=2).T_cam_obj
    )
    assert estimator.categories == ("box", "can")
    with pytest.raises(ValueError):
        estimator.estimate_batch([box], ["box", "can"])


def test_is_deterministic(estimator):
    points = _observe(_can_mesh(), POSES[1], np.random.default_rng(3))
    a = estimator.estimate(points, "can", num_candidates=2)
    b = estimator.estimate(points, "can", num_candidates=2)
    np.testing.assert_array_equal(a.T_cam_obj, b.T_cam_obj)
    np.testing.assert_array_equal(a.size, b.size)


def test_rejects_bad_input(estimator):
    points = _observe(_box_mesh(), POSES[0], np.random.default_rng(4))
    with pytest.raises(KeyError):
        estimator.estimate(points, "teapot")
    with pytest.raises(ValueError):
        estimator.estimate(points[:5], "box")
    bad = points.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError):
        estimator.estimate(bad, "box")


def test_initial_rotations_respect_the_symmetry():
    # Cube group (24) modulo the box group (4), at two yaws; axis directions: 6, or 3 with
    # the flip; no symmetry: all 24 at two yaws.
    assert len(initial_rotations(Symmetry.box(), 2)) == 12
    assert len(initial_rotations(CAN, 2)) == 3
    assert len(initial_rotations(Symmetry.continuous(flip=False), 2)) == 6
    assert len(initial_rotations(Symmetry.none(), 2)) == 48


def test_template_from_points_estimates_outward_normals():
    mesh = _box_mesh()
    points, faces = trimesh.sample.sample_surface_even(mesh, 2000, seed=0)
    tpl = CategoryTemplate.from_points(points, Symmetry.box())
    agree = np.einsum("ij,ij->i", tpl.normals_obj, mesh.face_normals[faces])
    assert np.mean(agree > 0) > 0.99  # turned outwards
    assert np.mean(agree > 0.9) > 0.8  # and accurate but next to an edge
    np.testing.assert_allclose(tpl.size, BOX_SIZE, atol=0.005)
    assert 0.002 < tpl.spacing < 0.02


def test_icp_is_an_estimator_the_pipeline_calls_as_it_calls_the_learned_one(
    estimator, tiny_estimator
):
    # One interface: the pipeline passes its generator to whichever estimator it holds.
    assert isinstance(estimator, Estimator) and isinstance(tiny_estimator, Estimator)
    assert isinstance(tiny_estimator, Classifier) and not isinstance(estimator, Classifier)
    assert not isinstance(object(), Estimator)
    box = _observe(_box_mesh(), POSES[0], np.random.default_rng(5))
    seeded = estimator.estimate_batch(
        [box], ["box"], num_candidates=2, generator=torch.Generator().manual_seed(3)
    )[0]
    plain = estimator.estimate_batch([box], ["box"], num_candidates=2)[0]
    np.testing.assert_array_equal(seeded.samples_T_cam_obj, plain.samples_T_cam_obj)


def test_the_icp_tracker_follows_a_moved_box_from_its_previous_pose(estimator):
    rng = np.random.default_rng(3)
    T0 = POSES[0]
    first = estimator.estimate(_observe(_box_mesh(), T0, rng), "box")
    # The box turned 8 degrees and moved 1.5 cm: ICP from the previous pose follows it.
    motion = _pose((0.0, np.radians(8.0), 0.0), (0.015, 0.0, 0.0))
    T1 = T0.copy()
    T1[:3, :3] = motion[:3, :3] @ T0[:3, :3]
    T1[:3, 3] = T0[:3, 3] + motion[:3, 3]
    tracked = estimator.track(_observe(_box_mesh(), T1, rng), "box", first)
    before = np.degrees(rotation_error(T1[:3, :3], first.T_cam_obj[:3, :3], Symmetry.box()))
    after = np.degrees(rotation_error(T1[:3, :3], tracked.T_cam_obj[:3, :3], Symmetry.box()))
    assert before > 6.0 and after < 2.0, (before, after)
    assert np.linalg.norm(tracked.T_cam_obj[:3, 3] - T1[:3, 3]) < 0.01
    assert tracked.samples_T_cam_obj.shape == (1, 4, 4)
    with pytest.raises(ValueError, match="camera-frame"):
        estimator.track(_observe(_box_mesh(), T1, rng), "box", first.transformed(np.eye(4)))
    with pytest.raises(ValueError, match="iterations"):
        estimator.track(_observe(_box_mesh(), T1, rng), "box", first, iterations=0)
