"""Training of the estimator: ``flowgrasp train --config configs/default.yaml``.

One step: B objects from the shard stream, one point feature per object, K (time, noise)
draws per object through the method's loss, plus the scale network's loss on rotations
perturbed by ~10 deg. AdamW with linear warm-up, a constant phase and a cosine decay over
the last part; an EMA of the weights is what checkpoints hold and validation uses.

Under ``torchrun --nproc_per_node N -m flowgrasp train ...`` the run is data-parallel
(:mod:`perception.training.distributed`): ``batch_objects`` stays the global batch, each
process computes the loss of its B / N rows, DistributedDataParallel averages the gradients,
and rank 0 alone validates and writes the checkpoints and the log.
"""

from __future__ import annotations

import copy
import json
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch.nn.parallel import DistributedDataParallel
from tqdm import tqdm

from perception.checkpoint import (
    CheckpointMeta,
    load_checkpoint,
    load_train_state,
    save_checkpoint,
    save_train_state,
)
from perception.device import DeviceOptions, resolve_device
from perception.estimator import PoseEstimator
from perception.methods.base import Method, ObjectiveConfig, Shard
from perception.methods.registry import get_method
from perception.networks import ModelConfig, RFMPoseModel
from perception.so3 import Exp
from perception.symmetry import Symmetry
from perception.training import distributed
from perception.training.data import (
    Augment,
    Batch,
    ShardStream,
    Split,
    load_objects,
    merge_categories,
    merge_groups,
)
from perception.training.distributed import Ranks
from perception.training.validation import validate

__all__ = ["TrainConfig", "run"]


@dataclass(frozen=True)
class TrainConfig(DeviceOptions):
    """Options of ``flowgrasp train`` (YAML in configs/ sets them, flags override)."""

    train_dirs: tuple[str, ...] = ("data/train",)
    """Training split directories (shard format); their categories are merged."""
    val_dir: str | None = "data/val"
    """Validation split directory, or None to skip validation."""
    out_dir: str = "runs/default"
    """Run directory: checkpoint (model.safetensors + config.json), train state, log.jsonl."""
    method: str = "rfm"
    """Generative method (perception.methods.registry.METHODS): 'rfm', or the baselines
    'euclid_fm' and 'score_diffusion'."""
    steps: int = 15000
    """Optimizer steps."""
    batch_objects: int = 64
    """B: objects per step (the global batch of a run on several processes, which each
    take B / processes of them)."""
    draws: int = 16
    """K: (time, noise) draws per object, sharing the object's point feature."""
    num_points: int = 512
    """Points per object fed to the encoder."""
    lr: float = 1e-3
    """Peak learning rate (AdamW)."""
    weight_decay: float = 1e-4
    """AdamW weight decay."""
    warmup_steps: int = 500
    """Linear warm-up from 0 to ``lr``."""
    decay_fraction: float = 0.3
    """Cosine decay to 0 over this last fraction of the steps (constant before)."""
    ema_decay: float = 0.999
    """EMA of the weights (ramped up over the first steps so short runs are usable)."""
    grad_clip: float = 1.0
    """Gradient-norm clip."""
    ot_pairing: bool = True
    """Symmetry-aware OT pairing of the targets (off for the ablation)."""
    late_bias: float = 0.0
    """Training-time density proportional to s**late_bias (0: uniform)."""
    translation_weight: float = 1.0
    """lambda, the translation term's weight."""
    scale_weight: float = 1.0
    """Weight of the scale network's loss (squared log-extent error)."""
    scale_rotation_noise_deg: float = 10.0
    """RMS angle of the noise on the ground-truth rotation fed to the scale network."""
    jitter: float = 0.001
    """Point jitter std, metres."""
    max_dropout: float = 0.3
    """Random point dropout per object, fraction in [0, max_dropout]."""
    encoder_dims: tuple[int, ...] = (64, 128, 256)
    """PointNet widths."""
    field_hidden: int = 512
    """Velocity-field width."""
    field_layers: int = 3
    """Velocity-field hidden layers."""
    metric_scale: float = 0.1
    """Input normalisation: metres per normalised unit."""
    prior_sigma: float = 1.0
    """Translation prior std, normalised units."""
    seed: int = 0
    """Seed of the model's initialisation, the data order and the draws."""
    num_threads: int = 2
    """torch CPU threads (of each process, on several)."""
    val_interval: int = 2000
    """Steps between validations (and at the end)."""
    val_objects: int = 96
    """Objects of the validation split used."""
    checkpoint_interval: int = 1000
    """Steps between checkpoints (and at the end)."""
    log_interval: int = 50
    """Steps between lines of log.jsonl."""
    resume: bool = False
    """Continue from out_dir's train state if there is one."""
    progress: bool = True
    """Show a progress bar."""

    def __post_init__(self) -> None:
        # A count below 1 would end "successfully" with no step run and no checkpoint; a
        # negative rate or a decay of 1 would train on garbage without any error.
        get_method(self.method)
        counts = (
            "steps", "batch_objects", "draws", "num_points", "field_hidden", "field_layers",
            "num_threads", "val_interval", "val_objects", "checkpoint_interval", "log_interval",
        )  # fmt: skip
        bad = {name: getattr(self, name) for name in counts if getattr(self, name) < 1}
        if bad:
            raise ValueError(f"these options must be >= 1: {bad}")
        if not self.train_dirs:
            raise ValueError("train_dirs needs at least one split directory")
        if not self.encoder_dims or min(self.encoder_dims) < 1:
            raise ValueError(f"encoder_dims must be positive widths, got {self.encoder_dims}")
        if self.warmup_steps < 0:
            raise ValueError(f"warmup_steps must be >= 0, got {self.warmup_steps}")
        # name -> (lowest, highest, whether lowest is allowed, whether highest is allowed)
        ranges = {
            "lr": (0.0, math.inf, False, False),
            "grad_clip": (0.0, math.inf, False, False),
            "metric_scale": (0.0, math.inf, False, False),
            "prior_sigma": (0.0, math.inf, False, False),
            "weight_decay": (0.0, math.inf, True, False),
            "translation_weight": (0.0, math.inf, True, False),
            "scale_weight": (0.0, math.inf, True, False),
            "scale_rotation_noise_deg": (0.0, 180.0, True, True),
            "jitter": (0.0, math.inf, True, False),
            "decay_fraction": (0.0, 1.0, True, True),
            "ema_decay": (0.0, 1.0, True, False),
            "max_dropout": (0.0, 1.0, True, False),
        }
        for name, (low, high, low_ok, high_ok) in ranges.items():
            value = getattr(self, name)
            above = value >= low if low_ok else value > low
            below = value <= high if high_ok else value < high
            if not (above and below):  # NaN fails both
                interval = f"{'[' if low_ok else '('}{low:g}, {high:g}{']' if high_ok else ')'}"
                raise ValueError(f"{name} must be in {interval}, got {value}")
        if not math.isfinite(self.late_bias) or self.late_bias <= -1:
            raise ValueError(
                f"late_bias must be > -1 (s**late_bias must integrate), got {self.late_bias}"
            )


def _lr_factor(step: int, cfg: TrainConfig) -> float:
    if step < cfg.warmup_steps:
        return (step + 1) / cfg.warmup_steps
    decay_start = int(cfg.steps * (1.0 - cfg.decay_fraction))
    if step < decay_start:
        return 1.0
    progress = (step - decay_start) / max(1, cfg.steps - decay_start)
    return 0.5 * (1.0 + math.cos(math.pi * min(progress, 1.0)))


def _ema_update(ema: torch.nn.Module, model: torch.nn.Module, step: int, decay: float) -> None:
    # The ramp (1 + n) / (10 + n) keeps the average from clinging to the initial weights.
    d = min(decay, (1.0 + step) / (10.0 + step))
    with torch.no_grad():
        for p_ema, p in zip(ema.parameters(), model.parameters()):
            p_ema.lerp_(p, 1.0 - d)


def _scale_loss(
    model: RFMPoseModel,
    cond: torch.Tensor,
    batch: Batch,
    rows: slice,
    symmetries: Sequence[Symmetry],
    cfg: TrainConfig,
    rng: np.random.Generator,
    generator: torch.Generator,
) -> torch.Tensor:
    """Squared log-extent error on a random symmetric equivalent (of the object's own group,
    ``symmetries`` indexed by ``batch.symmetry``) of the noisy GT rotation, so that the
    scale network never depends on which equivalent it is shown. Every element of an
    object's group maps its bbox onto itself, so the target extents stay valid.

    ``batch``: the global batch (on the CPU), whose ``rows`` ``cond`` holds; the draws are
    made for all of it, as one process makes them, and this process's rows kept."""
    g = np.stack([symmetries[int(i)].sample(1, rng)[0] for i in batch.symmetry])[rows]
    R = batch.R_cam_obj[rows] @ torch.from_numpy(g).float()
    sigma = math.radians(cfg.scale_rotation_noise_deg) / math.sqrt(3.0)
    noise = torch.randn(batch.R_cam_obj.shape[:-2] + (3,), generator=generator)[rows]
    R_noisy = (R @ Exp(sigma * noise)).to(cond.device)
    target = torch.log(batch.size[rows] / model.cfg.metric_scale).to(cond.device)
    return ((model.scale(cond, R_noisy) - target) ** 2).sum(-1).mean()


class _Objective(torch.nn.Module):
    """A step's losses as the forward of a module holding the model, so that
    DistributedDataParallel (which all-reduces the gradients of what its forward ran) can
    wrap it. Takes the global batch and computes this process's rows of it."""

    def __init__(
        self,
        model: RFMPoseModel,
        *,
        method: Method,
        objective: ObjectiveConfig,
        groups: Sequence[Symmetry],
        cfg: TrainConfig,
        rng: np.random.Generator,
        generator: torch.Generator,
        ranks: Ranks | None,
        device: torch.device,
    ) -> None:
        super().__init__()
        self.model, self.method, self.objective, self.groups = model, method, objective, groups
        self.cfg, self.rng, self.generator, self.device = cfg, rng, generator, device
        self.rows = slice(None) if ranks is None else ranks.rows(cfg.batch_objects)
        self.shard: Shard | None = None if ranks is None else (ranks.rank, ranks.world)

    def forward(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor, dict[str, float]]:
        """-> (the method's loss, the scale network's loss, the method's logged parts)."""
        model, rows = self.model, self.rows
        points, centroid = model.normalise(batch.points_cam[rows].to(self.device))
        cond = model.condition(points, batch.category[rows].to(self.device))
        t1 = model.from_camera(batch.t_cam_obj[rows].to(self.device), centroid)
        loss, parts = self.method.loss(
            model,
            cond,
            batch.R_cam_obj[rows].to(self.device),
            t1,
            batch.symmetry[rows].to(self.device),
            symmetries=self.groups,
            config=self.objective,
            generator=self.generator,
            shard=self.shard,
        )
        scale = _scale_loss(
            model, cond, batch, rows, self.groups, self.cfg, self.rng, self.generator
        )
        return loss, scale, parts


def run(cfg: TrainConfig) -> dict:
    """Trains, validates and checkpoints; returns the training summary. Started by torchrun
    (``WORLD_SIZE`` in the environment), this process is one rank of a data-parallel run."""
    ranks = distributed.from_environment(cfg.batch_objects)
    device = resolve_device(cfg.device, local_rank=None if ranks is None else ranks.local_rank)
    torch.set_num_threads(cfg.num_threads)
    if ranks is None:
        return _train(cfg, None, device)
    distributed.start(ranks, device)
    try:
        summary = _train(cfg, ranks, device)
    except BaseException:
        distributed.stop(wait=False)
        raise
    distributed.stop()
    return summary


def _train(cfg: TrainConfig, ranks: Ranks | None, device: torch.device) -> dict:
    lead = ranks is None or ranks.rank == 0  # the one process that writes and validates
    out_dir = Path(cfg.out_dir)
    if lead:
        out_dir.mkdir(parents=True, exist_ok=True)
    splits = [Split.read(d) for d in cfg.train_dirs]
    categories, symmetries = merge_categories(splits)
    method = get_method(cfg.method)
    model_cfg = ModelConfig(
        num_categories=len(categories),
        num_points=cfg.num_points,
        encoder_dims=tuple(cfg.encoder_dims),
        field_hidden=cfg.field_hidden,
        field_layers=cfg.field_layers,
        metric_scale=cfg.metric_scale,
        prior_sigma=cfg.prior_sigma,
        output_dims=method.output_dims,
    )
    torch.manual_seed(cfg.seed)
    model = RFMPoseModel(model_cfg).to(device)
    ema = copy.deepcopy(model).requires_grad_(False)
    optimizer = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    step, elapsed = 0, 0.0
    # Every rank resumes from the same files, so they all start from the same weights.
    if cfg.resume and (out_dir / "train_state.json").is_file():
        state = load_train_state(out_dir, model=model, optimizer=optimizer)
        ema.load_state_dict(load_checkpoint(out_dir)[0].state_dict())
        step, elapsed = int(state["step"]), float(state["elapsed_s"])
    # One set of generators for the run, the same on every rank: each rank draws for the
    # whole global batch and keeps its rows, so every rank's generators stay in step.
    rng = np.random.default_rng([cfg.seed, step])
    generator = torch.Generator().manual_seed(cfg.seed * 1_000_003 + step)
    val_split = Split.read(cfg.val_dir) if cfg.val_dir is not None else None
    # The objects' own groups (a box whose short sides tie pairs with its 8 equivalents).
    groups = merge_groups(
        splits + ([val_split] if val_split is not None else []), categories, symmetries
    )
    objective = ObjectiveConfig(
        draws=cfg.draws,
        ot_pairing=cfg.ot_pairing,
        late_bias=cfg.late_bias,
        translation_weight=cfg.translation_weight,
    )
    stream = iter(
        ShardStream(
            splits,
            categories=categories,
            batch_size=cfg.batch_objects,
            num_points=cfg.num_points,
            augment=Augment(jitter=cfg.jitter, max_dropout=cfg.max_dropout),
            rng=rng,
            groups=groups,
        )
    )
    val_batch = None
    if val_split is not None and lead:
        val_batch = load_objects(
            val_split,
            categories=categories,
            max_objects=cfg.val_objects,
            num_points=cfg.num_points,
            rng=np.random.default_rng(cfg.seed),
            groups=groups,
        )
    summary: dict = {"config": asdict(cfg), "categories": list(categories)}
    if ranks is not None:
        summary["processes"] = ranks.world
    objective_module = _Objective(
        model,
        method=method,
        objective=objective,
        groups=groups,
        cfg=cfg,
        rng=rng,
        generator=generator,
        ranks=ranks,
        device=device,
    )
    step_losses: torch.nn.Module = objective_module
    if ranks is not None:
        ids = [device.index] if device.type == "cuda" else None
        step_losses = DistributedDataParallel(objective_module, device_ids=ids)

    def meta() -> CheckpointMeta:
        training = {**summary, "steps": step, "elapsed_s": round(elapsed, 1)}
        return CheckpointMeta(cfg.method, model_cfg, categories, symmetries, training)

    def checkpoint() -> None:
        save_checkpoint(out_dir, model=ema, meta=meta())
        save_train_state(
            out_dir, model=model, optimizer=optimizer, state={"step": step, "elapsed_s": elapsed}
        )

    # A fresh run starts a fresh log; a resumed one continues it.
    log = (out_dir / "log.jsonl").open("a" if step > 0 else "w") if lead else None
    show = cfg.progress and lead
    bar = tqdm(total=cfg.steps, initial=step, disable=not show, dynamic_ncols=True)
    running: dict[str, float] = {}
    model.train()
    while step < cfg.steps:
        tick = time.perf_counter()
        batch = next(stream)  # the global batch: the same on every rank
        for group in optimizer.param_groups:
            group["lr"] = cfg.lr * _lr_factor(step, cfg)
        loss, scale, parts = step_losses(batch)
        total = loss + cfg.scale_weight * scale
        optimizer.zero_grad(set_to_none=True)
        total.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
        optimizer.step()
        _ema_update(ema, model, step, cfg.ema_decay)
        step += 1
        elapsed += time.perf_counter() - tick
        parts = {"loss": float(loss.detach()), **parts, "scale": float(scale.detach())}
        for key, value in parts.items():
            running[key] = running.get(key, 0.0) + value
        bar.update(1)
        if step % cfg.log_interval == 0 or step == cfg.steps:
            count = cfg.log_interval if step % cfg.log_interval == 0 else step % cfg.log_interval
            means = {k: v / count for k, v in running.items()}
            if ranks is not None:
                means = distributed.mean_over_ranks(means, device)
            running = {}
            record = {"step": step, "lr": optimizer.param_groups[0]["lr"], "time_s": elapsed}
            if log is not None:
                log.write(json.dumps({**record, **means}) + "\n")
                log.flush()
            bar.set_postfix(loss=f"{means['loss']:.3f}", rot=f"{means['rot']:.3f}")
        if not lead:
            continue
        if val_batch is not None and (step % cfg.val_interval == 0 or step == cfg.steps):
            metrics = validate(PoseEstimator(ema, meta()), val_batch, groups=groups)
            summary["val"] = {"step": step, **metrics}
            log.write(json.dumps({"step": step, "val": metrics}) + "\n")
            log.flush()
            bar.write(
                f"step {step}: 5deg2cm {metrics['5deg2cm']:.1f}  10deg5cm "
                f"{metrics['10deg5cm']:.1f}  median rot {metrics['rot_err_deg_median']:.1f} deg"
            )
        if step % cfg.checkpoint_interval == 0 or step == cfg.steps:
            checkpoint()
    bar.close()
    if log is not None:
        log.close()
    summary.update(steps=step, elapsed_s=round(elapsed, 1))
    return summary
