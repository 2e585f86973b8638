"""The overlay: boxes, axes and tints land where the camera model puts them; objects behind
the camera or across its plane are clipped, not projected; PNGs keep RGB order."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from perception.frames.capture import Capture, Intrinsics
from perception.frames.capture_io import read_color
from perception.frames.overlay import AXIS_COLOURS, colour_of, draw_overlay, save_png

H, W = 240, 320


def _blank() -> Capture:
    return Capture(
        color=np.zeros((H, W, 3), np.uint8),
        depth=np.full((H, W), 0.8, np.float32),
        intrinsics=Intrinsics(fx=280.0, fy=280.0, cx=160.0, cy=119.0, width=W, height=H),
    )


def _pose(yaw: float, t) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = t
    return T


def _project(capture: Capture, points: np.ndarray) -> np.ndarray:
    uv = points @ capture.intrinsics.K.T
    return uv[:, :2] / uv[:, 2:]


def _corners(T: np.ndarray, size: np.ndarray) -> np.ndarray:
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    return (0.5 * signs * size) @ T[:3, :3].T + T[:3, 3]


def _near_changed(image: np.ndarray, uv: np.ndarray, radius: int = 2) -> bool:
    u, v = np.round(uv).astype(int)
    patch = image[max(0, v - radius) : v + radius + 1, max(0, u - radius) : u + radius + 1]
    return bool(patch.any())


def test_box_edges_pass_through_the_projected_corners():
    capture = _blank()
    size = np.array([0.12, 0.08, 0.06])
    T = _pose(0.5, [0.03, -0.02, 0.7])
    obj = {"id": 2, "category": "box", "category_confidence": 0.9, "T_cam_obj": T, "size": size}
    image = draw_overlay(capture, [obj])
    corners = _project(capture, _corners(T, size))
    assert all(_near_changed(image, uv) for uv in corners)
    # An edge midpoint carries the object's colour; far from the box nothing is drawn.
    a, b = _corners(T, size)[[0, 4]]  # differ in x only: an edge
    u, v = np.round(_project(capture, ((a + b) / 2)[None])[0]).astype(int)
    patch = image[v - 1 : v + 2, u - 1 : u + 2].reshape(-1, 3).astype(int)
    assert np.abs(patch - colour_of(2)).sum(axis=1).min() < 60
    lo, hi = corners.min(axis=0) - 40, corners.max(axis=0) + 40
    outside = np.ones((H, W), bool)
    outside[max(0, int(lo[1])) : int(hi[1]), max(0, int(lo[0])) : int(hi[0])] = False
    assert not image[outside].any()
    assert not capture.color.any()  # the capture itself is left alone


def test_axes_are_red_green_blue_along_the_object_frame():
    capture = _blank()
    size = np.array([0.1, 0.1, 0.1])
    T = _pose(0.3, [0.0, 0.0, 0.6])
    image = draw_overlay(capture, [{"T_cam_obj": T, "size": size}])
    for axis in range(3):
        if axis == 2:
            continue  # z points at the camera's optical axis: it projects to near a point
        # Three quarters along the axis: inside the box's outline, away from its edges.
        point = T[:3, 3] + 0.75 * 0.05 * T[:3, axis]
        u, v = np.round(_project(capture, point[None])[0]).astype(int)
        assert tuple(image[v, u]) == AXIS_COLOURS[axis]


def test_mask_tint_uses_the_instance_colour():
    capture = _blank()
    capture.color[:] = 100
    labels = np.zeros((H, W), np.int32)
    labels[10:30, 10:30] = 3
    image = draw_overlay(capture, [], labels=labels, tint=0.5)
    expected = np.round(0.5 * 100 + 0.5 * np.array(colour_of(3))).astype(np.uint8)
    np.testing.assert_array_equal(image[20, 20], expected)
    np.testing.assert_array_equal(image[100, 100], [100, 100, 100])


@pytest.mark.parametrize("z", [-0.5, -0.02, 0.0, 0.005])
def test_objects_behind_or_across_the_camera_are_clipped(z):
    capture = _blank()
    size = np.array([0.2, 0.2, 0.2])
    image = draw_overlay(capture, [{"T_cam_obj": _pose(0.2, [0.0, 0.0, z]), "size": size}])
    assert image.shape == (H, W, 3) and image.dtype == np.uint8
    if z + 0.1 < 0.01:
        assert not image.any()  # entirely behind the clipping plane: nothing drawn
    else:
        assert image.any()  # the part in front is drawn


def test_estimate_like_objects_and_bad_poses():
    @dataclass
    class Estimate:
        T_cam_obj: np.ndarray
        size: np.ndarray
        category: str = "mug"

    capture = _blank()
    image = draw_overlay(capture, [Estimate(_pose(0.0, [0, 0, 0.5]), np.full(3, 0.08))])
    assert image.any()
    with pytest.raises(ValueError, match="object 0: T_cam_obj must be a finite"):
        draw_overlay(capture, [{"T_cam_obj": np.full((4, 4), np.nan), "size": [0.1] * 3}])
    with pytest.raises(ValueError, match="labels must be"):
        draw_overlay(capture, [], labels=np.zeros((10, 10), int))


def test_save_png_writes_rgb(tmp_path):
    image = np.zeros((8, 8, 3), np.uint8)
    image[..., 0] = 255  # pure red
    image[0, 0] = (1, 2, 3)
    path = save_png(tmp_path / "out" / "a.png", image)
    np.testing.assert_array_equal(read_color(path), image)
    with pytest.raises(ValueError, match="uint8 RGB"):
        save_png(tmp_path / "b.png", image.astype(np.float32))
