"""Training of the category head: ``flowgrasp train-category`` (``run(TrainCategoryConfig())``).

The pose model is loaded and never changed: its encoder runs without gradients, and only
the head (``perception.category.head.CategoryHead``) learns. Each step draws B objects from the
training split's shard stream with fresh random subsamples of their 1024 points (the
estimator's 512), random dropout and jitter (``perception.training.data.Augment``), and takes an
AdamW step on the cross-entropy (cosine learning-rate decay). With ``outliers`` (outlier
exposure), each step also draws ``outlier_batch`` rendered views of fit-only
out-of-category shapes (``envs.ood_fit``: never the reported families of
``envs.ood_shapes``), subsampled and augmented alike, and adds ``outlier_weight`` times their
cross-entropy to the uniform distribution over the known categories, so that strange
shapes get low confidence. With ``views`` (``perception.category.views``: instances the
pipeline's own segmenters cut out of realistic-camera frames, labelled by the body each
matched), ``view_fraction`` of each batch's B objects are drawn from those views instead,
so the head also learns the masks it is given at run time; the views of a seeded
``view_calibration`` share of their frames are held apart from training. Then:

1. class Gaussians of the head's last hidden layer, from every training object and
   training view (one fresh subsample each, no augmentation), for the OOD score;
2. on the validation split's fit half (even instance indices, ``perception.category.evaluation``)
   and the held-apart views:
   the temperature (NLL-optimal), and the OOD thresholds, one per class at the
   (1 - ood_false_rejection) quantile of the scores of the in-distribution objects whose
   nearest class Gaussian it is (a broad class scores its own members higher). No
   out-of-category shape is used here: the fit-only outliers shape the head's training,
   never a threshold;
3. the head is written beside the checkpoint and scored on the report half (odd indices).

The outlier views are read from ``outliers``, an ``.npz`` with ``points_cam`` (N, P, 3) metres,
and the segmented views from ``views``; ``flowgrasp train-category``
(``flowgrasp.train_category``) renders either first when it is missing (perception renders
nothing). The shipped head is trained with the outliers, without the views, 3000 steps: on
the development renders of ``flowgrasp eval-category --stream dev`` it rejected 72 % of the
six unknown families' shapes (46 % without outliers, 1200 steps) while naming 87.5 % of the
validation objects right (87.1 %) and rejecting 3.8 % of the rendered known ones (4.2 %);
1200 steps with outliers cost 3 points of known accuracy. With the views
(``views=data/category_views/views.npz``: 5,069 views of 400 frames, a quarter of each
batch, a fifth of the frames held apart): on development frames (``flowgrasp
eval-perception --seed 800000 --frames 40 --camera realistic --segmenter creases``, paired
over the same objects) category accuracy went from 53.0 to 60.3 % on pile (+7.3 [+1.3,
+13.2]), 75.8 to 82.4 % on packed (+6.7 [+3.0, +11.0]) and 85.6 to 87.2 % on clutter (+1.7
[-1.7, +5.0]); half of each batch did worse on all three (57.6, 80.0, 86.1). It is not
shipped: it rejects twice as many rendered known objects (``eval-category``: 2.9 -> 5.4 %)
and loses a can being pushed by the arm in 4 of 8 frames where the shipped head loses none
(``tests/app/test_pushed_sequence.py``). About 4 minutes on two CPU cores for the default
split and settings (the frozen encoder's passes dominate; a first render of the outliers
adds about 3 minutes, of the views about 7); same seed, thread count, outlier and view
files, same head.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass

import numpy as np
import torch
from tqdm import tqdm

from perception.category.evaluation import evaluate_categories, read_objects
from perception.category.head import (
    Calibration,
    CategoryHead,
    HeadConfig,
    fit_temperature,
    save_category_head,
)
from perception.category.views import ViewSampler, read_category_views
from perception.checkpoint import load_checkpoint
from perception.estimator import PoseEstimator
from perception.networks import RFMPoseModel
from perception.shipped import SHIPPED_CHECKPOINT
from perception.training.data import Augment, ShardStream, Split, _subsample, load_objects

__all__ = ["TrainCategoryConfig", "read_outlier_points", "run"]


@dataclass(frozen=True)
class TrainCategoryConfig:
    """Options of ``flowgrasp train-category``."""

    checkpoint: str = str(SHIPPED_CHECKPOINT)
    """Pose checkpoint whose frozen encoder feeds the head (the shipped model by default)."""
    train_dir: str = "data/train"
    """Training split directory (shard format)."""
    val_dir: str = "data/val"
    """Validation split: its fit half calibrates, its report half is scored."""
    out: str | None = None
    """Where the head goes: a pose checkpoint path (the head is written beside it), or None
    for beside ``checkpoint`` itself."""
    steps: int = 3000
    """Optimizer steps."""
    batch: int = 64
    """B: objects per step."""
    lr: float = 2e-3
    """Peak learning rate (AdamW), decayed to 0 by a cosine."""
    weight_decay: float = 1e-2
    """AdamW weight decay."""
    hidden: tuple[int, ...] = (128, 128)
    """Hidden widths of the head's MLP."""
    jitter: float = 0.001
    """Point jitter std, metres."""
    max_dropout: float = 0.3
    """Random point dropout per object, fraction in [0, max_dropout]."""
    stats_batches: int = 16
    """Stream batches the feature standardisation is estimated from."""
    shrinkage: float = 0.01
    """Shrinkage of each class covariance towards its mean variance."""
    components: int = 1
    """Gaussians per class of the OOD score (k-means clusters of its embeddings)."""
    ood_false_rejection: float = 0.02
    """Share of in-distribution validation objects the OOD threshold rejects."""
    min_confidence: float = 0.5
    """Below this calibrated confidence an object is unknown (more likely wrong than right)."""
    outliers: str | None = "data/ood_fit/outliers.npz"
    """Rendered views of fit-only out-of-category shapes for outlier exposure (``.npz`` with
    ``points_cam`` (N, P, 3) metres; ``flowgrasp train-category`` renders the file when
    it is missing), or None to train on the known categories only."""
    outlier_batch: int = 32
    """Outlier views per step (with ``outliers``)."""
    outlier_weight: float = 0.25
    """Weight of the outliers' cross-entropy to the uniform distribution in the loss."""
    views: str | None = None
    """Views of instances cut out by the pipeline's own segmenters in realistic-camera
    frames, labelled by the body each matched (``perception.category.views``; ``flowgrasp
    train-category`` renders the file when it is missing, e.g.
    ``data/category_views/views.npz``), or None (the default, the shipped head's recipe)
    for the training split's true-mask objects only."""
    view_fraction: float = 0.25
    """Share of each batch's B objects drawn from the views (with ``views``)."""
    view_calibration: float = 0.2
    """Share of the views' frames held apart from training: their views join the
    validation fit half in the temperature and the OOD thresholds."""
    seed: int = 0
    """Seed of the head's initialisation, the data order, subsamples and augmentation."""
    num_threads: int = 2
    """torch CPU threads."""
    progress: bool = True
    """Show a progress bar."""

    def __post_init__(self) -> None:
        counts = ("steps", "batch", "outlier_batch", "stats_batches", "num_threads", "components")
        bad = {name: getattr(self, name) for name in counts if getattr(self, name) < 1}
        if bad:
            raise ValueError(f"these options must be >= 1: {bad}")
        if not self.hidden or min(self.hidden) < 1:
            raise ValueError(f"hidden must be positive widths, got {self.hidden}")
        ranges = {  # name -> (low, high, low allowed, high allowed)
            "lr": (0.0, math.inf, False, False),
            "weight_decay": (0.0, math.inf, True, False),
            "outlier_weight": (0.0, math.inf, True, False),
            "jitter": (0.0, math.inf, True, False),
            "max_dropout": (0.0, 1.0, True, False),
            "view_fraction": (0.0, 1.0, True, False),
            "view_calibration": (0.0, 1.0, True, False),
            "shrinkage": (0.0, 1.0, True, False),
            "ood_false_rejection": (0.0, 1.0, False, False),
            "min_confidence": (0.0, 1.0, True, True),
        }
        for name, (lo, hi, lo_ok, hi_ok) in ranges.items():
            value = getattr(self, name)
            ok = isinstance(value, (int, float)) and (lo < value or lo_ok and value == lo)
            if not (ok and (value < hi or hi_ok and value == hi)):
                raise ValueError(f"{name} must be in [{lo:g}, {hi:g}], got {value!r}")


MIN_CLASS_FIT = 50
"""Fewest fit objects nearest to a class for it to get its own OOD threshold."""


def _features(model: RFMPoseModel, points_cam: torch.Tensor, chunk: int = 512) -> torch.Tensor:
    """(B, P, 3) metres -> (B, D) encoder features, without gradients."""
    with torch.no_grad():
        return torch.cat(
            [
                model.encoder(model.normalise(points_cam[i : i + chunk])[0])
                for i in range(0, len(points_cam), chunk)
            ]
        )


def read_outlier_points(path: str) -> np.ndarray:
    """(N, P, 3) float32 metres: the outlier views stored at ``path``."""
    try:
        with np.load(path, allow_pickle=False) as data:
            points = data["points_cam"].astype(np.float32)
    except FileNotFoundError:
        raise FileNotFoundError(
            f"outlier views not found: {path} (flowgrasp train-category renders them)"
        ) from None
    except (KeyError, ValueError, OSError) as err:
        raise ValueError(f"{path}: not an outlier-view file ({type(err).__name__}: {err})") from err
    if points.ndim != 3 or points.shape[-1] != 3 or len(points) == 0:
        raise ValueError(f"{path}: points_cam must be (N, P, 3), got {points.shape}")
    return points


def _uniform_cross_entropy(logits: torch.Tensor) -> torch.Tensor:
    """Mean over (B, K) logits of the cross-entropy from the uniform distribution."""
    return -torch.log_softmax(logits, dim=-1).mean()


def run(cfg: TrainCategoryConfig) -> dict:
    """Trains, calibrates and writes the head; returns the summary (validation figures of
    the report half under "val")."""
    start = time.perf_counter()
    torch.set_num_threads(cfg.num_threads)
    model, meta = load_checkpoint(cfg.checkpoint)
    model.requires_grad_(False)
    categories, num_points = meta.categories, meta.model.num_points
    train_split = Split.read(cfg.train_dir)
    rng = np.random.default_rng(cfg.seed)
    torch.manual_seed(cfg.seed)
    augment = Augment(jitter=cfg.jitter, max_dropout=cfg.max_dropout)
    views = apart = sampler = None
    view_batch = 0
    if cfg.views is not None:
        views = read_category_views(cfg.views)
        apart = views.held_apart(cfg.view_calibration, cfg.seed)
        # At least one training-split object a step, so the stream's order is defined.
        view_batch = min(int(round(cfg.view_fraction * cfg.batch)), cfg.batch - 1)
        if view_batch:
            sampler = ViewSampler(
                views.subset(~apart),
                categories,
                num_points=num_points,
                augment=augment,
                rng=np.random.default_rng([cfg.seed, 2]),
            )
    stream = iter(
        ShardStream(
            [train_split],
            categories=categories,
            batch_size=cfg.batch - view_batch,
            num_points=num_points,
            augment=augment,
            rng=rng,
        )
    )
    outliers = read_outlier_points(cfg.outliers) if cfg.outliers is not None else None
    # Their own stream, so the known objects' order does not depend on the outliers.
    outlier_rng = np.random.default_rng([cfg.seed, 1])
    head = CategoryHead(
        HeadConfig(model.cfg.encoder_dims[-1], tuple(cfg.hidden), cfg.components), categories
    )
    batches = [next(stream).points_cam for _ in range(cfg.stats_batches)]
    sample = _features(model, torch.cat(batches))
    head.feature_mean.copy_(sample.mean(0))
    head.feature_std.copy_(sample.std(0).clamp_min(1e-6))
    optimizer = torch.optim.AdamW(head.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    bar = tqdm(total=cfg.steps, disable=not cfg.progress, dynamic_ncols=True)
    head.train()
    for step in range(cfg.steps):
        batch = next(stream)
        for group in optimizer.param_groups:
            group["lr"] = cfg.lr * 0.5 * (1.0 + math.cos(math.pi * step / cfg.steps))
        points, labels = batch.points_cam, batch.category
        if sampler is not None:
            view_points, view_labels = sampler.sample(view_batch)
            points, labels = torch.cat([points, view_points]), torch.cat([labels, view_labels])
        loss = torch.nn.functional.cross_entropy(head(_features(model, points)), labels)
        if outliers is not None:
            pick = outliers[outlier_rng.integers(len(outliers), size=cfg.outlier_batch)]
            points = _subsample(pick, num_points, augment, outlier_rng)
            loss_out = _uniform_cross_entropy(head(_features(model, torch.from_numpy(points))))
            loss = loss + cfg.outlier_weight * loss_out
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        bar.update(1)
        if step % 50 == 0:
            bar.set_postfix(loss=f"{float(loss.detach()):.4f}")
    bar.close()
    head.eval().requires_grad_(False)
    train_s = time.perf_counter() - start

    everything = load_objects(
        train_split,
        categories=categories,
        max_objects=train_split.num_objects,
        num_points=num_points,
        rng=rng,
    )
    points, labels = everything.points_cam, everything.category
    if views is not None:
        # The training views too, so the class Gaussians know the segmenters' cut-outs.
        mine = views.subset(~apart)
        picked = _subsample(mine.points_cam, num_points, None, rng)
        points = torch.cat([points, torch.from_numpy(picked)])
        labels = torch.cat([labels, torch.from_numpy(mine.labels(categories))])
    with torch.no_grad():
        embedding = head.embed(_features(model, points))
    head.fit_gaussians(embedding, labels, shrinkage=cfg.shrinkage, seed=cfg.seed)
    del everything, embedding, points

    fit = read_objects(cfg.val_dir, half="fit")
    # The estimator's subsampling: num_points of each object's points, without replacement.
    picks = [p[rng.permutation(len(p))[:num_points]] for p in fit.points_cam]
    labels = torch.tensor([categories.index(fit.categories[c]) for c in fit.category])
    if views is not None and apart.any():
        held = views.subset(apart)
        picks += list(_subsample(held.points_cam, num_points, None, rng))
        labels = torch.cat([labels, torch.from_numpy(held.labels(categories))])
    with torch.no_grad():
        feature = _features(model, torch.from_numpy(np.stack(picks)))
        logits, (scores, nearest) = head(feature), head.ood_scores(head.embed(feature))
    temperature = fit_temperature(logits, labels)
    q = 1.0 - cfg.ood_false_rejection
    threshold = float(torch.quantile(scores.double(), q))
    # One threshold per nearest class, each at the same quantile of the fit objects that
    # class is nearest to (the global one where a class is nearest to too few).
    per_class = []
    for k in range(len(categories)):
        own = scores[nearest == k].double()
        per_class.append(float(torch.quantile(own, q)) if len(own) >= MIN_CLASS_FIT else threshold)
    head.calibration = Calibration(temperature, cfg.min_confidence, threshold, tuple(per_class))

    out = cfg.out if cfg.out is not None else cfg.checkpoint
    summary = {
        "config": asdict(cfg),
        "categories": list(categories),
        "fit_objects": len(labels),
        "outlier_views": 0 if outliers is None else len(outliers),
        "category_views": {
            "trained": 0 if views is None else int((~apart).sum()),
            "calibration": 0 if views is None else int(apart.sum()),
            "per_batch": view_batch,
        },
        "train_s": round(train_s, 1),
        "calibration": asdict(head.calibration),
    }
    estimator = PoseEstimator(model, meta, head)
    summary["val"] = evaluate_categories(estimator, cfg.val_dir, half="report", seed=cfg.seed)
    summary["elapsed_s"] = round(time.perf_counter() - start, 1)
    weights, config = save_category_head(
        out, head, model=model, pose_checkpoint=cfg.checkpoint, training=summary
    )
    summary["written"] = [str(weights), str(config)]
    return summary
