"""The realistic camera: patterns fixed to the surface, light, exposure; ideal unchanged."""

from __future__ import annotations

import numpy as np
import pytest

from envs.appearance import CameraModel, make_camera_model, paint, pattern_for
from envs.camera import CameraIntrinsics, look_at, render
from envs.categories import box_instance, instance_seed, make_instance
from envs.scene import TABLE_TOP_Z, SceneConfig, TabletopScene
from geometry.rigid import apply, invert, make_T, rot_z

INTRINSICS = CameraIntrinsics()


@pytest.fixture(scope="module")
def scene(cache_dir):
    with TabletopScene(
        None, config=SceneConfig(split="test", max_objects=3), cache_dir=cache_dir
    ) as s:
        yield s


LABELS_ONLY = (0.0, 1.0, 0.0, 0.0)


def _patterned_pixel_colour(scene, T_world_cam, point_world, model):
    """The painted colour at the pixel showing ``point_world`` (and that pixel's object)."""
    frame = render(scene.client, INTRINSICS, T_world_cam)
    rgb = paint(frame, scene, model, np.random.default_rng(0))
    q = apply(invert(T_world_cam), point_world[None])[0]
    u = int(round(INTRINSICS.fx * q[0] / q[2] + INTRINSICS.cx))
    v = int(round(INTRINSICS.fy * q[1] / q[2] + INTRINSICS.cy))
    return rgb[v, u].astype(float), frame.rgb[v, u].astype(float)


def test_a_pattern_stays_on_the_surface_from_two_viewpoints_and_as_the_object_turns(scene):
    box = box_instance((0.12, 0.1, 0.08), rgba=(0.2, 0.5, 0.7, 1.0))
    pattern = pattern_for(box, LABELS_ONLY)
    assert pattern.kind == "label"
    flat = CameraModel(pattern_weights=LABELS_ONLY, exposure_sigma=0.0, white_balance=0.0)
    z_label = pattern.band[0] + 0.5 * (pattern.band[1] - pattern.band[0])
    for yaw in (0.0, 0.7):
        scene.reset(None)
        scene.add_object(box, make_T(rot_z(yaw), [0.5, 0.0, TABLE_TOP_Z + 0.04 + 5e-4]))
        T_world_obj = scene.T_world_obj(scene.objects[0].body_id)
        # A point on the +x face, in the label's band (off its print lines), and one below.
        on_label = apply(T_world_obj, np.array([[0.06, 0.01, (z_label - 0.5) * 0.08]]))[0]
        z_below = (pattern.band[0] - 0.5) * 0.08 - 0.01
        below = apply(T_world_obj, np.array([[0.06, 0.01, z_below]]))[0]
        normal = T_world_obj[:3, 0]
        colours = []
        for side in (-0.5, 0.5):
            eye = on_label + 0.6 * normal + np.array([0, 0, 0.25]) + side * 0.3 * T_world_obj[:3, 1]
            T_world_cam = look_at(eye, on_label)
            label, flat_label = _patterned_pixel_colour(scene, T_world_cam, on_label, flat)
            body, flat_body = _patterned_pixel_colour(scene, T_world_cam, below, flat)
            # The flat render shows one colour; the painted one the label's over the body's.
            assert np.abs(flat_label / flat_label.sum() - flat_body / flat_body.sum()).sum() < 0.02
            colours.append(label / max(label.sum(), 1.0))
            expected = pattern.colours[1] / pattern.colours[1].sum()
            assert np.abs(colours[-1] - expected).sum() < 0.05, (yaw, side)
        assert np.abs(colours[0] - colours[1]).sum() < 0.05


def test_exposure_and_white_balance_scale_the_channels_and_ideal_changes_nothing(scene):
    scene.reset(None)
    plain = make_instance("can", instance_seed("test", 2))
    scene.add_object(plain, make_T(np.eye(3), [0.5, 0.0, TABLE_TOP_Z + plain.size[2] / 2]))
    frame = render(scene.client, INTRINSICS, look_at([0.9, 0.2, 0.5], [0.5, 0.0, 0.05]))
    model = CameraModel(patterns=False)
    gains = model.gains(np.random.default_rng(3))
    painted = paint(frame, scene, model, np.random.default_rng(3)).astype(float)
    lit = (frame.rgb > 20).all(axis=2) & (frame.rgb < 200).all(axis=2)
    ratio = painted[lit].sum(axis=0) / frame.rgb[lit].astype(float).sum(axis=0)
    assert ratio == pytest.approx(gains, rel=0.01)
    assert not np.allclose(gains, 1.0)
    assert make_camera_model("ideal") is None
    with pytest.raises(ValueError, match="unknown camera 'fancy'"):
        make_camera_model("fancy")


def test_the_light_changes_the_render(scene):
    scene.reset(None)
    can = make_instance("can", instance_seed("test", 2))
    scene.add_object(can, make_T(np.eye(3), [0.5, 0.0, TABLE_TOP_Z + can.size[2] / 2]))
    T_world_cam = look_at([0.9, 0.2, 0.5], [0.5, 0.0, 0.05])
    model = CameraModel()
    a, b = (
        render(scene.client, INTRINSICS, T_world_cam, lighting=model.lighting(rng))
        for rng in (np.random.default_rng(1), np.random.default_rng(2))
    )
    assert np.abs(a.rgb.astype(int) - b.rgb.astype(int)).mean() > 2.0
    assert np.array_equal(a.depth, b.depth)
