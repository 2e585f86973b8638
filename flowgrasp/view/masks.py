"""The instances perception found, drawn in the scene: each one's points in its mask colour
(layer "Instances") and, above them, its category label with a ball where the truth
contradicts it (layer "Categories")."""

from __future__ import annotations

import numpy as np
import viser

from flowgrasp.view import glyphs
from flowgrasp.view.panel import instance_label
from flowgrasp.view.snapshot import InstanceView

INSTANCE_POINT_SIZE = 0.006
"""Mask splat size, metres: larger than the RGB cloud's, so a mask covers the RGB points it
shares a place with."""
TOWARDS_CAMERA = 0.004
"""How far a mask's splats are drawn in front of their points, towards the camera that saw
them, metres."""
LABEL_LIFT = 0.03
"""Height of an instance's label above its highest point, metres."""
WRONG_MARK_RADIUS = 0.01
"""Radius of the ball that marks a wrong category, metres."""


def label_anchor(instance: InstanceView) -> np.ndarray | None:
    """(3,) the top of an instance's points, above their centre; None without points."""
    points = instance.points_world
    if len(points) == 0:
        return None
    return np.array([*points[:, :2].mean(axis=0), points[:, 2].max()])


def _towards(points_world: np.ndarray, camera_world: np.ndarray | None) -> np.ndarray:
    """(N, 3) points moved TOWARDS_CAMERA towards ``camera_world``.

    A mask's splats sit where the RGB cloud's do and on the object's mesh; at equal depth
    the browser draws whichever comes last. The points were seen from that camera, so a
    viewer of them looks from its side of the surface, where a few millimetres towards it
    are in front.
    """
    if camera_world is None or len(points_world) == 0:
        return points_world
    towards = camera_world - points_world
    distance = np.linalg.norm(towards, axis=1, keepdims=True)
    return points_world + TOWARDS_CAMERA * towards / np.maximum(distance, 1e-9)


class InstanceMasks:
    """The scene nodes of the instances (under the "instances" and "categories" frames)."""

    def __init__(self, scene: viser.SceneApi) -> None:
        self._scene = scene
        self._nodes: list[viser.SceneNodeHandle] = []

    def draw(self, instances: tuple[InstanceView, ...], *, camera_world: np.ndarray | None) -> None:
        """Replace the drawn instances with ``instances``, seen from ``camera_world`` (3,)
        (the observing camera's position; None if unknown)."""
        for node in self._nodes:
            node.remove()
        self._nodes = []
        for inst in instances:
            anchor = label_anchor(inst)
            if anchor is not None:
                self._draw_one(inst, anchor, _towards(inst.points_world, camera_world))

    def _draw_one(self, inst: InstanceView, anchor: np.ndarray, points: np.ndarray) -> None:
        self._nodes.append(
            self._scene.add_point_cloud(
                f"/instances/{inst.id}",
                points=points.astype(np.float32),
                colors=inst.color,
                point_size=INSTANCE_POINT_SIZE,
                point_shape="circle",
                point_shading="flat",
                precision="float32",
            )
        )
        above = anchor + [0.0, 0.0, LABEL_LIFT]
        self._nodes.append(
            self._scene.add_label(
                f"/categories/{inst.id}/label",
                text=instance_label(inst),
                position=above,
                anchor="bottom-center",
            )
        )
        if inst.wrong:
            self._nodes.append(
                self._scene.add_icosphere(
                    f"/categories/{inst.id}/wrong",
                    radius=WRONG_MARK_RADIUS,
                    color=glyphs.WRONG_CATEGORY_RGB,
                    position=0.5 * (anchor + above),
                )
            )
