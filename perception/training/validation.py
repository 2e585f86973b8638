"""Quick pose validation during training: symmetry-aware 5deg2cm / 10deg5cm on a few objects.

Not the evaluation protocol (that is ``flowgrasp eval-pose``): it uses few candidates and no
likelihoods, to be cheap enough to run every few minutes of training.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

from perception.estimator import PoseEstimator
from perception.fusion import FusionConfig
from perception.methods.base import LikelihoodMode
from perception.symmetry import Symmetry
from perception.symmetry_ops import symmetric_rotation_error
from perception.training.data import Batch

__all__ = ["validate"]

_CLUSTER = FusionConfig(method="cluster")


def validate(
    estimator: PoseEstimator,
    batch: Batch,
    *,
    num_candidates: int = 20,
    steps: int = 10,
    likelihood: LikelihoodMode = "none",
    fusion: FusionConfig = _CLUSTER,
    chunk: int = 32,
    seed: int = 0,
    groups: Sequence[Symmetry] | None = None,
) -> dict[str, float]:
    """Accuracy of ``estimator`` on ``batch``: percentages per category and their mean.

    The defaults (no likelihoods, clustering of all candidates) keep it cheap. ``groups`` is
    the table ``batch.symmetry`` indexes: each object is scored with its own group (None:
    with its category's).

    -> {"5deg2cm": .., "10deg5cm": .., "rot_err_deg_median": .., "size_err_median": ..,
    "5deg2cm/<category>": .., ...}.
    """
    generator = torch.Generator().manual_seed(seed)
    names = [estimator.categories[int(i)] for i in batch.category]
    estimates = []
    for start in range(0, len(names), chunk):
        stop = start + chunk
        estimates += estimator.estimate_batch(
            list(batch.points_cam[start:stop].double().numpy()),
            names[start:stop],
            num_candidates=num_candidates,
            steps=steps,
            likelihood=likelihood,
            fusion=fusion,
            generator=generator,
        )
    T_pred = torch.tensor(np.stack([e.T_cam_obj for e in estimates]))
    R_gt = batch.R_cam_obj.double()
    rot_err = torch.stack(
        [
            symmetric_rotation_error(
                T_pred[i, :3, :3],
                R_gt[i],
                symmetry=estimator.meta.symmetries[names[i]]
                if groups is None
                else groups[int(batch.symmetry[i])],
            )
            for i in range(len(names))
        ]
    )
    rot_deg = torch.rad2deg(rot_err).numpy()
    trans_cm = 100.0 * torch.linalg.vector_norm(T_pred[:, :3, 3] - batch.t_cam_obj.double(), dim=-1)
    trans_cm = trans_cm.numpy()
    size_pred = np.stack([e.size for e in estimates])
    size_err = np.abs(np.log(size_pred / batch.size.double().numpy())).max(axis=1)
    hits = {
        "5deg2cm": (rot_deg < 5) & (trans_cm < 2),
        "10deg5cm": (rot_deg < 10) & (trans_cm < 5),
    }
    out: dict[str, float] = {}
    names_arr = np.array(names)
    for metric, hit in hits.items():
        per_category = {c: 100.0 * hit[names_arr == c].mean() for c in sorted(set(names))}
        out[metric] = float(np.mean(list(per_category.values())))
        out.update({f"{metric}/{c}": float(v) for c, v in per_category.items()})
    out["rot_err_deg_median"] = float(np.median(rot_deg))
    out["trans_err_cm_median"] = float(np.median(trans_cm))
    out["size_err_median"] = float(math.expm1(np.median(size_err)))
    return out
