"""A rendered frame of a scene written as an RGB-D capture on disk, with its truth.

``flowgrasp export-capture`` (``flowgrasp.export_capture``) renders the pick pipeline's
first view of an episode and writes it here. ``DIR`` gets ``color.png``,
the depth, ``meta.json`` (intrinsics, ``T_world_cam``, ``depth_scale``), ``mask.png``
(ground-truth instance ids 1..K), ``categories.json`` and ``gt.json``: the true poses in the
schema of an estimate,
``{"objects": [{"id", "category", "symmetry", "T_cam_obj", "size", "num_points",
"body_id"}]}`` (``symmetry``: the object's own group, ``Symmetry.to_dict``; score with it).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from envs.camera import RGBD
from geometry.rigid import invert
from perception.frames.capture import Capture, Intrinsics, write_capture

if TYPE_CHECKING:
    from envs.scene import TabletopScene

MASK_KIND = "ground_truth"
"""``mask_kind`` in meta.json and gt.json: the mask is the simulator's, not a segmentation."""


def capture_of(rgbd: RGBD, scene: TabletopScene) -> tuple[Capture, dict]:
    """The ``Capture`` of frame ``rgbd`` of ``scene`` and its ground truth (gt.json's dict).

    Every scene object with at least one pixel in the frame gets an instance id, 1..K in
    scene order; ``num_points`` counts its pixels with a depth reading.
    """
    k = rgbd.intrinsics
    intrinsics = Intrinsics(fx=k.fx, fy=k.fy, cx=k.cx, cy=k.cy, width=k.width, height=k.height)
    mask = np.zeros(rgbd.seg.shape, dtype=np.int32)
    T_cam_world = invert(rgbd.T_world_cam)
    categories, objects = {}, []
    for obj in scene.objects:
        pixels = rgbd.seg == obj.body_id
        if not pixels.any():
            continue
        instance_id = len(objects) + 1
        mask[pixels] = instance_id
        categories[instance_id] = obj.category
        objects.append(
            {
                "id": instance_id,
                "category": obj.category,
                "symmetry": obj.symmetry.to_dict(),
                "T_cam_obj": (T_cam_world @ scene.T_world_obj(obj.body_id)).tolist(),
                "size": [float(s) for s in obj.size],
                "num_points": int((pixels & (rgbd.depth > 0)).sum()),
                "body_id": obj.body_id,
            }
        )
    capture = Capture(
        color=rgbd.rgb,
        depth=rgbd.depth,
        intrinsics=intrinsics,
        T_world_cam=rgbd.T_world_cam,
        mask=mask,
        categories=categories or None,
        source="simulator",
    )
    return capture, {"mask_kind": MASK_KIND, "objects": objects}


def export_frame(
    rgbd: RGBD,
    *,
    scene: TabletopScene,
    out_dir: str | Path,
    depth_format: str = "png",
    overwrite: bool = False,
    provenance: dict | None = None,
) -> Path:
    """Write frame ``rgbd`` of ``scene`` and its ground truth as a capture in ``out_dir``
    (see ``capture_of``); ``provenance`` (JSON-ready) goes into meta.json. Returns the
    folder; FileExistsError if it is not empty, unless ``overwrite``."""
    out_dir = Path(out_dir)
    if out_dir.is_dir() and any(out_dir.iterdir()) and not overwrite:
        raise FileExistsError(f"{out_dir} is not empty; pass --overwrite to replace its capture")
    capture, gt = capture_of(rgbd, scene)
    extra = {"mask_kind": MASK_KIND} | ({"provenance": provenance} if provenance else {})
    return write_capture(
        out_dir, capture, depth_format=depth_format, gt=gt, extra_meta=extra, overwrite=True
    )
