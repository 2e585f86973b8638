"""Tracking: the same flow, warm-started near the previous frame's estimate.

RFMPose tracks with no module made for it: the flow is started part way along its paths,
at time ``start``, from points between fresh prior draws and the previous estimate's poses
(:func:`perception.methods.flow.warm_start`), and integrates only the remaining steps. A
track is judged lost when the observed points no longer lie in the estimated box, or when
the candidates' log-likelihood collapses against what the track had when it began; the
estimator then starts again from noise (``PoseEstimator.track_batch``). This module holds
the settings, the per-frame result and the checks; it imports no estimator.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Literal

import numpy as np

__all__ = ["DEFAULT_TRACK", "LostReason", "TrackConfig", "inlier_share"]

LostReason = Literal["points_outside", "likelihood"]
"""Why a track was dropped: too few observed points inside the tracked box, or the
candidates' median log-likelihood fell too far below the track's reference."""


@dataclass(frozen=True)
class TrackConfig:
    """How a frame is tracked from the previous one."""

    start: float = 0.8
    """Flow time the warm start begins at, in (0, 1): 0 would be estimation from scratch,
    near 1 trusts the previous pose and corrects little. 0.8 with one step and 20
    candidates was the best of six settings on development sequences (seeds 0-4, occluder,
    20 frames: 5deg2cm 86.6 against 84.2 for 0.7 with two steps)."""
    steps: int = 1
    """Euler steps from ``start`` to 1."""
    num_candidates: int = 20
    """Candidates per object each frame."""
    anchors: Literal["samples", "fused"] = "samples"
    """'samples': each candidate is warm-started toward one of the previous estimate's
    candidates (the distribution is carried frame to frame); 'fused': toward its fused pose."""
    min_inlier_share: float = 0.7
    """Lost when fewer of the observed points than this lie inside the estimated box
    (grown by ``box_margin_m``)."""
    box_margin_m: float = 0.01
    """Margin around the estimated box within which an observed point counts as inside."""
    max_likelihood_drop: float = 15.0
    """Lost when the candidates' median log-likelihood falls more than this (nats) below the
    track's reference (its first tracked frame's); ``inf`` turns the check off."""
    reinit_candidates: int = 50
    """Candidates of the estimate from scratch that re-initialises a lost track."""
    reinit_steps: int = 10
    """Its solver steps."""

    def __post_init__(self) -> None:
        if isinstance(self.start, bool) or not isinstance(self.start, numbers.Real):
            raise ValueError(f"start must be a number in (0, 1), got {self.start!r}")
        if not 0.0 < float(self.start) < 1.0:
            raise ValueError(f"start must be in (0, 1), got {self.start}")
        for name in ("steps", "num_candidates", "reinit_candidates", "reinit_steps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if self.anchors not in ("samples", "fused"):
            raise ValueError(f"anchors must be 'samples' or 'fused', got {self.anchors!r}")
        if not 0.0 <= self.min_inlier_share <= 1.0:
            raise ValueError(f"min_inlier_share must be in [0, 1], got {self.min_inlier_share}")
        if not self.box_margin_m >= 0.0:
            raise ValueError(f"box_margin_m must be >= 0, got {self.box_margin_m}")
        if math.isnan(self.max_likelihood_drop) or self.max_likelihood_drop <= 0.0:
            raise ValueError(
                f"max_likelihood_drop must be > 0 (inf: off), got {self.max_likelihood_drop}"
            )


DEFAULT_TRACK = TrackConfig()


def inlier_share(
    points_cam: np.ndarray, T_cam_obj: np.ndarray, size: np.ndarray, *, margin: float
) -> float:
    """Share of the observed points inside the estimated box grown by ``margin``.

    points_cam: (N, 3) metres; T_cam_obj: (4, 4); size: (3,) extents -> a share in [0, 1].
    """
    local = (np.asarray(points_cam, dtype=np.float64) - T_cam_obj[:3, 3]) @ T_cam_obj[:3, :3]
    inside = np.all(np.abs(local) <= 0.5 * np.asarray(size) + margin, axis=1)
    return float(inside.mean())
