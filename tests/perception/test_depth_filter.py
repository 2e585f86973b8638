"""Flying pixels: points between a foreground edge and the background, found and dropped."""

from __future__ import annotations

import numpy as np
import pytest

from envs.camera import CameraIntrinsics
from envs.sensor import DepthSensor
from perception.frames.depth_filter import flying_pixels


def _box_on_wall(near: float = 0.6, far: float = 1.0) -> np.ndarray:
    depth = np.full((240, 320), far, dtype=np.float32)  # the pipeline camera's image size
    depth[80:160, 120:200] = near
    return depth


def test_a_pixel_between_the_two_sides_is_flying_and_surfaces_are_not():
    depth = _box_on_wall()
    depth[100, 119] = 0.8  # between the box (0.6, right) and the wall (1.0, left)
    depth[120, 200] = 0.7  # on the right edge
    depth[160, 150] = 0.9  # below the box
    flying = flying_pixels(depth)
    assert flying[100, 119] and flying[120, 200] and flying[160, 150]
    assert flying.sum() == 3
    # A tilted plane (1 cm over 8 px) and a hole's border are surfaces, not flying.
    ramp = np.tile(np.linspace(0.8, 1.2, 320, dtype=np.float32), (240, 1))
    ramp[:, 80] = 0.0
    assert not flying_pixels(ramp).any()


def test_most_of_the_sensor_models_flying_pixels_are_found():
    depth = _box_on_wall()
    noisy = DepthSensor.d435().apply(depth, np.random.default_rng(0), intrinsics=CameraIntrinsics())
    valid = noisy > 0
    between = valid & (noisy > 0.65) & (noisy < 0.95)  # neither the box nor the wall
    flying = flying_pixels(noisy)
    assert between.sum() > 10
    assert flying[between].mean() > 0.7
    # Few surface pixels go: the box's face and the wall keep more than 99% of their returns.
    surface = valid & ~between
    assert flying[surface].mean() < 0.01


def test_bad_input():
    with pytest.raises(ValueError, match="shape"):
        flying_pixels(np.zeros(5))
    with pytest.raises(ValueError, match="jump"):
        flying_pixels(np.zeros((4, 4)), jump=0.0)
    with pytest.raises(ValueError, match="relative"):
        flying_pixels(np.zeros((4, 4)), relative=-1.0)
