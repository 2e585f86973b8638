"""`flowgrasp export-capture`: a seeded simulated frame written as an RGB-D capture on disk.

``flowgrasp export-capture --seed S --out DIR [--kind clutter --num-objects 4]``

The scene, the view and the depth noise are the pick pipeline's for episode ``seed``, first
view: a clutter of N objects is exactly what ``flowgrasp pick --seed S --objects N`` sees
first (``--kind single``: ``--objects 1``). The files are written by
``envs.scene_capture.export_frame`` (capture, ground-truth mask, ``gt.json``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from envs.appearance import CameraName
from envs.categories import get_category
from envs.scene import OffTableError
from envs.scene_capture import export_frame
from envs.sensor import DEFAULT_SENSOR, SensorName, make_depth_model, sensor_fingerprint
from flowgrasp.options import check_seed
from flowgrasp.pipeline import Pipeline, PipelineConfig
from perception.frames.capture import DEPTH_FORMATS


@dataclass(frozen=True)
class ExportCaptureConfig:
    """Options of ``flowgrasp export-capture``."""

    out: Path = Path("runs/capture")
    """Folder to write the capture into; refused if it is not empty (see ``overwrite``)."""
    seed: int = 0
    """Episode seed: the scene, the view and the noise of the pipeline's episode ``seed``
    (seeds from 1,000,000 on are held out for the published figures)."""
    kind: Literal["single", "clutter"] = "clutter"
    """'single' (one object) or 'clutter' (``num_objects`` of mixed categories)."""
    num_objects: int = 4
    """Objects in a clutter scene, 1 to 6."""
    category: str | None = None
    """Draw every object from this category (None: any)."""
    depth_noise: bool = True
    """Apply the depth sensor model, as the pipeline does."""
    camera: CameraName = "realistic"
    """'realistic' (surface patterns, light and shadows, exposure, white balance and colour
    noise, as a camera's frame: ``envs.appearance``) or 'ideal' (flat colours)."""
    sensor: SensorName = DEFAULT_SENSOR
    """Depth model: 'd435', 'd415' or 'simple' (the older one); see docs/sensor.md."""
    depth_format: Literal["png", "npy", "exr"] = "png"
    """'png' (uint16 millimetres), 'npy' or 'exr' (float32 metres, needs OpenEXR)."""
    overwrite: bool = False
    """Replace the capture files of a non-empty ``out``."""

    def __post_init__(self) -> None:
        check_seed(self.seed)
        if self.kind not in ("single", "clutter"):
            raise ValueError(f"unknown kind {self.kind!r}; expected 'single' or 'clutter'")
        if self.category is not None:
            get_category(self.category)
        if not 1 <= self.num_objects <= 6:
            raise ValueError(f"num_objects must be 1 to 6, got {self.num_objects}")
        make_depth_model(self.sensor)
        if self.depth_format not in DEPTH_FORMATS:
            raise ValueError(
                f"unknown depth_format {self.depth_format!r}; expected one of {DEPTH_FORMATS}"
            )


def run(cfg: ExportCaptureConfig) -> int:
    """Build episode ``cfg.seed``'s scene as the pipeline does, export its first view;
    returns 0."""
    out = Path(cfg.out)
    if out.is_dir() and any(out.iterdir()) and not cfg.overwrite:
        raise FileExistsError(f"{out} is not empty; pass --overwrite to replace its capture")
    # The pipeline's own episode recipe (instances, layout, view, noise draws): one recipe,
    # not a copy that could drift from what `pick` sees.
    pipeline = Pipeline(
        PipelineConfig(depth_noise=cfg.depth_noise, sensor=cfg.sensor, camera=cfg.camera)
    )
    try:
        scene = pipeline.new_scene(
            cfg.seed, kind=cfg.kind, num_objects=cfg.num_objects, category=cfg.category
        )
    except OffTableError:
        scene = pipeline.scene  # as an episode does: go on with the objects still on it
    try:
        for body in scene.off_table():
            scene.remove_object(body)
        # The first attempt's frame: run_episode draws its rng as [seed, 13, attempt].
        rng = np.random.default_rng([cfg.seed, 13, 0])
        rgbd = pipeline.observe(scene, pipeline.camera_pose(cfg.seed, 0), rng)
        provenance = {
            "generator": "flowgrasp export-capture",
            "seed": cfg.seed,
            "kind": cfg.kind,
            "num_objects": cfg.num_objects,
            "category": cfg.category,
            "depth_noise": cfg.depth_noise,
            "sensor": sensor_fingerprint(cfg.sensor) if cfg.depth_noise else None,
            "camera": cfg.camera,
        }
        path = export_frame(
            rgbd,
            scene=scene,
            out_dir=out,
            depth_format=cfg.depth_format,
            overwrite=cfg.overwrite,
            provenance=provenance,
        )
        seen = len(json.loads((path / "gt.json").read_text())["objects"])
    finally:
        scene.close()
    print(f"wrote a capture of {seen} visible objects to {path}")
    return 0
