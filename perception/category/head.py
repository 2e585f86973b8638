"""Category prediction: a small head on the pose model's frozen point encoder.

The pose model's PointNet feature of the normalised points, (B, D) with D = 256, feeds an
MLP (``CategoryHead``). Its logits divided by a temperature give calibrated probabilities
over the known categories. Its last hidden layer, (B, H), gives the out-of-distribution
(OOD) score: the smallest over classes of the Gaussian negative log-density
``(e - mu_k)^T S_k^-1 (e - mu_k) + log det S_k`` (per-class Mahalanobis with a log-det
term), the Gaussians fitted on the training split. An object is ``UNKNOWN`` when its
calibrated confidence is below ``min_confidence`` or its OOD score above ``max_ood_score``.

Both thresholds, and the temperature, come from in-distribution validation objects only
(``perception.category.train``): no out-of-category shape is used to fit anything, so
rejection rates measured on any OOD family are not fitted to that family. The kind of score
was chosen once, before the shipped head was trained, among max-softmax, energy and
Mahalanobis variants (tied or per-class covariance, on the encoder feature or this layer),
by looking at development-seed renders of two families only (torus, L-bracket); the other
families (``envs.ood_shapes``) played no part in any choice.

Storage beside the pose checkpoint (``category_head_paths``): ``NAME.category.safetensors``
(weights, feature standardisation, class Gaussians) + ``NAME.category.json`` (config,
categories, calibration, the SHA-256 of the pose checkpoint it was fitted on and of that
checkpoint's encoder weights); for a run directory, ``category.safetensors`` +
``category.json`` in it. A head never loads against another encoder.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
from safetensors.torch import save_file
from torch import nn

from perception.checkpoint import _atomic, _load_into, _read_json, _read_tensors, checkpoint_paths
from perception.networks import RFMPoseModel

__all__ = [
    "UNKNOWN",
    "Calibration",
    "CategoryHead",
    "CategoryPrediction",
    "HeadConfig",
    "category_head_paths",
    "checkpoint_sha256",
    "encoder_sha256",
    "fit_temperature",
    "load_category_head",
    "save_category_head",
]

UNKNOWN = "unknown"
"""The category of an object the head does not recognise."""
FORMAT_VERSION = 1


@dataclass(frozen=True)
class CategoryPrediction:
    """The category of one object."""

    category: str
    """The most probable known category, or ``UNKNOWN`` when rejected (``known`` False)."""
    confidence: float
    """Calibrated probability of the most probable known category, in (0, 1]."""
    probabilities: dict[str, float]
    """Calibrated probability of every known category (they sum to 1)."""
    ood_score: float
    """Out-of-distribution score: twice the smallest class Gaussian negative log-density of
    the embedding, up to a constant (dimensionless); higher = stranger."""
    known: bool
    """False when the confidence is under the head's threshold or the score above its."""
    ood_rejected: bool = False
    """The score is beyond the threshold of its nearest class (one reason ``known`` may be
    False; the confidence is the other)."""


@dataclass(frozen=True)
class HeadConfig:
    """Architecture of :class:`CategoryHead`; stored in the head's JSON."""

    feature_dim: int = 256
    """D: size of the pose encoder's feature (its last width)."""
    hidden: tuple[int, ...] = (128, 128)
    """Widths of the MLP's hidden layers (SiLU); the last is the OOD score's embedding H."""
    components: int = 1
    """Gaussians per class for the OOD score (C): a family of several styles (boxes from
    cereal-flat to cubes) is several clusters, which one Gaussian models poorly."""


@dataclass(frozen=True)
class Calibration:
    """How logits and scores become a decision; fitted on validation objects."""

    temperature: float = 1.0
    """Logits are divided by it before the softmax (> 0)."""
    min_confidence: float = 0.5
    """Below this calibrated confidence the object is unknown."""
    max_ood_score: float = math.inf
    """Above this OOD score the object is unknown (where ``class_max_ood_score`` is None)."""
    class_max_ood_score: tuple[float, ...] | None = None
    """Per category, in the head's order: above this score the object whose nearest class
    Gaussian is that category's is unknown. A broad class (boxes of every proportion) has a
    larger covariance and so larger scores for its own members: one threshold for all
    rejected them far more often than the rest; one per class rejects the same share of
    each."""

    def __post_init__(self) -> None:
        if self.class_max_ood_score is not None:
            object.__setattr__(
                self, "class_max_ood_score", tuple(float(v) for v in self.class_max_ood_score)
            )

    def threshold(self, nearest: int) -> float:
        """The OOD threshold for an object whose nearest class Gaussian is ``nearest``."""
        if self.class_max_ood_score is None:
            return self.max_ood_score
        return self.class_max_ood_score[nearest]


class CategoryHead(nn.Module):
    """MLP on the frozen encoder feature, (B, D) -> logits (B, K), with class Gaussians on
    its last hidden layer for the OOD score. K = len(categories)."""

    def __init__(
        self,
        cfg: HeadConfig,
        categories: Sequence[str],
        calibration: Calibration | None = None,
    ) -> None:
        super().__init__()
        if not categories or len(set(categories)) != len(categories) or UNKNOWN in categories:
            raise ValueError(f"categories must be distinct names besides {UNKNOWN!r}")
        self.cfg, self.categories = cfg, tuple(categories)
        self.calibration = calibration or Calibration()
        layers: list[nn.Module] = []
        for d_in, d_out in zip((cfg.feature_dim, *cfg.hidden[:-1]), cfg.hidden):
            layers += [nn.Linear(d_in, d_out), nn.SiLU()]
        self.hidden = nn.Sequential(*layers)
        self.out = nn.Linear(cfg.hidden[-1], len(categories))
        K, D, H = len(categories) * cfg.components, cfg.feature_dim, cfg.hidden[-1]
        # Standardising the feature lets one learning rate suit channels of any range.
        self.register_buffer("feature_mean", torch.zeros(D))
        self.register_buffer("feature_std", torch.ones(D))
        # Row k * components + c is component c of class k.
        self.register_buffer("class_mean", torch.zeros(K, H))
        self.register_buffer("class_precision", torch.eye(H).repeat(K, 1, 1))
        self.register_buffer("class_logdet", torch.zeros(K))

    def embed(self, feature: torch.Tensor) -> torch.Tensor:
        """Encoder feature (B, D) -> last hidden layer (B, H)."""
        return self.hidden((feature - self.feature_mean) / self.feature_std)

    def forward(self, feature: torch.Tensor) -> torch.Tensor:
        """Encoder feature (B, D) -> uncalibrated logits (B, K)."""
        return self.out(self.embed(feature))

    def ood_score(self, embedding: torch.Tensor) -> torch.Tensor:
        """Last hidden layer (B, H) -> (B,) min over classes of the Gaussian NLL (x2)."""
        return self.ood_scores(embedding)[0]

    def ood_scores(self, embedding: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Last hidden layer (B, H) -> ((B,) min over classes of the Gaussian NLL (x2),
        (B,) index of that nearest class)."""
        diff = embedding[:, None, :] - self.class_mean  # (B, K C, H)
        mahalanobis = torch.einsum("bkh,khg,bkg->bk", diff, self.class_precision, diff)
        score, nearest = (mahalanobis + self.class_logdet).min(dim=-1)
        return score, nearest // self.cfg.components

    def fit_gaussians(
        self, embedding: torch.Tensor, labels: torch.Tensor, *, shrinkage: float, seed: int = 0
    ) -> None:
        """Class means and covariances of (B, H) embeddings with labels (B,); each covariance
        shrunk towards its mean variance by ``shrinkage`` in [0, 1) so it inverts stably.
        With ``components`` > 1, each class's embeddings are split by k-means (seeded) and
        each cluster gets its own Gaussian."""
        H, C = embedding.shape[-1], self.cfg.components
        generator = torch.Generator().manual_seed(seed)
        for k in range(len(self.categories)):
            e = embedding[labels == k].double()
            if len(e) < 2 * C:
                raise ValueError(f"category {self.categories[k]!r} has {len(e)} objects to fit")
            assign = _kmeans(e, C, generator) if C > 1 else torch.zeros(len(e), dtype=torch.long)
            for c in range(C):
                part = e[assign == c]
                if len(part) < 2:  # an emptied cluster falls back to the whole class
                    part = e
                mean = part.mean(0)
                cov = (part - mean).T @ (part - mean) / (len(part) - 1)
                cov = (1 - shrinkage) * cov + shrinkage * cov.trace() / H * torch.eye(H).double()
                row = k * C + c
                self.class_mean[row] = mean.float()
                self.class_precision[row] = torch.linalg.inv(cov).float()
                self.class_logdet[row] = torch.logdet(cov).float()

    @torch.no_grad()
    def predict(self, feature: torch.Tensor) -> list[CategoryPrediction]:
        """Encoder features (B, D) -> B calibrated decisions."""
        embedding = self.embed(feature)
        cal = self.calibration
        probs = torch.softmax(self.out(embedding).double() / cal.temperature, dim=-1)
        scores, nearest = self.ood_scores(embedding)
        out = []
        for p, score, k in zip(probs.tolist(), scores.double().tolist(), nearest.tolist()):
            best = max(range(len(p)), key=p.__getitem__)
            strange = score > cal.threshold(k)
            known = p[best] >= cal.min_confidence and not strange
            out.append(
                CategoryPrediction(
                    category=self.categories[best] if known else UNKNOWN,
                    confidence=p[best],
                    probabilities=dict(zip(self.categories, p)),
                    ood_score=score,
                    known=known,
                    ood_rejected=strange,
                )
            )
        return out


def _kmeans(x: torch.Tensor, k: int, generator: torch.Generator, iterations: int = 25):
    """(N,) cluster index of each row of ``x`` (N, H) under k-means, seeded (k-means++
    initialisation)."""
    centres = x[torch.randint(len(x), (1,), generator=generator)]
    for _ in range(1, k):
        d2 = torch.cdist(x, centres).min(dim=1).values ** 2
        centres = torch.cat([centres, x[torch.multinomial(d2 / d2.sum(), 1, generator=generator)]])
    for _ in range(iterations):
        assign = torch.cdist(x, centres).argmin(dim=1)
        for c in range(k):
            if (assign == c).any():
                centres[c] = x[assign == c].mean(0)
    return torch.cdist(x, centres).argmin(dim=1)


def fit_temperature(logits: torch.Tensor, labels: torch.Tensor) -> float:
    """The T > 0 minimising the NLL of softmax(logits / T) for (B, K) logits, (B,) labels.

    The NLL is convex in 1 / T, hence unimodal in log T: a golden-section search over
    T in [e^-4, e^4] finds it to ~1e-6 relative precision, deterministically.
    """
    logits, labels = logits.double(), labels.long()

    def nll(log_t: float) -> float:
        scaled = logits / math.exp(log_t)
        return float(torch.nn.functional.cross_entropy(scaled, labels))

    lo, hi = -4.0, 4.0
    ratio = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = hi - ratio * (hi - lo), lo + ratio * (hi - lo)
    fa, fb = nll(a), nll(b)
    for _ in range(60):
        if fa <= fb:
            hi, b, fb = b, a, fa
            a = hi - ratio * (hi - lo)
            fa = nll(a)
        else:
            lo, a, fa = a, b, fb
            b = lo + ratio * (hi - lo)
            fb = nll(b)
    return math.exp(0.5 * (lo + hi))


# -- storage -------------------------------------------------------------------------------
def category_head_paths(checkpoint: str | Path) -> tuple[Path, Path]:
    """(weights, config) of the category head beside a pose checkpoint: NAME.category.* for
    a NAME.safetensors / NAME.json pair, category.* inside a run directory."""
    weights, _ = checkpoint_paths(checkpoint)
    if Path(checkpoint).suffix in (".safetensors", ".json"):
        stem = weights.with_suffix("")
        return stem.with_name(stem.name + ".category.safetensors"), stem.with_name(
            stem.name + ".category.json"
        )
    return weights.parent / "category.safetensors", weights.parent / "category.json"


def checkpoint_sha256(checkpoint: str | Path) -> str:
    """Content hash of a pose checkpoint's weights and config files, each prefixed by its
    length (the definition the evaluations' fingerprints use)."""
    digest = hashlib.sha256()
    for path in checkpoint_paths(checkpoint):
        data = Path(path).read_bytes()
        digest.update(len(data).to_bytes(8, "little"))
        digest.update(data)
    return digest.hexdigest()


def encoder_sha256(model: RFMPoseModel) -> str:
    """Hash of the encoder's weights (names, shapes and float32 bytes): what the head's
    feature depends on, whatever the rest of the checkpoint holds."""
    digest = hashlib.sha256()
    for name, tensor in sorted(model.encoder.state_dict().items()):
        digest.update(f"{name}:{tuple(tensor.shape)}".encode())
        digest.update(tensor.detach().float().contiguous().numpy().tobytes())
    return digest.hexdigest()


@dataclass(frozen=True)
class _Stored:
    """The JSON beside a head's weights."""

    head: dict
    categories: list[str]
    calibration: dict
    encoder_sha256: str
    pose_checkpoint_sha256: str
    training: dict = field(default_factory=dict)


def save_category_head(
    path: str | Path,
    head: CategoryHead,
    *,
    model: RFMPoseModel,
    pose_checkpoint: str | Path,
    training: dict | None = None,
) -> tuple[Path, Path]:
    """Write ``head`` as the category head of ``pose_checkpoint`` (whose ``model`` it was
    fitted on) at ``path`` (a pose checkpoint: beside it; see ``category_head_paths``)."""
    weights, config = category_head_paths(path)
    weights.parent.mkdir(parents=True, exist_ok=True)
    stored = _Stored(
        head=asdict(head.cfg),
        categories=list(head.categories),
        calibration=asdict(head.calibration),
        encoder_sha256=encoder_sha256(model),
        pose_checkpoint_sha256=checkpoint_sha256(pose_checkpoint),
        training=training or {},
    )
    tensors = {k: v.detach().contiguous() for k, v in head.state_dict().items()}
    _atomic(weights, lambda p: save_file(tensors, str(p), metadata={"format": "flowgrasp"}))
    text = json.dumps({"format_version": FORMAT_VERSION, **asdict(stored)}, indent=2)
    _atomic(config, lambda p: p.write_text(text + "\n"))
    return weights, config


def load_category_head(checkpoint: str | Path, model: RFMPoseModel) -> CategoryHead:
    """The category head stored beside ``checkpoint``, checked against ``model``'s encoder.

    Raises FileNotFoundError for missing files, ValueError naming the file for a malformed
    config or weights, and ValueError when the head was fitted on another encoder.
    """
    weights, config = category_head_paths(checkpoint)
    for p in (weights, config):
        if not p.is_file():
            raise FileNotFoundError(f"category head file not found: {p}")
    try:
        d = _read_json(config)
        if d.pop("format_version", None) != FORMAT_VERSION:
            raise ValueError("unsupported category head format_version")
        stored = _Stored(**d)
        cfg = HeadConfig(**{**stored.head, "hidden": tuple(stored.head["hidden"])})
        calibration = Calibration(**stored.calibration)
        per_class = calibration.class_max_ood_score
        if per_class is not None and len(per_class) != len(stored.categories):
            raise ValueError(
                f"class_max_ood_score has {len(per_class)} entries for "
                f"{len(stored.categories)} categories"
            )
        if not calibration.temperature > 0 or not 0 <= calibration.min_confidence <= 1:
            raise ValueError(f"bad calibration {stored.calibration}")
        head = CategoryHead(cfg, stored.categories, calibration)
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{config}: malformed category head config: {err}") from err
    if stored.encoder_sha256 != encoder_sha256(model):
        raise ValueError(
            f"{config}: this category head was fitted on another pose encoder (checkpoint "
            f"sha256 {stored.pose_checkpoint_sha256[:12]}); retrain it for this checkpoint "
            "(flowgrasp train-category --checkpoint ...) or remove its files"
        )
    _load_into(head, _read_tensors(weights), weights)
    return head.eval().requires_grad_(False)
