"""`flowgrasp pick` / `python envs/run_pick.py`: one seeded pick, start to finish.

Builds a tabletop scene of unseen test objects, renders the camera, estimates every visible
object's pose distribution with the shipped model, plans the most robust grasp and executes
it with the full arm; in clutter it goes on until the table is clear or two picks in a row
fail. Prints, per pick: the category, the pose error against the truth, the grasp and its
robustness, the outcome and the time of each stage. Exits 0 whenever it ran.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from envs.categories import get_category
from flowgrasp.options import (
    MAX_OBJECTS,
    PipelineOptions,
    check_output_file,
    check_port,
    check_scene_options,
    check_seed,
)
from flowgrasp.pipeline import Pipeline, PipelineConfig, format_attempt
from flowgrasp.view.config import scene_kind
from grasping.planners import planner_class


@dataclass(frozen=True)
class PickConfig(PipelineOptions):
    """Options of `flowgrasp pick` (the pipeline's, ``flowgrasp.options.PipelineOptions``,
    and these)."""

    seed: int = 0
    """Scene seed: fixes the objects, their poses, the camera and every random draw."""
    objects: int = 1
    """Objects on the table: 1 for a single pick, 2-8 for a table that is cleared."""
    scene: str | None = None
    """Scene kind: 'single', 'clutter' (objects well apart), 'packed' (upright and tight)
    or 'pile' (dropped in a heap); None: single for one object, clutter for more."""
    category: str | None = None
    """Category of the objects (default: any, drawn from the seed)."""
    object_set: Path | None = None
    """An object-set YAML (meshes with their categories, see ``envs.object_sets``): its
    objects (1-8) are placed by the seed instead of generated ones; ``--objects`` and
    ``--category`` then do not apply."""
    view: bool = False
    """Serve the viser web UI while the pick runs."""
    port: int = 8080
    """Port of the web UI (the next free one if taken)."""
    host: str = "127.0.0.1"
    """Address the web UI binds to."""
    json: Path | None = None
    """Also write the attempts as JSON to this file."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check_port(self.port)
        check_seed(self.seed)
        check_scene_options(self.objects, self.num_candidates)
        scene_kind(self.scene, self.objects)
        if self.category is not None:
            get_category(self.category)
        planner_class(self.planner)  # an unknown name fails here
        if self.object_set is not None and not Path(self.object_set).is_file():
            raise ValueError(f"object set {self.object_set} is not a file")
        if self.json is not None and Path(self.json).is_dir():
            raise ValueError(f"json {self.json} is a directory; give a file name")
        check_output_file(self.json, flag="--json")  # written after the pick: checked first
        PipelineConfig.of(self)  # its own checks (an oracle estimator needs oracle perception)


def run(cfg: PickConfig) -> int:
    instances = None
    count = cfg.objects
    if cfg.object_set is not None:
        from envs.object_sets import load_object_set

        instances = load_object_set(cfg.object_set, cache_dir=cfg.cache_dir)
        if not 1 <= len(instances) <= MAX_OBJECTS:
            raise SystemExit(
                f"{cfg.object_set}: an object set on the table holds 1-{MAX_OBJECTS} objects, "
                f"got {len(instances)}"
            )
        count = len(instances)
    kind = scene_kind(cfg.scene, count)
    pipeline = Pipeline(PipelineConfig.of(cfg))
    # Load the estimator and the perception before the scene is built, so that a bad
    # checkpoint or a missing category head fails at once.
    _ = pipeline.estimator, pipeline.perception
    viewer = None
    if cfg.view:
        from flowgrasp.pick_controller import live_viewer

        viewer = live_viewer(pipeline, host=cfg.host, port=cfg.port)
        print(f"web UI: {viewer.url}")
    print(
        f"flowgrasp pick: seed {cfg.seed}, {count} object(s)"
        f"{'' if kind in ('single', 'clutter') else ' (' + kind + ')'}, perception "
        f"{cfg.perception}, estimator {cfg.estimator}, planner {cfg.planner}, "
        f"{cfg.num_candidates} candidates"
    )
    left_out: list[str] = []

    def not_placed(lines: list[str]) -> None:  # told before the first pick
        left_out.extend(lines)
        for line in lines:
            print(f"not placed: {line}", flush=True)

    attempts, placed = pipeline.run_episode(
        cfg.seed,
        kind=kind,
        num_objects=count,
        category=cfg.category,
        on_attempt=lambda a: print(format_attempt(a), flush=True),
        observer=None if viewer is None else viewer.observer,
        instances=instances,
        on_left_out=not_placed,
    )
    picked = sum(a.success for a in attempts)
    unplaced = f"; {len(left_out)} more not placed" if left_out else ""
    print(f"picked {picked} of {placed} object(s) in {len(attempts)} attempt(s){unplaced}")
    if cfg.json is not None:
        cfg.json.parent.mkdir(parents=True, exist_ok=True)
        payload = {
            "seed": cfg.seed,
            "perception": cfg.perception,
            "placed": placed,
            "not_placed": left_out,
            "attempts": [a.to_dict() for a in attempts],
        }
        cfg.json.write_text(json.dumps(payload, indent=2))
    if viewer is not None:
        viewer.hold()
    return 0
