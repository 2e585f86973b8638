"""A learned vote for each object pixel: where the centre of its object's visible points is.

The object-level counterpart of ``perception.frames.boundary``'s contour band (UOIS-style): from
colour and depth a small network predicts, for each pixel of a candidate region, the 3D
offset from the pixel's point to the mean of the visible points of the object it shows
(``flowgrasp train-centres``). A pixel's *vote* is its point plus that offset. Pixels of
one object vote for one place, whatever part of it they show (a mug's inside and outside,
its handle); two objects in contact, of one colour or not, vote for two places at least
their half-widths apart. ``segmentation.segment`` with ``grouping='votes'`` takes the
creases' groups (``perception.frames.creases``) and then splits a group whose votes gather in two
places and merges neighbouring groups whose votes meet (``refine``).

The network sees the boundary network's input (``boundary.features``: colour, normals,
relative depth, valid depth) on a half-resolution crop; dilated 3 x 3 convolutions with a
wider receptive field than the boundary network's (an object's centre lies up to its
half-width away), 3 output channels: the offset in decimetres.
Camera frame: OpenCV (x right, y down, z forward), metres.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from safetensors.torch import load_file, save_file
from torch import nn

from perception.frames.boundary import CHANNELS, STRIDE, BoundaryFrames, _window, features
from perception.shipped import ASSETS

__all__ = [
    "DILATIONS",
    "SHIPPED_CENTRES",
    "CentreModel",
    "CentreNet",
    "TrainCentresConfig",
    "refine",
    "targets",
    "train",
]

SHIPPED_CENTRES = ASSETS / "centres.safetensors"
"""The shipped centre-vote network's weights (``centres.json`` beside them: its settings
and training summary)."""
DILATIONS = (1, 2, 4, 8, 16, 8, 4, 2, 1)
"""The dilations of the network's 3 x 3 convolutions (receptive field 93 half-resolution
pixels)."""
SCALE = 10.0
"""The network's offsets are in metres times this (decimetres)."""


def targets(truth: np.ndarray, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The (3, H, W) float32 target offsets (decimetres, from each pixel's point to its
    object's mean visible point) of a half-resolution crop ((H, W) int truth, 0: no object;
    (H, W, 3) points, z = 0: no depth) and the (H, W) bool pixels the loss counts (objects'
    pixels with depth)."""
    if truth.shape != xyz.shape[:2] or xyz.shape[-1:] != (3,):
        raise ValueError(f"truth {truth.shape} and points {xyz.shape} do not match")
    counted = (truth > 0) & (xyz[..., 2] > 0)
    offset = np.zeros(truth.shape + (3,), np.float32)
    if counted.any():
        ids = truth[counted].astype(np.int64)
        pts = xyz[counted].astype(np.float64)
        n = np.bincount(ids)
        sums = np.stack([np.bincount(ids, pts[:, k], minlength=len(n)) for k in range(3)], 1)
        centre = sums / np.maximum(n, 1)[:, None]
        offset[counted] = (centre[ids] - pts) * SCALE
    return offset.transpose(2, 0, 1).copy(), counted


class CentreNet(nn.Module):
    """(B, 8, H, W) features -> (B, 3, H, W) offsets to the object's centre, decimetres."""

    def __init__(self, width: int = 16, dilations: tuple[int, ...] = DILATIONS):
        super().__init__()
        layers: list[nn.Module] = []
        c = CHANNELS
        for d in dilations:
            layers += [nn.Conv2d(c, width, 3, padding=d, dilation=d), nn.ReLU(inplace=True)]
            c = width
        layers.append(nn.Conv2d(c, 3, 1))
        self.body = nn.Sequential(*layers)
        self.width, self.dilations = width, tuple(dilations)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(x)


@dataclass(frozen=True)
class TrainCentresConfig:
    """``flowgrasp train-centres``'s settings (the CPU recipe of the shipped network)."""

    frames_path: str = "data/boundary/frames.npz"
    """The rendered frames (the boundary network's: ``flowgrasp train-boundary`` renders
    them when missing)."""
    frames: int = 1200
    """Frames to render when they are missing."""
    out: str = str(SHIPPED_CENTRES)
    """Where the weights go (``.json`` beside them)."""
    steps: int = 5000
    batch: int = 8
    crop: int = 80
    """Training crops, half-resolution pixels square."""
    lr: float = 3e-3
    width: int = 16
    validation: float = 0.1
    """Share of the frames held back to report the votes' error."""
    seed: int = 0
    threads: int = 1

    def __post_init__(self) -> None:
        if self.steps < 1 or self.batch < 1 or self.crop < 16 or self.frames < 2:
            raise ValueError("steps, batch >= 1, crop >= 16 and frames >= 2 are required")
        if not 0.0 < self.validation < 1.0:
            raise ValueError(f"validation must be in (0, 1), got {self.validation}")
        if self.width < 1 or self.threads < 1:
            raise ValueError("width and threads must be >= 1")
        if Path(self.out).is_dir():
            raise ValueError(f"--out {self.out} is a directory; name the weights file")


class CentreModel:
    """The trained network at run time: each candidate pixel's ``votes``."""

    def __init__(self, net: CentreNet, meta: dict | None = None) -> None:
        self.net = net.eval()
        self.meta = meta or {}

    @classmethod
    def load(cls, path: str | Path = SHIPPED_CENTRES) -> CentreModel:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(
                f"no centre-vote network at {path}: train one with `flowgrasp train-centres`"
            )
        meta_path = path.with_suffix(".json")
        meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
        net = CentreNet(
            width=int(meta.get("width", 16)), dilations=tuple(meta.get("dilations", DILATIONS))
        )
        net.load_state_dict(load_file(str(path)))
        return cls(net, meta)

    @torch.no_grad()
    def votes(self, color: np.ndarray, xyz: np.ndarray, region: np.ndarray) -> np.ndarray:
        """(H, W, 3) float32 votes (each pixel's point plus its predicted offset to its
        object's centre, metres) of a full frame ((H, W, 3) uint8 colour, (H, W, 3) points)
        around ``region`` ((H, W) bool, the candidates); the point itself elsewhere."""
        h, w = region.shape
        if color.shape != (h, w, 3) or xyz.shape != (h, w, 3):
            raise ValueError(
                f"colour {color.shape}, points {xyz.shape} and region {region.shape} differ"
            )
        out = xyz.astype(np.float32, copy=True)
        window = _window(region)
        if window is None:
            return out
        c = color[window][::STRIDE, ::STRIDE]
        x = xyz[window][::STRIDE, ::STRIDE]
        offset = self.net(torch.from_numpy(features(c, x))[None])[0].numpy() / SCALE
        # Each region pixel takes the offset of the half-resolution pixel it falls in.
        v, u = np.nonzero(region[window])
        out[v + window[0].start, u + window[1].start] += offset[:, v // STRIDE, u // STRIDE].T
        return out


def _two_means(v: np.ndarray, iterations: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """2-means of (N, 3) votes: (2, 3) centres (robust: medians) and (N,) bool side."""
    # Column by column (numpy broadcasts over a last axis of 3 slowly): the same values.
    columns = np.ascontiguousarray(v.T)
    m = _medians(columns)
    a = v[np.argmax(_distance(columns, m))]
    b = v[np.argmax(_distance(columns, a))]
    centres = np.stack([a, b])
    side = np.zeros(len(v), bool)
    before = None
    for _ in range(iterations):
        side = _distance(columns, centres[1]) < _distance(columns, centres[0])
        # Sides as before give the centres they came from: nothing moves any more.
        if side.all() or not side.any() or (before is not None and np.array_equal(side, before)):
            break
        centres = np.stack([_medians(columns[:, ~side]), _medians(columns[:, side])])
        before = side
    return centres, side


def _medians(columns: np.ndarray) -> np.ndarray:
    """(3,) the medians of (3, N) coordinates (``np.median(points, axis=0)``'s values)."""
    return np.array([np.median(c) for c in columns], dtype=columns.dtype)


def _distance(columns: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(N,) Euclidean distances of (3, N) coordinates to the point ``p`` (3,)."""
    d0, d1, d2 = ((columns[k] - p[k]) ** 2 for k in range(3))
    return np.sqrt(d0 + d1 + d2)


def refine(
    labels: np.ndarray,
    votes: np.ndarray,
    xyz: np.ndarray,
    valid: np.ndarray,
    *,
    split_distance: float,
    split_ratio: float,
    split_share: float,
    split_valley: float,
    split_consistency: float,
    merge_distance: float,
    min_pixels: int,
    border: int = 2,
) -> np.ndarray:
    """Labels ((H, W) int, 0: none) after splitting each group whose votes ((H, W, 3),
    metres) gather in two places more than ``split_distance`` apart and ``split_ratio``
    times their spread, each with ``split_share`` of its pixels and ``min_pixels`` at
    least, with under ``split_valley`` of the votes between them (the middle 40% of the
    way from one place to the other: two objects, not one whose votes smear), and each
    place within ``split_consistency`` of the mean of its side's points (``xyz``, (H, W,
    3)): the votes' own claim, that each side is an object whose centre they are); then merging
    groups that border each other (``border`` pixels) and whose median votes lie within
    ``merge_distance``. Relabelled 1..K, largest first."""
    labels = labels.astype(np.int32, copy=True)
    h, w = labels.shape
    nxt = int(labels.max()) + 1
    queue = list(range(1, nxt))
    done: set[int] = set()
    while queue:
        k = queue.pop()
        if k in done:
            continue
        done.add(k)
        mask = (labels == k) & valid
        n = int(mask.sum())
        if n < 2 * min_pixels:
            continue
        v = votes[mask]
        centres, side = _two_means(v)
        small = min(int(side.sum()), n - int(side.sum()))
        if small < max(min_pixels, split_share * n):
            continue
        gap = float(np.linalg.norm(centres[0] - centres[1]))
        spread = np.median(np.linalg.norm(v - centres[side.astype(int)], axis=1))
        if gap < split_distance or gap < split_ratio * spread:
            continue
        along = (v - centres[0]) @ (centres[1] - centres[0]) / gap**2
        if np.mean((along > 0.3) & (along < 0.7)) >= split_valley:
            continue
        pts = xyz[mask]
        if (
            max(
                np.linalg.norm(centres[0] - pts[~side].mean(axis=0)),
                np.linalg.norm(centres[1] - pts[side].mean(axis=0)),
            )
            > split_consistency
        ):
            continue
        # Each side keeps its largest connected piece; every pixel of the group (noisy
        # votes, dropout-filled pixels) goes with the nearer piece in the image.
        whole = labels == k
        dist = []
        for s in (~side, side):
            part = np.zeros((h, w), np.uint8)
            part[tuple(a[s] for a in np.nonzero(mask))] = 1
            count, comp, stats, _ = cv2.connectedComponentsWithStats(part, connectivity=8)
            biggest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
            src = np.where(comp == biggest, 0, 1).astype(np.uint8)
            dist.append(cv2.distanceTransform(src, cv2.DIST_L2, 3))
        second = whole & (dist[1] < dist[0])
        if min(int((second & valid).sum()), int((whole & ~second & valid).sum())) < min_pixels:
            continue
        labels[second] = nxt
        queue += [k, nxt]
        done.discard(k)
        nxt += 1
    labels = _merge_agreeing(labels, votes, valid, merge_distance, border)
    return _relabel(labels, valid, min_pixels)


def _merge_agreeing(labels, votes, valid, distance, border):
    count = int(labels.max()) + 1
    if count <= 2:
        return labels
    inside = (labels > 0) & valid
    centre = np.full((count, 3), np.nan)
    for k in range(1, count):
        m = inside & (labels == k)
        if m.any():
            centre[k] = _medians(np.ascontiguousarray(votes[m].T))
    kernel = np.ones((2 * border + 1, 2 * border + 1), np.uint8)
    parent = list(range(count))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    pairs = set()
    high = cv2.dilate(labels.astype(np.float32), kernel).astype(np.int32)
    low = -cv2.dilate(-np.where(labels > 0, labels, count).astype(np.float32), kernel)
    low = low.astype(np.int32)
    for other in (high, low):
        meet = (labels > 0) & (other > 0) & (other < count) & (other != labels)
        pairs |= set(zip(labels[meet].tolist(), other[meet].tolist()))
    for a, b in sorted(pairs):
        if np.isnan(centre[a]).any() or np.isnan(centre[b]).any():
            continue
        if np.linalg.norm(centre[a] - centre[b]) < distance:
            ra, rb = find(a), find(b)
            if ra != rb:
                parent[max(ra, rb)] = min(ra, rb)
    table = np.array([find(k) for k in range(count)])
    return table[labels]


def _relabel(labels: np.ndarray, valid: np.ndarray, min_pixels: int) -> np.ndarray:
    """Drop groups under ``min_pixels`` valid pixels; 1..K by size, largest first."""
    count = int(labels.max()) + 1
    size = np.bincount(labels[valid & (labels > 0)], minlength=count)
    size[0] = 0
    order = [k for k in np.argsort(-size, kind="stable") if size[k] >= min_pixels and k > 0]
    table = np.zeros(count, np.int32)
    table[order] = np.arange(1, len(order) + 1)
    return table[labels]


def _prepare(frames: BoundaryFrames, indices):
    out = []
    for k in indices:
        offset, counted = targets(frames.truth[k], frames.xyz[k])
        out.append((features(frames.color[k], frames.xyz[k]), offset, counted))
    return out


def _batch(data, rng: np.random.Generator, batch: int, crop: int):
    xs, ys, ws = [], [], []
    for _ in range(batch):
        f, t, m = data[int(rng.integers(len(data)))]
        _, h, w = f.shape
        ph, pw = max(0, crop - h), max(0, crop - w)
        if ph or pw:
            f = np.pad(f, ((0, 0), (0, ph), (0, pw)))
            t = np.pad(t, ((0, 0), (0, ph), (0, pw)))
            m = np.pad(m, ((0, ph), (0, pw)))
        _, h, w = f.shape
        v, u = np.nonzero(m)
        if len(v):
            k = int(rng.integers(len(v)))
            v0 = int(np.clip(v[k] - crop // 2 + rng.integers(-12, 13), 0, h - crop))
            u0 = int(np.clip(u[k] - crop // 2 + rng.integers(-12, 13), 0, w - crop))
        else:
            v0, u0 = int(rng.integers(h - crop + 1)), int(rng.integers(w - crop + 1))
        xs.append(f[:, v0 : v0 + crop, u0 : u0 + crop])
        ys.append(t[:, v0 : v0 + crop, u0 : u0 + crop])
        ws.append(m[v0 : v0 + crop, u0 : u0 + crop])
    return (
        torch.from_numpy(np.stack(xs)),
        torch.from_numpy(np.stack(ys)),
        torch.from_numpy(np.stack(ws)[:, None].astype(np.float32)),
    )


def _loss(pred: torch.Tensor, target: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """Mean over the counted pixels of the Huber distance (decimetres) of the offsets."""
    err = nn.functional.smooth_l1_loss(pred, target, reduction="none", beta=0.1).sum(1, True)
    return (err * weight).sum() / weight.sum().clamp(min=1.0)


@torch.no_grad()
def _scores(net: CentreNet, data) -> dict:
    """Votes' median and 90th-percentile distance to their object's centre, metres, and
    the share within 1 cm, over the counted pixels of ``data``."""
    errs = []
    for f, t, m in data:
        p = net(torch.from_numpy(f)[None])[0].numpy()
        errs.append(np.linalg.norm(p - t, axis=0)[m] / SCALE)
    e = np.concatenate(errs) if errs else np.zeros(1)
    return {
        "median_m": float(np.median(e)),
        "p90_m": float(np.percentile(e, 90)),
        "within_1cm": float(np.mean(e < 0.01)),
    }


def train(cfg: TrainCentresConfig, frames: BoundaryFrames) -> dict:
    """Train the network on ``frames`` (a share held back for the scores), write it to
    ``cfg.out`` (weights) and ``.json`` (settings, scores); returns that summary."""
    if len(frames) < 2:
        raise ValueError(f"training needs at least 2 frames with objects, got {len(frames)}")
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    rng = np.random.default_rng(cfg.seed)
    order = rng.permutation(len(frames))
    held = max(1, int(round(cfg.validation * len(frames))))
    val = _prepare(frames, order[:held])
    data = _prepare(frames, order[held:])
    net = CentreNet(width=cfg.width)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr, total_steps=cfg.steps)
    tick = time.perf_counter()
    losses = []
    for step in range(cfg.steps):
        x, y, w = _batch(data, rng, cfg.batch, cfg.crop)
        loss = _loss(net(x), y, w)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        losses.append(loss.item())
        if (step + 1) % 250 == 0:
            elapsed = time.perf_counter() - tick
            mean = np.mean(losses[-250:])
            print(f"step {step + 1}: loss {mean:.4f} ({elapsed:.0f} s)", flush=True)
    net.eval()
    summary = {
        **asdict(cfg),
        "dilations": list(net.dilations),
        "train_frames": len(data),
        "validation_frames": len(val),
        "final_loss": float(np.mean(losses[-200:])),
        "train_s": time.perf_counter() - tick,
        "scores": _scores(net, val),
    }
    summary["out"] = Path(cfg.out).name  # the folder is the user's machine's
    out = Path(cfg.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_file({k: v.contiguous() for k, v in net.state_dict().items()}, str(out))
    out.with_suffix(".json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary
