"""``flowgrasp train-category``: render the outlier and category views if need be, then train.

Perception renders nothing, so the composition lives here: when ``cfg.outliers`` names a
file that does not exist yet, ``envs.ood_fit`` renders the views of fit-only
out-of-category shapes into it (default settings, development seeds only); when
``cfg.views`` does, ``flowgrasp.category_views`` renders the segmented instances of
realistic-camera frames into it (default settings, development seeds only). An existing
file is used as it is. ``perception.category.train`` then trains, calibrates and writes the
head.
"""

from __future__ import annotations

from pathlib import Path

from envs.ood_fit import render_outlier_views
from flowgrasp.category_views import render_category_views
from perception.category import train as train_category
from perception.category.train import TrainCategoryConfig
from perception.category.views import read_category_views
from perception.checkpoint import load_checkpoint
from perception.training.data import Split

__all__ = ["TrainCategoryConfig", "run"]


def run(cfg: TrainCategoryConfig) -> dict:
    """Renders the outlier and category views when missing, trains the head; returns its
    summary."""
    # A missing checkpoint or training split fails now, not after a minute of rendering.
    load_checkpoint(cfg.checkpoint)
    Split.read(cfg.train_dir)
    if cfg.views is not None and Path(cfg.views).is_file():
        read_category_views(cfg.views)  # a bad file fails before the outliers are rendered
    if cfg.outliers is not None and not Path(cfg.outliers).is_file():
        render_outlier_views(cfg.outliers)
    if cfg.views is not None and not Path(cfg.views).is_file():
        render_category_views(cfg.views, progress=cfg.progress)
    return train_category.run(cfg)
