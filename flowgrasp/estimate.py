"""`flowgrasp estimate --capture DIR`: objects, categories and poses of an RGB-D capture file.

No simulator: the capture is read by ``perception.frames.capture.read_capture`` (its formats and
checks are there), segmented unless it holds an instance mask, classified unless it names
the categories, and every known object's pose distribution is estimated with the shipped
model (``perception.frame.estimate_frame``). Writes ``{"objects": [...], "timing_ms"}``
as JSON (stdout, or ``--json``), optionally an overlay PNG (projected boxes and axes on the
colour image) and the web UI.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from flowgrasp.options import (
    DeviceOptions,
    FrameOptions,
    check_output_file,
    check_port,
    check_seed,
)


@dataclass(frozen=True)
class EstimateConfig(FrameOptions, DeviceOptions):
    """Options of `flowgrasp estimate`: the estimator's and the segmenter's
    (``flowgrasp.options.FrameOptions``; the checkpoint's category head beside it), where
    its networks run (``DeviceOptions``) and these."""

    capture: Path = field(kw_only=True)
    """Capture directory (color.png, depth.png|npy|exr, meta.json, optional mask.png and
    categories.json) or GenPose++-style files (PREFIX_color.png, ...)."""
    json: Path | None = None
    """Write the result here (default: print it)."""
    overlay: Path | None = None
    """Write the colour image with the projected boxes and axes here (PNG)."""
    samples: bool = False
    """Include every pose sample and its log-likelihood in the JSON."""
    use_mask: bool = False
    """Take the instances and categories from the capture's mask.png / categories.json
    (an explicit choice; by default the frame is segmented and classified, as a camera's
    frame must be, and the output says which)."""
    seed: int = 0
    """Seeds the subsampling and the sampling."""
    view: bool = False
    """Serve the web UI with the capture's points and the estimates until Ctrl-C."""
    port: int = 8080
    """Port of the web UI (the next free one if taken)."""
    host: str = "127.0.0.1"
    """Address the web UI binds to."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check_port(self.port)
        check_seed(self.seed)
        for name in ("json", "overlay"):
            path = getattr(self, name)
            if path is not None and Path(path).is_dir():
                raise ValueError(f"--{name} {path} is a directory; give a file name")
            check_output_file(path, flag=f"--{name}")


def estimate_capture(cfg: EstimateConfig):
    """(the capture, the ``FrameResult``) of ``cfg.capture``."""
    import torch

    from perception.category.head import UNKNOWN
    from perception.device import resolve_device
    from perception.estimator import PoseEstimator
    from perception.frame import estimate_frame
    from perception.frames.capture import read_capture
    from perception.frames.segmentation import SegmentationConfig

    device = resolve_device(cfg.device)
    capture = read_capture(cfg.capture)
    estimator = PoseEstimator.from_checkpoint(cfg.checkpoint, device=device)
    frame = capture if cfg.use_mask else replace(capture, mask=None, categories=None)
    for i, name in (frame.categories or {}).items():
        if name not in (*estimator.categories, UNKNOWN):
            where = capture.files.get("categories", "the capture's categories")
            raise ValueError(
                f"{where}: instance {i} is {name!r}, a category this model does not know "
                f"(it knows {', '.join(estimator.categories)}); leave it out to have the "
                "category head classify it"
            )
    result = estimate_frame(
        estimator,
        frame,
        num_candidates=cfg.num_candidates,
        generator=torch.Generator().manual_seed(cfg.seed),
        config=SegmentationConfig(grouping=cfg.segmenter),
    )
    return capture, result


def result_json(
    capture, result, *, samples: bool, use_mask: bool = False, segmenter: str = "creases"
) -> dict:
    """The output schema: objects (``FrameObject.to_dict``: id, category, its confidence and
    source, T_cam_obj, size, num_points, the points' centroid and extent, the reason when no
    pose[, samples_T_cam_obj, log_likelihoods]), timing_ms, where the instances and
    categories came from, and why nothing was found (if so)."""
    given = use_mask and capture.mask is not None
    sources = {o.category_source for o in result.objects}
    named = sum(o.category_source == "given" for o in result.objects)
    if sources == {"given"}:
        categories = "capture"
    elif "given" in sources:  # categories.json names some instances, the head the rest
        categories = f"capture for {named}, predicted for {len(result.objects) - named}"
    else:
        categories = "capture" if use_mask and capture.categories else "predicted"
    payload = {
        "capture": capture.source,
        "instances": "capture mask" if given else f"segmented ({segmenter})",
        "categories": categories,
        "depth_units": capture.depth_units,
        "objects": [
            o.to_dict(samples=samples, T_world_cam=capture.T_world_cam) for o in result.objects
        ],
        "timing_ms": {k: round(v, 2) for k, v in result.timing_ms.items()},
    }
    if result.reason:
        payload["reason"] = result.reason
    return payload


def run(cfg: EstimateConfig) -> int:
    from perception.frames.overlay import draw_overlay, save_png

    capture, result = estimate_capture(cfg)
    payload = result_json(
        capture, result, samples=cfg.samples, use_mask=cfg.use_mask, segmenter=cfg.segmenter
    )
    text = json.dumps(payload, indent=2)
    if cfg.json is None:
        print(text)
    else:
        cfg.json.parent.mkdir(parents=True, exist_ok=True)
        cfg.json.write_text(text + "\n")
        found = ", ".join(f"{o.category} {o.category_confidence:.2f}" for o in result.objects)
        print(f"{len(result.objects)} object(s): {found or result.reason}; wrote {cfg.json}")
    if cfg.overlay is not None:
        drawn = [o.to_dict() for o in result.objects if o.estimate is not None]
        image = draw_overlay(capture, drawn, labels=result.labels)
        cfg.overlay.parent.mkdir(parents=True, exist_ok=True)
        save_png(cfg.overlay, image)
        print(f"wrote {cfg.overlay}", file=sys.stderr if cfg.json is None else sys.stdout)
    if cfg.view:
        _serve(cfg, capture, result)
    return 0


def _serve(cfg: EstimateConfig, capture, result) -> None:
    """The web UI on the capture until Ctrl-C."""
    from flowgrasp.view.app import ViewerApp
    from flowgrasp.view.config import ViewConfig

    app = ViewerApp(None, cfg=ViewConfig(host=cfg.host, port=cfg.port))
    app.show(capture_snapshot(capture, result))
    app.serve_until_interrupted(f"web UI: {app.url} (Ctrl-C to stop)")


def capture_snapshot(capture, result):
    """The UI's snapshot of a capture: its coloured points (world frame if it has a camera
    pose, else the camera's), each instance in its mask colour with its category, and each
    known object's box and pose distribution."""
    from flowgrasp.view.glyphs import instance_color
    from flowgrasp.view.snapshot import (
        InstanceView,
        ObjectView,
        Panel,
        PointCloud,
        PoseCandidates,
        Snapshot,
    )

    T_world_cam = np.eye(4) if capture.T_world_cam is None else capture.T_world_cam
    valid = capture.depth > 0
    points = capture.points_cam(valid) @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]
    objects, poses, instances = [], [], []
    for o in result.objects:
        mask = (result.labels == o.id) & valid
        instances.append(
            InstanceView(
                id=o.id,
                category=o.category,
                confidence=float(o.category_confidence),
                points_world=capture.points_cam(mask) @ T_world_cam[:3, :3].T + T_world_cam[:3, 3],
                color=instance_color(o.id),
                object_name=f"{o.category}_{o.id}" if o.estimate is not None else None,
            )
        )
        if o.estimate is None:
            continue
        name = f"{o.category}_{o.id}"
        world = o.estimate.transformed(T_world_cam)
        box = _box_mesh(world.size)
        objects.append(
            ObjectView(
                name=name,
                category=o.category,
                mesh_vertices=box[0],
                mesh_faces=box[1],
                T_world_obj=world.T_world_obj,
                color=(200, 200, 200),
            )
        )
        poses.append(
            PoseCandidates(
                object_name=name,
                samples_T_world_obj=world.samples_T_world_obj,
                log_likelihoods=world.log_likelihoods,
                T_world_fused=world.T_world_obj,
                size=world.size,
            )
        )
    return Snapshot(
        objects=tuple(objects),
        point_cloud=PointCloud(points_world=points, colors=capture.color[valid]),
        poses=tuple(poses),
        instances=tuple(instances),
        panel=Panel(stage="estimate", timings_ms=result.timing_ms),
    )


def _box_mesh(size: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(8, 3) vertices and (12, 3) faces of a box of extents ``size`` centred at 0."""
    import trimesh

    box = trimesh.creation.box(extents=np.asarray(size, float))
    return np.asarray(box.vertices), np.asarray(box.faces)
