"""``flowgrasp train-category``: render the fit-only outlier views if need be, then train.

Perception renders nothing, so the composition lives here: ``envs.ood_fit`` renders (or
reuses, when its settings match) the views of fit-only out-of-category shapes that
``cfg.outliers`` names, from development seeds only, and ``perception.train_category``
trains, calibrates and writes the head.
"""

from __future__ import annotations

from envs.ood_fit import render_outlier_views
from perception import train_category
from perception.train_category import TrainCategoryConfig

__all__ = ["TrainCategoryConfig", "run"]


def run(cfg: TrainCategoryConfig) -> dict:
    """Renders the outlier views when missing or stale, trains the head; its summary."""
    if cfg.outliers is not None:
        render_outlier_views(cfg.outliers)
    return train_category.run(cfg)
