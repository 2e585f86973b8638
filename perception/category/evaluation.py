"""How well the category head names known objects and rejects unknown ones.

``evaluate_categories(estimator, split_dir, ood_objects)`` classifies every object of a split
(shard format) and every out-of-category cloud given, and reports accuracy (overall, where a
rejected object counts as wrong, and of the accepted ones), the confusion matrix (true x
predicted, 'unknown' included), the expected calibration error with and without the
temperature, the in-distribution rejection rate, and per OOD family its rejection rate and
the AUROC of the OOD score against the split's objects. Points are never rendered here
(perception does not import the simulator): ``envs.object_views`` renders OOD clouds.

Validation halves: objects of an even test-stream instance index (``instance_seed // 2``)
fit the temperature and thresholds (``half='fit'``); the odd ones (``half='report'``) are
never fitted on, so their figures are fair estimates for unseen instances.
"""

from __future__ import annotations

import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch

from perception.category.head import UNKNOWN, CategoryPrediction
from perception.estimator import PoseEstimator
from perception.training.data import MIN_VISIBLE, Split

__all__ = ["SplitObjects", "evaluate_categories", "expected_calibration_error", "read_objects"]

Half = Literal["all", "fit", "report"]


@dataclass(frozen=True)
class SplitObjects:
    """The objects of a split, in shard order."""

    points_cam: np.ndarray
    """(B, P, 3) float32 metres, camera frame."""
    category: np.ndarray
    """(B,) int64 indices into ``categories``."""
    instance_seed: np.ndarray
    """(B,) int64 instance seeds."""
    categories: tuple[str, ...]


def read_objects(split_dir: str | Path, *, half: Half = "all") -> SplitObjects:
    """Every usable object (>= MIN_VISIBLE pixels) of a split, or one validation half."""
    split = Split.read(split_dir)
    parts: dict[str, list[np.ndarray]] = {"points_cam": [], "category": [], "instance_seed": []}
    for path in split.shards:
        try:
            with np.load(path, allow_pickle=False) as data:
                keep = data["num_visible"] >= MIN_VISIBLE
                for key in parts:
                    parts[key].append(data[key][keep])
        except (KeyError, ValueError, zipfile.BadZipFile) as err:
            raise ValueError(f"{path}: not a readable shard ({type(err).__name__}: {err})") from err
    seeds = np.concatenate(parts["instance_seed"]).astype(np.int64)
    keep = np.ones(len(seeds), bool) if half == "all" else (seeds // 2) % 2 == (half == "report")
    if not keep.any():
        raise ValueError(f"{split_dir}: no usable objects in half {half!r}")
    return SplitObjects(
        points_cam=np.concatenate(parts["points_cam"])[keep].astype(np.float32),
        category=np.concatenate(parts["category"]).astype(np.int64)[keep],
        instance_seed=seeds[keep],
        categories=split.categories,
    )


def expected_calibration_error(
    probabilities: np.ndarray, labels: np.ndarray, *, bins: int = 15
) -> float:
    """ECE of (B, K) probabilities against (B,) labels: the bin-weighted gap between the
    top-class confidence and the accuracy, over ``bins`` equal-width confidence bins."""
    confidence = probabilities.max(axis=1)
    correct = probabilities.argmax(axis=1) == labels
    edges = np.linspace(0.0, 1.0, bins + 1)
    index = np.clip(np.searchsorted(edges, confidence, side="left") - 1, 0, bins - 1)
    ece = 0.0
    for b in range(bins):
        inside = index == b
        if inside.any():
            ece += inside.mean() * abs(confidence[inside].mean() - correct[inside].mean())
    return float(ece)


def _classify(
    estimator: PoseEstimator, clouds: Sequence[np.ndarray], generator: torch.Generator
) -> list[CategoryPrediction]:
    out: list[CategoryPrediction] = []
    for start in range(0, len(clouds), 256):
        out += estimator.classify_batch(list(clouds[start : start + 256]), generator=generator)
    return out


def _auroc(inside: np.ndarray, outside: np.ndarray) -> float:
    """P(score of an outside object > score of an inside one), ties counting half."""
    both = np.concatenate([inside, outside])
    ranks = np.empty(len(both))
    order = np.argsort(both, kind="stable")
    ranks[order] = np.arange(1, len(both) + 1)
    for value in np.unique(both):  # average ranks of ties
        tied = both == value
        ranks[tied] = ranks[tied].mean()
    n_in, n_out = len(inside), len(outside)
    return float((ranks[n_in:].sum() - n_out * (n_out + 1) / 2) / (n_in * n_out))


def evaluate_categories(
    estimator: PoseEstimator,
    split_dir: str | Path,
    ood_objects: Mapping[str, Sequence[np.ndarray]] | None = None,
    *,
    half: Half = "all",
    seed: int = 0,
) -> dict:
    """Scores of ``estimator``'s category head on a split and on OOD clouds.

    Args:
        split_dir: a split directory (shard format) of known-category objects.
        ood_objects: family -> clouds ((N, 3) metres, camera frame) of no known category.
        half: 'all' objects, or a validation half (see the module doc).
        seed: seeds the subsampling of every cloud.
    Returns:
        {"num_objects", "accuracy", "accuracy_accepted", "accuracy_top1", "rejection_rate",
        "ece", "ece_uncalibrated", "nll", "nll_uncalibrated", "per_category": {name:
        {"num", "accuracy", "rejection_rate"}}, "confusion": {"rows", "columns", "counts"},
        "ood": {family: {"num", "rejection_rate", "auroc", "predicted": {name: count}}}};
        rates and accuracies are fractions in [0, 1].
    """
    head = estimator.category_head
    if head is None:
        raise ValueError("the estimator has no category head to evaluate")
    objects = read_objects(split_dir, half=half)
    missing = [c for c in objects.categories if c not in head.categories]
    if missing:
        raise ValueError(f"{split_dir}: categories {missing} are unknown to the category head")
    generator = torch.Generator().manual_seed(seed)
    preds = _classify(estimator, list(objects.points_cam), generator)
    names = list(head.categories)
    truth = np.array([names.index(objects.categories[c]) for c in objects.category])
    probs = np.array([[p.probabilities[c] for c in names] for p in preds])
    # softmax(T log p) undoes the temperature: log p = logits / T - logsumexp.
    with np.errstate(divide="ignore"):
        raw = torch.softmax(torch.from_numpy(head.calibration.temperature * np.log(probs)), -1)
    raw = raw.numpy()
    known = np.array([p.known for p in preds])
    top1 = probs.argmax(axis=1) == truth
    columns = [*names, UNKNOWN]
    counts = np.zeros((len(names), len(columns)), dtype=int)
    for t, p in zip(truth, preds):
        counts[t, columns.index(p.category)] += 1
    tiny = 1e-12
    cal = head.calibration
    out = {
        "num_objects": len(preds),
        "accuracy": float((top1 & known).mean()),
        "accuracy_accepted": float(top1[known].mean()) if known.any() else float("nan"),
        "accuracy_top1": float(top1.mean()),
        "rejection_rate": float(1.0 - known.mean()),
        "rejected_by": {  # the two reasons overlap: shares of all objects, each on its own
            "confidence": float(np.mean([p.confidence < cal.min_confidence for p in preds])),
            "ood_score": float(np.mean([p.ood_rejected for p in preds])),
        },
        "ece": expected_calibration_error(probs, truth),
        "ece_uncalibrated": expected_calibration_error(raw, truth),
        "nll": float(-np.log(probs[np.arange(len(truth)), truth] + tiny).mean()),
        "nll_uncalibrated": float(-np.log(raw[np.arange(len(truth)), truth] + tiny).mean()),
        "per_category": {
            name: {
                "num": int((truth == k).sum()),
                "accuracy": float((top1 & known)[truth == k].mean()),
                "rejection_rate": float(1.0 - known[truth == k].mean()),
            }
            for k, name in enumerate(names)
            if (truth == k).any()
        },
        "confusion": {"rows": names, "columns": columns, "counts": counts.tolist()},
        "ood": {},
    }
    inside = np.array([p.ood_score for p in preds])
    for family, clouds in (ood_objects or {}).items():
        if len(clouds) == 0:
            continue
        fam = _classify(estimator, list(clouds), generator)
        predicted = {c: sum(p.category == c for p in fam) for c in columns}
        out["ood"][family] = {
            "num": len(fam),
            "rejection_rate": float(np.mean([not p.known for p in fam])),
            "auroc": _auroc(inside, np.array([p.ood_score for p in fam])),
            "predicted": {c: n for c, n in predicted.items() if n},
        }
    return out
