"""The simulator's capture export: what is read back is the rendered frame, its ground truth
is the scene's, and ``run`` writes the frame the pick pipeline itself sees first."""

from __future__ import annotations

import json

import numpy as np
import pytest

from envs.camera import CameraIntrinsics, ViewpointSampler, render
from envs.categories import instance_seed, make_instance
from envs.scene import SceneConfig, TabletopScene
from envs.scene_capture import capture_of, export_frame
from geometry.rigid import invert
from perception.frames.capture import read_capture

SEED = 21


@pytest.fixture(scope="module")
def frame(cache_dir):
    """A settled 4-object scene of development test instances and one rendered view."""
    instances = [
        make_instance(c, instance_seed("test", i))
        for i, c in enumerate(("mug", "box", "can", "bowl"))
    ]
    with TabletopScene(
        config=SceneConfig(split="test"), with_robot=False, cache_dir=cache_dir
    ) as scene:
        scene.reset(SEED, instances=instances)
        T_world_cam = ViewpointSampler().sample(np.random.default_rng(SEED))
        yield scene, render(scene.client, CameraIntrinsics(), T_world_cam)


@pytest.mark.parametrize("depth_format", ["png", "npy"])
def test_export_reads_back_as_the_rendered_frame(frame, tmp_path, depth_format):
    scene, rgbd = frame
    export_frame(rgbd, scene=scene, out_dir=tmp_path, depth_format=depth_format)
    capture = read_capture(tmp_path)
    np.testing.assert_array_equal(capture.color, rgbd.rgb)
    error = np.abs(capture.depth.astype(float) - rgbd.depth)
    assert error.max() <= (5e-4 + 1e-6 if depth_format == "png" else 0.0)
    np.testing.assert_array_equal(capture.depth > 0, rgbd.depth > 0)
    np.testing.assert_allclose(capture.intrinsics.K, rgbd.intrinsics.K, rtol=1e-12)
    np.testing.assert_allclose(capture.T_world_cam, rgbd.T_world_cam, atol=1e-12)
    # The capture's points are the renderer's points (same deprojection).
    np.testing.assert_allclose(capture.points_cam(), rgbd.points_cam(), atol=1e-3)


def test_gt_matches_the_mask_and_the_scene(frame, tmp_path):
    scene, rgbd = frame
    export_frame(rgbd, scene=scene, out_dir=tmp_path)
    capture = read_capture(tmp_path)
    gt = json.loads((tmp_path / "gt.json").read_text())
    meta = json.loads((tmp_path / "meta.json").read_text())
    assert gt["mask_kind"] == meta["mask_kind"] == "ground_truth"
    objects = gt["objects"]
    ids = [o["id"] for o in objects]
    assert len(objects) >= 3  # the view sees most of the scene
    assert ids == list(range(1, len(ids) + 1))
    assert set(np.unique(capture.mask)) == {0, *ids}
    assert capture.categories == {o["id"]: o["category"] for o in objects}
    T_cam_world = invert(rgbd.T_world_cam)
    for o in objects:
        body = scene.object(o["body_id"])
        assert o["category"] == body.category
        np.testing.assert_allclose(o["size"], body.size)
        np.testing.assert_array_equal(capture.mask == o["id"], rgbd.seg == o["body_id"])
        T_cam_obj = np.asarray(o["T_cam_obj"])
        np.testing.assert_allclose(T_cam_obj, T_cam_world @ scene.T_world_obj(o["body_id"]))
        pixels = (capture.mask == o["id"]) & (capture.depth > 0)
        assert o["num_points"] == int(pixels.sum())
        # The object's depth points, taken into its frame by the inverse of T_cam_obj, lie
        # in its box (quantised depth: a few mm of slack): the pose and the id agree.
        points = capture.points_cam(capture.mask == o["id"])
        local = (points - T_cam_obj[:3, 3]) @ T_cam_obj[:3, :3]
        inside = (np.abs(local) <= np.asarray(o["size"]) / 2 + 0.004).all(axis=1)
        assert inside.mean() > 0.97, (o["category"], inside.mean())
        # ... and projecting its box centre lands near its pixels.
        uv = capture.intrinsics.K @ T_cam_obj[:3, 3]
        v, u = np.nonzero(capture.mask == o["id"])
        centre = np.array([u.mean(), v.mean()])
        assert np.linalg.norm(uv[:2] / uv[2] - centre) < 0.6 * np.ptp(u) + 0.6 * np.ptp(v)


def test_capture_of_leaves_out_unseen_objects(frame):
    scene, rgbd = frame
    blind = type(rgbd)(
        rgb=rgbd.rgb,
        depth=rgbd.depth,
        seg=np.full_like(rgbd.seg, -1),
        T_world_cam=rgbd.T_world_cam,
        intrinsics=rgbd.intrinsics,
    )
    capture, gt = capture_of(blind, scene)
    assert gt["objects"] == [] and not capture.mask.any() and capture.categories is None
