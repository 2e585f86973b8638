"""A scripted sequence played on a pipeline's scene and tracked, frame by frame.

``play_tracked`` plays sequence ``seed`` as eval-track plays it (``envs.sequences``: the
same motion from the seed's first view, the same render and perception draws, the learned
tracker with the same generators, so its tracks are eval-track's ``track`` column's), and
yields each frame's observation, instances and tracks; the web UI draws them. Which scene
body each instance is, and its true pose, is matched after tracking, for the display only
(``flowgrasp.eval.truth``): the tracker never sees it.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from flowgrasp.pipeline import MIN_POINTS, Perceived, PerceivedObject, Pipeline
from perception.multi_track import TrackedObject
from perception.tracking import DEFAULT_TRACK, TrackConfig


@dataclass
class PlayedFrame:
    """One frame of a played sequence."""

    index: int
    perceived: Perceived
    """The frame, its instances (each matched to a scene body, truth for the display) and
    no estimates: the poses are the tracks'."""
    tracked: list[tuple[PerceivedObject, TrackedObject]]
    """Each tracked instance with its track, in the order of ``perceived.objects``."""


def play_tracked(
    pipeline: Pipeline,
    seed: int,
    *,
    kind: str,
    frames: int,
    rate: float,
    config: TrackConfig = DEFAULT_TRACK,
    gate: float = 0.08,
) -> Iterator[PlayedFrame]:
    """Frames 0 to ``frames - 1`` of motion ``kind`` at ``rate`` on ``pipeline``'s scene,
    seen from view 0 of ``seed``, each tracked before it is yielded. The scene's objects are
    put back at their frame-0 poses (as they were) when the frames end or the caller stops."""
    import torch

    from envs.sequences import Motion, set_frame, start_actor
    from flowgrasp.eval import truth
    from perception.multi_track import MultiTracker

    scene, estimator = pipeline.scene, pipeline.estimator
    if scene is None:
        raise RuntimeError("no scene yet: build one before playing a sequence")
    if not hasattr(estimator, "track_batch"):
        raise ValueError(
            "a sequence is tracked by the learned estimator ('rfm'), "
            f"not this pipeline's {pipeline.config.estimator!r}"
        )
    bodies = [o.body_id for o in scene.objects]
    motion = Motion.start(
        kind,
        rate,
        pipeline.camera_pose(seed, 0),
        {b: scene.T_world_obj(b) for b in bodies},
        np.random.default_rng([seed, 18]),
    )
    actor = start_actor(motion, scene)
    tracker = MultiTracker.learned(estimator, config, gate=gate)
    try:
        for f in range(frames):
            T_world_cam = set_frame(motion, scene, f, frames, actor)
            rgbd = pipeline.observe(scene, T_world_cam, np.random.default_rng([seed, 18, f]))
            found = pipeline.perception.find(
                rgbd, scene, generator=torch.Generator().manual_seed(f)
            )
            objects = [
                PerceivedObject(instance=i, points_cam=i.points_cam, estimate=None)
                for i in found.instances
            ]
            known = [
                o
                for o in objects
                if o.instance.known
                and len(o.points_cam) >= MIN_POINTS
                and o.category in estimator.categories
            ]
            tick = time.perf_counter()
            tracks = tracker.step(
                [(o.points_cam, o.category) for o in known],
                T_world_cam,
                generator=torch.Generator().manual_seed(int(seed * 1000 + f)),
            )
            timing = {**found.timing_ms, "track": 1e3 * (time.perf_counter() - tick)}
            truth.match_objects(scene, rgbd, found.labels, objects)
            perceived = Perceived(rgbd, found, objects, pipeline.config.perception, timing)
            yield PlayedFrame(f, perceived, list(zip(known, tracks, strict=True)))
    finally:
        set_frame(motion, scene, 0, frames)
        if actor is not None:
            actor.remove()
