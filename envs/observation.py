"""What the camera sees of each object: masked points, colours, crop and ground truth.

``observe`` renders a scene from one viewpoint (optionally with depth noise and the pose
benchmark's square occluders) and cuts out every object with enough valid depth pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np

from envs.camera import RGBD, CameraIntrinsics, deproject, project, render
from geometry.rigid import apply, invert
from perception.symmetry import Symmetry

if TYPE_CHECKING:
    from envs.categories import ObjectInstance
    from envs.scene import TabletopScene
    from envs.sensor import DepthModel


_SUPERSAMPLE = 4


class NothingVisibleError(ValueError):
    """The camera sees no object (with enough valid pixels)."""


@dataclass
class ObjectObservation:
    """One visible object in one frame. N = its valid depth pixels."""

    body_id: int
    category: str
    instance_seed: int
    symmetry: Symmetry
    size: np.ndarray
    """(3,) bbox extents, metres."""
    T_cam_obj: np.ndarray
    """(4, 4) ground truth: canonical object frame -> camera frame."""
    mask: np.ndarray
    """(H, W) bool, the object's pixels with valid depth."""
    points_cam: np.ndarray
    """(N, 3) float64 camera-frame points, metres, row-major pixel order."""
    colors: np.ndarray
    """(N, 3) uint8 RGB of those points."""
    rgb_crop: np.ndarray
    """(h, w, 3) uint8 image crop around the object (10% margin)."""
    crop_box: tuple[int, int, int, int]
    """(u0, v0, u1, v1) of the crop, pixels, end exclusive."""
    num_visible: int
    """N."""
    visible_fraction: float
    """N / pixels the object would cover alone in the image (no occluders, no noise)."""


@dataclass
class Observation:
    """A rendered frame and the objects visible in it."""

    rgbd: RGBD
    objects: list[ObjectObservation]

    @property
    def T_world_cam(self) -> np.ndarray:
        return self.rgbd.T_world_cam


def observe(
    scene: TabletopScene,
    T_world_cam: np.ndarray,
    *,
    intrinsics: CameraIntrinsics | None = None,
    noise: DepthModel | None = None,
    occlusion: float = 0.0,
    min_pixels: int = 50,
    rng: np.random.Generator | None = None,
    light_direction: tuple[float, float, float] | None = None,
) -> Observation:
    """Render ``scene`` from ``T_world_cam`` and extract every sufficiently visible object.

    Args:
        scene: the scene (its objects give the ground truth).
        T_world_cam: (4, 4) camera pose, OpenCV convention.
        intrinsics: the camera; ``CameraIntrinsics()`` if None.
        noise: depth model (``envs.sensor.make_depth_model``), or None for exact depth.
        occlusion: if > 0, random squares remove the depth of about this fraction of each
            object's pixels (the pose benchmark uses 0.1).
        min_pixels: objects with fewer valid depth pixels are left out.
        rng: source of the noise and the occluders (required if either is used).
        light_direction: see ``envs.camera.render``.
    Raises:
        NothingVisibleError: no object has ``min_pixels`` valid pixels.
    """
    intrinsics = intrinsics or CameraIntrinsics()
    if (noise is not None or occlusion > 0) and rng is None:
        raise ValueError("depth noise and occluders need an explicit rng")
    frame = render(scene.client, intrinsics, T_world_cam, light_direction=light_direction)
    if noise is not None:
        frame.depth = noise.apply(frame.depth, rng, intrinsics=intrinsics)
    body_ids = [obj.body_id for obj in scene.objects]
    if occlusion > 0:
        frame.depth = occlude_squares(frame.depth, frame.seg, body_ids, occlusion, rng)
    T_cam_world = invert(frame.T_world_cam)
    views = []
    for obj in scene.objects:
        mask = (frame.seg == obj.body_id) & (frame.depth > 0)
        count = int(mask.sum())
        if count < min_pixels:
            continue
        T_cam_obj = T_cam_world @ scene.T_world_obj(obj.body_id)
        alone = silhouette_area(obj.instance, T_cam_obj, intrinsics)
        v, u = np.nonzero(mask)
        crop_box = _crop_box(u, v, intrinsics)
        u0, v0, u1, v1 = crop_box
        views.append(
            ObjectObservation(
                body_id=obj.body_id,
                category=obj.category,
                instance_seed=obj.instance.seed,
                symmetry=obj.symmetry,
                size=obj.size.copy(),
                T_cam_obj=T_cam_obj,
                mask=mask,
                points_cam=deproject(frame.depth, intrinsics, mask),
                colors=frame.rgb[v, u],
                rgb_crop=frame.rgb[v0:v1, u0:u1].copy(),
                crop_box=crop_box,
                num_visible=count,
                visible_fraction=min(1.0, count / max(alone, 1)),
            )
        )
    if not views:
        centre = np.round(frame.T_world_cam[:3, 3], 3).tolist()
        raise NothingVisibleError(
            f"the camera at {centre} m sees no object with >= {min_pixels} valid depth pixels "
            f"(scene objects: {len(body_ids)}); point it at the workspace"
        )
    return Observation(rgbd=frame, objects=views)


def silhouette_area(
    instance: ObjectInstance, T_cam_obj: np.ndarray, intrinsics: CameraIntrinsics
) -> int:
    """Pixels the object would cover in the image if nothing occluded it.

    Rasterises the projected triangles of the visual mesh (the silhouette does not depend on
    which surface is in front) on a 4x supersampled grid, so that the edge pixels a
    rasteriser fills partially count by their covered area; clipped to the image. Triangles
    reaching behind the near plane are skipped.
    """
    points = apply(T_cam_obj, np.asarray(instance.visual.vertices))
    faces = np.asarray(instance.visual.faces)
    faces = faces[(points[faces, 2] > intrinsics.near).all(axis=1)]
    if len(faces) == 0:
        return 0
    uv = project(points, intrinsics)[faces]
    lo = np.clip(np.floor(uv.reshape(-1, 2).min(axis=0)), 0, [intrinsics.width, intrinsics.height])
    hi = np.clip(
        np.ceil(uv.reshape(-1, 2).max(axis=0)) + 1, 0, [intrinsics.width, intrinsics.height]
    )
    if np.any(hi <= lo):
        return 0
    s = _SUPERSAMPLE
    canvas = np.zeros((int(hi[1] - lo[1]) * s, int(hi[0] - lo[0]) * s), dtype=np.uint8)
    # Sub-pixel centres: original pixel u spans sub-pixels s*u .. s*u + s - 1.
    sub = (s * (uv - lo + 0.5) - 0.5) * 16
    for triangle in np.round(sub).astype(np.int32):
        cv2.fillConvexPoly(canvas, triangle, 1, lineType=cv2.LINE_8, shift=4)
    return int(round(canvas.sum() / s**2))


def occlude_squares(
    depth: np.ndarray,
    seg: np.ndarray,
    body_ids: list[int],
    fraction: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """Copy of ``depth`` with random squares of no depth hiding >= ``fraction`` of each
    object's valid pixels (the squares hide whatever they cover, neighbours included).

    Each square is centred on a random still-visible pixel of the object and sized to the
    pixels still to hide, until the object has lost its share.
    """
    out = depth.copy()
    h, w = depth.shape
    for body in body_ids:
        total = int(((seg == body) & (depth > 0)).sum())
        target = math.ceil(fraction * total)
        for _ in range(20):
            visible = (seg == body) & (out > 0)
            remaining = target - (total - int(visible.sum()))
            if remaining <= 0:
                break
            v, u = np.argwhere(visible)[rng.integers(int(visible.sum()))]
            half = max(1, math.ceil(0.5 * math.sqrt(remaining)))
            out[max(0, v - half) : min(h, v + half), max(0, u - half) : min(w, u + half)] = 0.0
    return out


def _crop_box(
    u: np.ndarray, v: np.ndarray, intrinsics: CameraIntrinsics
) -> tuple[int, int, int, int]:
    margin_u = max(2, int(0.1 * (u.max() - u.min() + 1)))
    margin_v = max(2, int(0.1 * (v.max() - v.min() + 1)))
    return (
        max(0, int(u.min()) - margin_u),
        max(0, int(v.min()) - margin_v),
        min(intrinsics.width, int(u.max()) + 1 + margin_u),
        min(intrinsics.height, int(v.max()) + 1 + margin_v),
    )
