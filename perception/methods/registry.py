"""The generative methods by name.

Training selects one by name (``TrainConfig.method``), the checkpoint records it, and the
estimator asks it for candidates, so a baseline (Euclidean flow matching, score-based
diffusion) plugs in by adding an entry to :data:`METHODS` without touching the training
loop or the estimator.
"""

from __future__ import annotations

from collections.abc import Callable

from perception.methods.base import Method
from perception.methods.euclid_fm import EuclideanFlowMatching
from perception.methods.rfm import RiemannianFlowMatching
from perception.methods.score_diffusion import ScoreDiffusion

__all__ = ["METHODS", "get_method"]

METHODS: dict[str, Callable[[], Method]] = {
    "rfm": RiemannianFlowMatching,
    "euclid_fm": EuclideanFlowMatching,
    "score_diffusion": ScoreDiffusion,
}
"""Method name -> factory: 'rfm' (RFMPose), and the baselines 'euclid_fm' (Euclidean flow
matching) and 'score_diffusion' (a GenPose-style VE-SDE score model)."""


def get_method(name: str) -> Method:
    """The method registered under ``name``; ValueError naming the known ones otherwise."""
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; known methods: {sorted(METHODS)}")
    return METHODS[name]()
