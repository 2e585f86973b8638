"""A rendered frame of a scene written as an RGB-D capture on disk, with its truth.

``flowgrasp export-capture`` (``flowgrasp.export_capture``) renders the pick pipeline's
first view of an episode and writes it here. ``DIR`` gets ``color.png``,
the depth, ``meta.json`` (intrinsics, ``T_world_cam``, ``depth_scale``), ``mask.png``
(ground-truth instance ids 1..K), ``categories.json`` and ``gt.json``: the true poses in the
schema of an estimate,
``{"objects": [{"id", "category", "symmetry", "T_cam_obj", "size", "num_points",
"body_id"}]}`` (``symmetry``: the object's own group, ``Symmetry.to_dict``; score with it).

``flowgrasp export-capture --sequence N`` plays a scripted sequence (``envs.sequences``) and
writes its frames with ``export_sequence``: a capture sequence
(``perception.frames.capture_sequence``: ``000000_color.png``, ..., one ``meta.json`` with
every frame's camera pose) whose masks give each object one id in every frame, and
``gt.json`` ``{"mask_kind", "frames": [{"frame", "objects": [...]}]}``, each frame's objects
in the single frame's schema (an object out of sight in a frame is absent from it).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from envs.camera import RGBD
from geometry.rigid import invert
from perception.frames.capture import Capture, Intrinsics, write_capture
from perception.frames.capture_sequence import write_capture_sequence

if TYPE_CHECKING:
    from envs.scene import TabletopScene

MASK_KIND = "ground_truth"
"""``mask_kind`` in meta.json and gt.json: the mask is the simulator's, not a segmentation."""


def capture_of(
    rgbd: RGBD, scene: TabletopScene, *, ids: dict[int, int] | None = None
) -> tuple[Capture, dict]:
    """The ``Capture`` of frame ``rgbd`` of ``scene`` and its ground truth (gt.json's dict).

    Every scene object with at least one pixel in the frame gets an instance id, 1..K in
    scene order, or ``ids[body_id]`` when ``ids`` is given (a sequence's ids, the same in
    every frame); ``num_points`` counts its pixels with a depth reading.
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
        instance_id = len(objects) + 1 if ids is None else ids[obj.body_id]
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


def export_sequence(
    frames: list[tuple[Capture, dict]],
    *,
    out_dir: str | Path,
    depth_format: str = "png",
    overwrite: bool = False,
    provenance: dict | None = None,
) -> Path:
    """Write a sequence's frames, each ``capture_of``'s (capture, truth) made with the
    sequence's ``ids``, as a capture sequence in ``out_dir`` numbered from 0 (see the module
    docstring); returns the folder. FileExistsError if it is not empty, unless
    ``overwrite``."""
    out_dir = Path(out_dir)
    if out_dir.is_dir() and any(out_dir.iterdir()) and not overwrite:
        raise FileExistsError(f"{out_dir} is not empty; pass --overwrite to replace its sequence")
    gt = {
        "mask_kind": MASK_KIND,
        "frames": [
            {"frame": f, "objects": truth["objects"]} for f, (_, truth) in enumerate(frames)
        ],
    }
    extra = {"mask_kind": MASK_KIND} | ({"provenance": provenance} if provenance else {})
    return write_capture_sequence(
        out_dir,
        [capture for capture, _ in frames],
        depth_format=depth_format,
        gt=gt,
        extra_meta=extra,
        overwrite=True,
    )
