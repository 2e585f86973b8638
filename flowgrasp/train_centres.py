"""``flowgrasp train-centres``: train the centre-vote network (``perception.frames.centres``) on
the boundary network's rendered frames (``flowgrasp.train_boundary.render_frames``: the
realistic camera, development seeds of their own), rendering them first when missing. The
truth (which object each pixel shows) is the training target only, never an input.
"""

from __future__ import annotations

import time
from pathlib import Path

from flowgrasp.train_boundary import render_frames
from perception.frames import centres
from perception.frames.boundary import BoundaryFrames
from perception.frames.centres import TrainCentresConfig

__all__ = ["TrainCentresConfig", "run"]


def run(cfg: TrainCentresConfig) -> dict:
    """Renders the frames when their file is missing, trains; returns the summary."""
    path = Path(cfg.frames_path)
    tick = time.perf_counter()
    if not path.is_file():
        render_frames(path, cfg.frames)
    render_s = time.perf_counter() - tick
    summary = centres.train(cfg, BoundaryFrames.read(path))
    summary["render_s"] = render_s
    return summary
