"""`flowgrasp export-capture`: a seeded simulated frame, or a sequence of them, written as
RGB-D captures on disk.

``flowgrasp export-capture --seed S --out DIR [--kind clutter --num-objects 4]``

The scene, the view and the depth noise are the pick pipeline's for episode ``seed``, first
view: a clutter of N objects is exactly what ``flowgrasp pick --seed S --objects N`` sees
first (``--kind single``: ``--objects 1``). The files are written by
``envs.scene_capture.export_frame`` (capture, ground-truth mask, ``gt.json``).

``--sequence N [--sequence-kind turntable|orbit|slide|occluder|pushed|held] [--rate R]``
writes N frames of a sequence instead (``envs.sequences``), played from that first view as
``flowgrasp eval-track`` plays its sequence of seed ``S`` (the same motion and noise draws),
as a capture sequence with each frame's truth (``envs.scene_capture.export_sequence``).
Where the arm acts in view (``pushed``, ``held``), its pixels (those on its model at its
joint state, ``flowgrasp.perceivers.robot_pixels``, as perception leaves them out at run
time) are written with no depth, as a robot's self-filtered depth: a reader of the files
knows no robot.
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
from envs.scene_capture import capture_of, export_frame, export_sequence
from envs.sensor import DEFAULT_SENSOR, SensorName, make_depth_model, sensor_fingerprint
from envs.sequences import (
    PHYSICAL_KINDS,
    SEQUENCE_KINDS,
    Motion,
    SequenceKind,
    set_frame,
    start_actor,
)
from flowgrasp.options import check_seed
from flowgrasp.perceivers import robot_pixels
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
    sequence: int | None = None
    """Write this many frames of a scripted sequence (a capture sequence: 000000_color.png,
    ..., one meta.json, gt.json with every frame's truth) instead of one frame."""
    sequence_kind: SequenceKind = "turntable"
    """The sequence's motion (``envs.sequences``): 'turntable' (the objects turn), 'orbit'
    (the camera circles them), 'slide' (they slide to and fro), 'occluder' (the turntable
    with a board passing in front), 'pushed' (the arm pushes one object across the table)
    or 'held' (the arm lifts and carries one), under physics."""
    rate: float = 3.0
    """The sequence's speed: degrees a frame (turntable, orbit, occluder) or centimetres a
    frame (slide, and the arm's hand in pushed and held)."""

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
        frames = self.sequence
        if frames is not None and (
            isinstance(frames, bool) or not isinstance(frames, int) or not 1 <= frames <= 1000
        ):
            raise ValueError(f"--sequence must be 1 to 1000 frames, got {frames!r}")
        if self.sequence_kind not in SEQUENCE_KINDS:
            raise ValueError(
                f"unknown sequence_kind {self.sequence_kind!r}; expected one of {SEQUENCE_KINDS}"
            )
        rate = self.rate
        if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not 0 < rate <= 45:
            raise ValueError(
                f"--rate must be a number in (0, 45] (degrees or centimetres a frame), got {rate!r}"
            )


def run(cfg: ExportCaptureConfig) -> int:
    """Build episode ``cfg.seed``'s scene as the pipeline does, export its first view (or
    the sequence played from it); returns 0."""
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
        if cfg.sequence is not None:
            provenance |= {"sequence_kind": cfg.sequence_kind, "rate": cfg.rate}
            path = _export_sequence(cfg, pipeline, scene, out, provenance)
            gt = json.loads((path / "gt.json").read_text())
            seen = len({o["id"] for frame in gt["frames"] for o in frame["objects"]})
            what = f"a {cfg.sequence}-frame {cfg.sequence_kind} sequence"
        else:
            # The first attempt's frame: run_episode draws its rng as [seed, 13, attempt].
            rng = np.random.default_rng([cfg.seed, 13, 0])
            rgbd = pipeline.observe(scene, pipeline.camera_pose(cfg.seed, 0), rng)
            path = export_frame(
                rgbd,
                scene=scene,
                out_dir=out,
                depth_format=cfg.depth_format,
                overwrite=cfg.overwrite,
                provenance=provenance,
            )
            seen = len(json.loads((path / "gt.json").read_text())["objects"])
            what = "a capture"
    finally:
        scene.close()
    print(f"wrote {what} of {seen} visible objects to {path}")
    return 0


def _export_sequence(cfg: ExportCaptureConfig, pipeline, scene, out: Path, provenance) -> Path:
    """Play ``cfg.sequence`` frames of ``scene`` as eval-track plays sequence ``cfg.seed``
    (its motion's and its frames' random draws) and write them."""
    bodies = [o.body_id for o in scene.objects]
    motion = Motion.start(
        cfg.sequence_kind,
        cfg.rate,
        pipeline.camera_pose(cfg.seed, 0),
        {b: scene.T_world_obj(b) for b in bodies},
        np.random.default_rng([cfg.seed, 18]),
    )
    actor = start_actor(motion, scene)
    ids = {b: k + 1 for k, b in enumerate(bodies)}  # one id per object in every frame
    frames = []
    try:
        for f in range(cfg.sequence):
            T_world_cam = set_frame(motion, scene, f, cfg.sequence, actor)
            rgbd = pipeline.observe(scene, T_world_cam, np.random.default_rng([cfg.seed, 18, f]))
            if cfg.sequence_kind in PHYSICAL_KINDS:
                rgbd.depth[robot_pixels(rgbd, scene)] = 0.0
            frames.append(capture_of(rgbd, scene, ids=ids))
    finally:
        if actor is not None:
            actor.remove()
    if cfg.sequence_kind in PHYSICAL_KINDS:
        provenance = provenance | {
            "robot_pixels": "no depth (the robot's self-filter)",
            "moved_by_robot": ids[actor.body_id],  # the instance id the arm moves
        }
    return export_sequence(
        frames,
        out_dir=out,
        depth_format=cfg.depth_format,
        overwrite=cfg.overwrite,
        provenance=provenance,
    )
