"""The camera: intrinsics, exact deprojection, ground-truth consistency, noise, occluders."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest

from envs.camera import CameraIntrinsics, DepthNoise, ViewpointSampler, deproject, look_at, render
from envs.categories import CATEGORY_NAMES, instance_seed, make_instance
from envs.observation import NothingVisibleError, observe, occlude_squares
from envs.scene import TABLE_TOP_Z, SceneConfig, TabletopScene
from envs.sensor import DepthSensor
from geometry.rigid import apply, invert, make_T, rot_z


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    with TabletopScene(None, with_robot=False, cache_dir=tmp_path_factory.mktemp("objects")) as s:
        yield s


def test_intrinsics_match_pybullet_projection():
    K = CameraIntrinsics(width=320, height=240, fov_y=math.radians(45))
    P = np.array(p.computeProjectionMatrixFOV(45.0, 320 / 240, K.near, K.far)).reshape(
        4, 4, order="F"
    )
    assert np.isclose(K.fx, P[0, 0] * K.width / 2) and np.isclose(K.fy, P[1, 1] * K.height / 2)
    assert K.to_dict()["fx"] == K.fx
    with pytest.raises(ValueError, match="fov_y"):
        CameraIntrinsics(fov_y=4.0)


def test_look_at_is_an_opencv_camera_pointing_at_the_target():
    eye, target = np.array([0.9, 0.3, 0.6]), np.array([0.5, 0.0, 0.05])
    T_world_cam = look_at(eye, target)
    R = T_world_cam[:3, :3]
    assert np.allclose(R.T @ R, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
    target_cam = apply(invert(T_world_cam), target[None])[0]
    assert np.allclose(target_cam[:2], 0.0, atol=1e-12) and target_cam[2] > 0
    assert R[2, 1] < 0  # image y (down) points down in the world
    sampler = ViewpointSampler()
    rng = np.random.default_rng(0)
    for _ in range(20):
        distance = np.linalg.norm(sampler.sample(rng)[:3, 3] - np.array(sampler.target))
        assert sampler.distance[0] - 0.1 < distance < sampler.distance[1] + 0.1


@pytest.mark.parametrize("eye", [[0.9, 0.3, 0.6], [0.35, -0.45, 0.5], [0.5, 0.02, 0.85]])
def test_deprojected_box_top_is_at_its_true_height(scene, eye):
    scene.reset(None)
    inst = make_instance("box", instance_seed("test", 1))
    obj = scene.add_object(inst, make_T(rot_z(0.3), [0.5, 0.0, 0.5 * inst.size[2] + 0.002]))
    scene.settle()
    T_world_obj = scene.T_world_obj(obj.body_id)
    frame = render(scene.client, CameraIntrinsics(), look_at(eye, [0.5, 0.0, 0.0], roll=0.3))
    points = frame.points_world(frame.seg == obj.body_id)
    top_z = T_world_obj[2, 3] + 0.5 * inst.size[2]
    # The top face's pixels: above mid-height and inside its outline, away from the sides.
    points_obj = apply(invert(T_world_obj), points)
    interior = np.all(np.abs(points_obj[:, :2]) < 0.5 * inst.size[:2] - 3e-3, axis=1)
    top = points[interior & (points_obj[:, 2] > 0)]
    assert len(top) > 300
    assert np.abs(top[:, 2] - top_z).max() < 1e-3
    table = frame.points_world(frame.seg == scene.table_id)
    assert np.abs(table[:, 2] - TABLE_TOP_Z).max() < 1e-3


def test_points_lie_in_the_true_box_for_every_category(scene):
    rng = np.random.default_rng(1)
    sampler = ViewpointSampler()
    for category in CATEGORY_NAMES:
        for index, lying in ((0, False), (1, category in ("bottle", "can", "box"))):
            inst = make_instance(category, instance_seed("train", index))
            scene.config = SceneConfig(lying_fraction=1.0 if lying else 0.0)
            scene.reset(index, instances=[inst])
            for _ in range(3):
                obs = observe(scene, sampler.sample(rng))
                view = obs.objects[0]
                points_obj = apply(invert(view.T_cam_obj), view.points_cam)
                assert np.all(np.abs(points_obj) <= 0.5 * inst.size + 1e-3), category
                # The points reach the parts of the box they should: the visible top rim.
                if not lying:
                    assert points_obj[:, 2].max() > 0.5 * inst.size[2] - 2e-3, category
                assert view.num_visible == len(view.points_cam) >= 100
                assert 0.9 < view.visible_fraction <= 1.0
    scene.config = SceneConfig()


def test_same_seed_gives_identical_pixels(cache_dir):
    frames = []
    for _ in range(2):
        with TabletopScene(7, config=SceneConfig(clutter_fraction=1.0), cache_dir=cache_dir) as s:
            T_world_cam = ViewpointSampler().sample(np.random.default_rng(3))
            obs = observe(s, T_world_cam, noise=DepthSensor.d435(), rng=np.random.default_rng(4))
            frames.append(obs.rgbd)
    assert np.array_equal(frames[0].rgb, frames[1].rgb)
    assert np.array_equal(frames[0].depth, frames[1].depth)
    assert np.array_equal(frames[0].seg, frames[1].seg)


def test_depth_noise_is_seeded_and_bounded(scene):
    scene.reset(2)
    frame = render(
        scene.client, CameraIntrinsics(), ViewpointSampler().sample(np.random.default_rng(0))
    )
    noise = DepthNoise()
    a = noise.apply(frame.depth, np.random.default_rng(5))
    b = noise.apply(frame.depth, np.random.default_rng(5))
    assert np.array_equal(a, b)
    kept = (a > 0) & (frame.depth > 0)
    error = a[kept] - frame.depth[kept]
    assert 0 < np.abs(error).mean() < 3 * noise.axial_std
    assert (frame.depth > 0).sum() - kept.sum() > 0  # some pixels dropped
    assert not np.any(a[frame.depth == 0])


def test_occluders_hide_about_the_requested_share(scene):
    scene.config = SceneConfig(clutter_fraction=1.0)
    scene.reset(4)
    scene.config = SceneConfig()
    frame = render(scene.client, CameraIntrinsics(), look_at([0.95, 0.0, 0.6], [0.5, 0.0, 0.0]))
    bodies = [o.body_id for o in scene.objects]
    occluded = occlude_squares(frame.depth, frame.seg, bodies, 0.1, np.random.default_rng(0))
    for body in bodies:
        before = ((frame.seg == body) & (frame.depth > 0)).sum()
        if before < 100:
            continue
        after = ((frame.seg == body) & (occluded > 0)).sum()
        assert 0.1 <= 1 - after / before < 0.25


def test_camera_that_sees_nothing_raises(scene):
    scene.reset(1)
    with pytest.raises(NothingVisibleError, match="sees no object"):
        observe(scene, look_at([0.5, 0.0, 0.5], [0.5, 3.0, 0.6]))
    with pytest.raises(ValueError, match="explicit rng"):
        observe(scene, look_at([0.9, 0.0, 0.5], [0.5, 0.0, 0.0]), noise=DepthNoise())


def test_deproject_inverts_the_pinhole_model():
    K = CameraIntrinsics(width=64, height=48)
    depth = np.full((48, 64), 0.8, dtype=np.float32)
    depth[0, 0] = 0.0
    points = deproject(depth, K)
    assert len(points) == 64 * 48 - 1
    u = K.fx * points[:, 0] / points[:, 2] + K.cx
    v = K.fy * points[:, 1] / points[:, 2] + K.cy
    np.testing.assert_allclose(u[:63], np.arange(1, 64), atol=1e-9)
    np.testing.assert_allclose(v[-64:], 47.0, atol=1e-9)
