"""Instance-segmentation metrics: IoU matching, per-frame counts, totals over frames.

Label maps are (H, W) integer arrays, 0 = background and every other value one instance
(ids need not be contiguous). A predicted and a ground-truth instance match when their
IoU reaches ``iou_threshold`` inclusively; the matching is one-to-one and maximises the
summed IoU (at thresholds >= 0.5 any matching is unique, as two instances cannot both
overlap a third by more than half).
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from perception.frames.segmentation import SegmentationConfig, segment

COVER_FRACTION = 0.2
"""A predicted instance 'takes' a ground-truth object when it holds >= this share of it."""
OVER_COVERAGE = 0.5
"""An over-segmented object has >= this share of it held by its 2+ takers together."""


@dataclass
class InstanceMatch:
    """A one-to-one matching of predicted to ground-truth instances."""

    pred_ids: np.ndarray
    """(P,) predicted instance ids, ascending."""
    gt_ids: np.ndarray
    """(G,) ground-truth instance ids, ascending."""
    intersection: np.ndarray
    """(P, G) pixels in both."""
    iou: np.ndarray
    """(P, G) intersection over union."""
    pairs: list[tuple[int, int, float]]
    """(pred id, gt id, IoU) of the matched pairs."""


@dataclass
class LabelledFrame:
    """One RGB-D frame with its ground-truth instance labels (for ``evaluate_frames``)."""

    color: np.ndarray
    """(H, W, 3) uint8 RGB."""
    depth: np.ndarray
    """(H, W) float32 metres, 0 = no reading."""
    K: np.ndarray
    """(3, 3) camera matrix."""
    gt_labels: np.ndarray
    """(H, W) int, 0 = background (table, robot), 1..G objects."""
    T_world_cam: np.ndarray | None = None
    """(4, 4) camera pose, world z up, or None."""
    ignore: np.ndarray | None = None
    """(H, W) bool pixels known not to be objects, or None."""


def match_instances(
    pred_labels: np.ndarray, gt_labels: np.ndarray, *, iou_threshold: float = 0.5
) -> InstanceMatch:
    """Match predicted to ground-truth instances by IoU (Hungarian on the IoU matrix)."""
    pred = np.asarray(pred_labels)
    gt = np.asarray(gt_labels)
    if pred.shape != gt.shape or pred.ndim != 2:
        raise ValueError(f"label maps must be (H, W) of one shape, got {pred.shape}, {gt.shape}")
    pred_ids, pred_index = np.unique(pred, return_inverse=True)
    gt_ids, gt_index = np.unique(gt, return_inverse=True)
    joint = np.bincount(
        pred_index.ravel() * len(gt_ids) + gt_index.ravel(), minlength=len(pred_ids) * len(gt_ids)
    ).reshape(len(pred_ids), len(gt_ids))
    # Drop the background row / column: it is not an instance.
    keep_p, keep_g = pred_ids != 0, gt_ids != 0
    pred_area = joint.sum(axis=1)[keep_p]
    gt_area = joint.sum(axis=0)[keep_g]
    inter = joint[np.ix_(keep_p, keep_g)]
    iou = inter / np.maximum(pred_area[:, None] + gt_area[None, :] - inter, 1)
    pairs = []
    if inter.size:
        rows, cols = linear_sum_assignment(iou, maximize=True)
        pairs = [
            (int(pred_ids[keep_p][r]), int(gt_ids[keep_g][c]), float(iou[r, c]))
            for r, c in zip(rows, cols)
            if iou[r, c] >= iou_threshold
        ]
    return InstanceMatch(pred_ids[keep_p], gt_ids[keep_g], inter, iou, pairs)


def instance_metrics(
    pred_labels: np.ndarray, gt_labels: np.ndarray, *, iou_threshold: float = 0.5
) -> dict:
    """Per-frame counts and rates of a predicted label map against the ground truth.

    Returns a dict with:
        num_gt, num_pred, true_positives: instance counts (a true positive is a matched
            pair at IoU >= ``iou_threshold``).
        precision: true_positives / num_pred (1.0 when nothing was predicted).
        recall: true_positives / num_gt (1.0 when there is nothing to find).
        mean_iou: mean IoU of the matched pairs (None when there are none).
        matched_iou: their IoUs, by ground-truth id.
        best_iou: for each ground-truth object (ascending id), its best IoU with any
            predicted instance (0.0 if none overlaps it).
        over_segmented: ground-truth objects g that 2+ predicted instances each take
            (|p & g| >= COVER_FRACTION |g|) and that together hold >= OVER_COVERAGE |g|.
        under_segmented: predicted instances p that take 2+ ground-truth objects
            (|p & g| >= COVER_FRACTION |g| for each).
    """
    m = match_instances(pred_labels, gt_labels, iou_threshold=iou_threshold)
    num_pred, num_gt = len(m.pred_ids), len(m.gt_ids)
    tp = len(m.pairs)
    gt_area = np.array([(np.asarray(gt_labels) == g).sum() for g in m.gt_ids])
    takes = m.intersection >= COVER_FRACTION * np.maximum(gt_area, 1)[None, :]
    held = np.where(takes, m.intersection, 0).sum(axis=0)
    over = int(np.sum((takes.sum(axis=0) >= 2) & (held >= OVER_COVERAGE * gt_area)))
    under = int(np.sum(takes.sum(axis=1) >= 2))
    matched = sorted(m.pairs, key=lambda pair: pair[1])
    return dict(
        num_gt=num_gt,
        num_pred=num_pred,
        true_positives=tp,
        precision=tp / num_pred if num_pred else 1.0,
        recall=tp / num_gt if num_gt else 1.0,
        mean_iou=float(np.mean([q for _, _, q in matched])) if matched else None,
        matched_iou=[q for _, _, q in matched],
        best_iou=(m.iou.max(axis=0) if num_pred else np.zeros(num_gt)).tolist(),
        over_segmented=over,
        under_segmented=under,
    )


def aggregate(frames: Sequence[dict]) -> dict:
    """Totals over per-frame ``instance_metrics`` dicts: counts summed, precision and
    recall from the summed counts, IoUs averaged over every matched pair / object, and
    (if the frames carry 'time_ms') the median and 90th percentile time."""
    total = {k: sum(f[k] for f in frames) for k in ("num_gt", "num_pred", "true_positives")}
    matched = [q for f in frames for q in f["matched_iou"]]
    best = [q for f in frames for q in f["best_iou"]]
    out = dict(
        frames=len(frames),
        **total,
        precision=total["true_positives"] / total["num_pred"] if total["num_pred"] else 1.0,
        recall=total["true_positives"] / total["num_gt"] if total["num_gt"] else 1.0,
        mean_iou=float(np.mean(matched)) if matched else None,
        mean_best_iou=float(np.mean(best)) if best else None,
        over_segmented=sum(f["over_segmented"] for f in frames),
        under_segmented=sum(f["under_segmented"] for f in frames),
    )
    times = [f["time_ms"] for f in frames if "time_ms" in f]
    if times:
        out["median_ms"] = float(np.median(times))
        out["p90_ms"] = float(np.percentile(times, 90))
    return out


def evaluate_frames(
    frames: Iterable[LabelledFrame],
    *,
    config: SegmentationConfig | None = None,
    iou_threshold: float = 0.5,
) -> dict:
    """Segment every frame and score it: ``aggregate`` of the per-frame metrics (each
    frame's also under 'per_frame', with its segmentation time in 'time_ms')."""
    per_frame = []
    for f in frames:
        t0 = time.perf_counter()
        result = segment(
            f.color, f.depth, f.K, T_world_cam=f.T_world_cam, ignore=f.ignore, config=config
        )
        elapsed = 1e3 * (time.perf_counter() - t0)
        metrics = instance_metrics(result.labels, f.gt_labels, iou_threshold=iou_threshold)
        per_frame.append(dict(metrics, time_ms=elapsed, reason=result.reason))
    return dict(aggregate(per_frame), per_frame=per_frame)
