"""A learned boundary between touching objects: where one object's visible surface ends and
another's begins, though depth and colour run on.

Two objects of one colour in contact are the segmentation's hardest case: the crease
grouping (``perception.frames.creases``) cuts them where their surfaces meet at a concave crease,
but the depth noise of a real sensor hides a shallow crease, and a cylinder against a box,
a bowl's rim against a box's top, often meet with none. A person still sees two objects:
the print changes, the shading turns, a silhouette carries on. This small network learns
that from renders like a camera's (``flowgrasp train-boundary``): from colour and depth it
predicts, for each pixel of an object, whether another object lies within a few pixels
(UOIS-style in what it learns from, contour-based in what it predicts: a per-pixel
probability, not instances). ``segmentation.segment`` with ``grouping='boundary'`` groups
the pixels away from the predicted boundaries by their creases, then grows the groups
back into the boundary band (``grow_into``), and keeps the pieces a boundary separates
apart when fragments are merged.

The network sees a half-resolution crop around the candidate pixels: colour, surface
normals from the depth, relative depth and a valid-depth mask (``features``); 6 dilated
3 x 3 convolutions (receptive field 66 full-resolution pixels), 16 channels.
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

from geometry.pinhole import points_image
from perception.frames.regions import grow_labels
from perception.shipped import ASSETS

__all__ = [
    "SHIPPED_BOUNDARY",
    "BoundaryFrames",
    "BoundaryModel",
    "BoundaryNet",
    "TrainBoundaryConfig",
    "features",
    "grow_into",
    "targets",
    "train",
]

SHIPPED_BOUNDARY = ASSETS / "boundary.safetensors"
"""The shipped boundary network's weights (``boundary.json`` beside them: its settings and
training summary)."""
STRIDE = 2
"""The network runs on every ``STRIDE``-th pixel of both axes."""
MARGIN = 16
"""Full-resolution pixels kept around the candidates' bounding box (context)."""
BAND = 2
"""A pixel is a boundary pixel (the target) when another object's pixel lies within this
many half-resolution pixels (a 2 * BAND + 1 square)."""
CHANNELS = 8
DILATIONS = (1, 2, 4, 8, 4, 1)
"""The dilations of the network's 3 x 3 convolutions (receptive field 33 half-resolution
pixels)."""


def features(color: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    """(8, H, W) float32 network input of a half-resolution crop: colour (3, in [-0.5,
    0.5]), unit normals towards the camera (3, from central differences of the points),
    depth relative to the crop's median (1, decimetres) and valid depth (1).

    Args:
        color: (H, W, 3) uint8 RGB; xyz: (H, W, 3) camera-frame points, metres (z = 0:
            no depth).
    """
    valid = xyz[..., 2] > 0
    rgb = color.astype(np.float32) / 255.0 - 0.5
    pad = np.pad(xyz, ((1, 1), (1, 1), (0, 0)), mode="edge")
    pv = np.pad(valid, 1, mode="constant")
    du = pad[1:-1, 2:] - pad[1:-1, :-2]
    dv = pad[2:, 1:-1] - pad[:-2, 1:-1]
    ok = valid & pv[1:-1, 2:] & pv[1:-1, :-2] & pv[2:, 1:-1] & pv[:-2, 1:-1]
    n = np.cross(du, dv)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    n = np.where(norm > 1e-12, n / np.maximum(norm, 1e-12), 0.0)
    flip = np.einsum("hwk,hwk->hw", n, xyz) > 0
    n[flip] *= -1
    n[~ok] = 0.0
    z = xyz[..., 2]
    median = float(np.median(z[valid])) if valid.any() else 0.0
    rel = np.where(valid, (z - median) * 10.0, 0.0)
    return np.concatenate(
        [rgb, n.astype(np.float32), rel[..., None], valid[..., None]], axis=-1, dtype=np.float32
    ).transpose(2, 0, 1)


def targets(truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The (H, W) bool boundary target of a half-resolution truth crop ((H, W) int, 0: no
    object, 1..K objects) and the (H, W) bool pixels the loss counts (the objects')."""
    obj = truth > 0
    big = int(truth.max()) + 1
    size = 2 * BAND + 1
    kernel = np.ones((size, size), np.uint8)
    # Another object within the band: the largest and the smallest label around differ
    # (background excluded: it counts as the largest label for the minimum).
    t = truth.astype(np.float32)
    high = cv2.dilate(t, kernel)
    low = -cv2.dilate(-np.where(obj, t, big).astype(np.float32), kernel)
    boundary = obj & ((high != t) & (high > 0) | (low != t) & (low < big))
    return boundary, obj


class BoundaryNet(nn.Module):
    """(B, 8, H, W) features -> (B, 1, H, W) boundary logits."""

    def __init__(self, width: int = 16, dilations: tuple[int, ...] = DILATIONS):
        super().__init__()
        layers: list[nn.Module] = []
        c = CHANNELS
        for d in dilations:
            layers += [nn.Conv2d(c, width, 3, padding=d, dilation=d), nn.ReLU(inplace=True)]
            c = width
        layers.append(nn.Conv2d(c, 1, 1))
        self.body = nn.Sequential(*layers)
        self.width, self.dilations = width, tuple(dilations)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(x)


@dataclass(frozen=True)
class TrainBoundaryConfig:
    """``flowgrasp train-boundary``'s settings (the CPU recipe of the shipped network)."""

    frames_path: str = "data/boundary/frames.npz"
    """The rendered frames; rendered here first when the file is missing."""
    frames: int = 1200
    """Frames to render when they are missing."""
    out: str = str(SHIPPED_BOUNDARY)
    """Where the weights go (``.json`` beside them)."""
    steps: int = 4000
    batch: int = 16
    crop: int = 64
    """Training crops, half-resolution pixels square."""
    lr: float = 2e-3
    width: int = 16
    pos_weight: float = 10.0
    """Boundary pixels weigh this much more in the loss, at most (or the ratio of the other
    pixels to them, if lower): they are ~8% of the objects' pixels."""
    validation: float = 0.1
    """Share of the frames held back to report the boundary's precision and recall."""
    seed: int = 0
    threads: int = 2

    def __post_init__(self) -> None:
        if self.steps < 1 or self.batch < 1 or self.crop < 16 or self.frames < 2:
            raise ValueError("steps, batch >= 1, crop >= 16 and frames >= 2 are required")
        if not 0.0 < self.validation < 1.0:
            raise ValueError(f"validation must be in (0, 1), got {self.validation}")
        if Path(self.out).is_dir():
            raise ValueError(f"--out {self.out} is a directory; name the weights file")


class BoundaryFrames:
    """Half-resolution crops of rendered frames around their objects: colour, points and the
    truth (which object each pixel shows)."""

    def __init__(self, color: list, xyz: list, truth: list) -> None:
        self.color, self.xyz, self.truth = color, xyz, truth

    @classmethod
    def empty(cls) -> BoundaryFrames:
        return cls([], [], [])

    def __len__(self) -> int:
        return len(self.color)

    def add(self, color: np.ndarray, depth: np.ndarray, K: np.ndarray, truth: np.ndarray) -> None:
        """Keep the crop of one full frame ((H, W, 3) uint8, (H, W) metres, (3, 3), (H, W)
        int truth) around its objects; a frame without objects is skipped."""
        window = _window(truth > 0)
        if window is None:
            return
        xyz = points_image(depth, K)
        c, x, t = (a[window][::STRIDE, ::STRIDE] for a in (color, xyz, truth))
        self.color.append(np.ascontiguousarray(c))
        self.xyz.append(np.ascontiguousarray(x, dtype=np.float32))
        self.truth.append(np.ascontiguousarray(t, dtype=np.int16))

    def write(self, path: Path) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {}
        for k in range(len(self)):
            arrays[f"color_{k}"], arrays[f"xyz_{k}"] = self.color[k], self.xyz[k]
            arrays[f"truth_{k}"] = self.truth[k]
        tmp = path.with_name(path.name + ".partial.npz")
        np.savez_compressed(tmp, count=np.int64(len(self)), **arrays)
        tmp.replace(path)

    @classmethod
    def read(cls, path: Path) -> BoundaryFrames:
        """The frames ``write`` wrote; ValueError naming the file if it holds none."""
        try:
            with np.load(path, allow_pickle=False) as data:
                n = int(data["count"])
                return cls(
                    [data[f"color_{k}"] for k in range(n)],
                    [data[f"xyz_{k}"] for k in range(n)],
                    [data[f"truth_{k}"] for k in range(n)],
                )
        except (OSError, ValueError, KeyError, EOFError) as err:
            raise ValueError(
                f"{path} is not a file of boundary frames (flowgrasp train-boundary writes "
                f"them when --frames-path names no file): {err}"
            ) from err


def _window(region: np.ndarray) -> tuple[slice, slice] | None:
    """The bounding box of ``region`` ((H, W) bool) grown by ``MARGIN``, starting on even
    pixels; None if the region is empty."""
    v, u = np.flatnonzero(region.any(axis=1)), np.flatnonzero(region.any(axis=0))
    if len(v) == 0:
        return None
    h, w = region.shape
    v0 = max(0, int(v[0]) - MARGIN) // STRIDE * STRIDE
    u0 = max(0, int(u[0]) - MARGIN) // STRIDE * STRIDE
    return slice(v0, min(h, int(v[-1]) + MARGIN + 1)), slice(u0, min(w, int(u[-1]) + MARGIN + 1))


class BoundaryModel:
    """The trained network at run time: ``probability`` of a boundary at every pixel."""

    def __init__(self, net: BoundaryNet, meta: dict | None = None) -> None:
        self.net = net.eval()
        self.meta = meta or {}

    @classmethod
    def load(cls, path: str | Path = SHIPPED_BOUNDARY) -> BoundaryModel:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(
                f"no boundary network at {path}: train one with `flowgrasp train-boundary`"
            )
        meta_path = path.with_suffix(".json")
        meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
        net = BoundaryNet(
            width=int(meta.get("width", 16)),
            dilations=tuple(meta.get("dilations", DILATIONS)),
        )
        net.load_state_dict(load_file(str(path)))
        return cls(net, meta)

    @torch.no_grad()
    def probability(self, color: np.ndarray, xyz: np.ndarray, region: np.ndarray) -> np.ndarray:
        """(H, W) float32 boundary probability of a full frame ((H, W, 3) uint8 colour,
        (H, W, 3) points) around ``region`` ((H, W) bool, the candidates); 0 elsewhere."""
        h, w = region.shape
        out = np.zeros((h, w), np.float32)
        window = _window(region)
        if window is None:
            return out
        c = color[window][::STRIDE, ::STRIDE]
        x = xyz[window][::STRIDE, ::STRIDE]
        logits = self.net(torch.from_numpy(features(c, x))[None])[0, 0]
        prob = torch.sigmoid(logits).numpy()
        full = np.repeat(np.repeat(prob, STRIDE, axis=0), STRIDE, axis=1)
        rows = window[0].stop - window[0].start
        cols = window[1].stop - window[1].start
        out[window] = full[:rows, :cols]
        return out


def grow_into(
    labels: np.ndarray, band: np.ndarray, xyz: np.ndarray, distance: float, passes: int
) -> np.ndarray:
    """Grow the labels into the ``band`` pixels ((H, W) bool) through 8-neighbours closer
    than ``distance`` in 3D (metres), nearest first, up to ``passes`` pixels deep."""

    def cost(v, u, vv, uu):
        d = np.linalg.norm(xyz[v, u] - xyz[vv, uu], axis=1).astype(np.float64)
        d[d >= distance] = np.inf
        return d

    return grow_labels(labels, band, cost, passes)


def _prepare(frames: BoundaryFrames, indices) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    out = []
    for k in indices:
        target, weight = targets(frames.truth[k])
        out.append((features(frames.color[k], frames.xyz[k]), target, weight))
    return out


def _batch(data, rng: np.random.Generator, batch: int, crop: int):
    xs, ys, ws = [], [], []
    for _ in range(batch):
        f, t, m = data[int(rng.integers(len(data)))]
        _, h, w = f.shape
        ph, pw = max(0, crop - h), max(0, crop - w)
        if ph or pw:
            f = np.pad(f, ((0, 0), (0, ph), (0, pw)))
            t = np.pad(t, ((0, ph), (0, pw)))
            m = np.pad(m, ((0, ph), (0, pw)))
        _, h, w = f.shape
        # Crops centred on boundary pixels half the time: they are a few percent of all.
        v, u = np.nonzero(t) if rng.random() < 0.5 and t.any() else np.nonzero(m)
        if len(v):
            k = int(rng.integers(len(v)))
            v0 = int(np.clip(v[k] - crop // 2 + rng.integers(-8, 9), 0, h - crop))
            u0 = int(np.clip(u[k] - crop // 2 + rng.integers(-8, 9), 0, w - crop))
        else:
            v0, u0 = int(rng.integers(h - crop + 1)), int(rng.integers(w - crop + 1))
        xs.append(f[:, v0 : v0 + crop, u0 : u0 + crop])
        ys.append(t[v0 : v0 + crop, u0 : u0 + crop])
        ws.append(m[v0 : v0 + crop, u0 : u0 + crop])
    return (
        torch.from_numpy(np.stack(xs)),
        torch.from_numpy(np.stack(ys)[:, None].astype(np.float32)),
        torch.from_numpy(np.stack(ws)[:, None].astype(np.float32)),
    )


@torch.no_grad()
def _scores(net: BoundaryNet, data) -> dict:
    """Boundary precision / recall / F1 at 0.5 over the objects' pixels of ``data``."""
    tp = fp = fn = 0
    for f, t, m in data:
        p = torch.sigmoid(net(torch.from_numpy(f)[None]))[0, 0].numpy() > 0.5
        tp += int((p & t & m).sum())
        fp += int((p & ~t & m).sum())
        fn += int((~p & t & m).sum())
    precision = tp / max(tp + fp, 1)
    recall = tp / max(tp + fn, 1)
    return {
        "precision": precision,
        "recall": recall,
        "f1": 2 * precision * recall / max(precision + recall, 1e-9),
    }


def train(cfg: TrainBoundaryConfig, frames: BoundaryFrames) -> dict:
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
    positive = sum(int((t & m).sum()) for _, t, m in data)
    counted = sum(int(m.sum()) for _, _, m in data)
    pos_weight = torch.tensor(min(cfg.pos_weight, (counted - positive) / max(positive, 1)))
    net = BoundaryNet(width=cfg.width)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr, total_steps=cfg.steps)
    tick = time.perf_counter()
    losses = []
    for step in range(cfg.steps):
        x, y, w = _batch(data, rng, cfg.batch, cfg.crop)
        logits = net(x)
        loss = nn.functional.binary_cross_entropy_with_logits(
            logits, y, weight=w, pos_weight=pos_weight, reduction="sum"
        ) / w.sum().clamp(min=1.0)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        losses.append(loss.item())
        if (step + 1) % 500 == 0:
            print(f"step {step + 1}: loss {np.mean(losses[-500:]):.4f}", flush=True)
    net.eval()
    summary = {
        **asdict(cfg),
        "dilations": list(net.dilations),
        "train_frames": len(data),
        "validation_frames": len(val),
        "positive_share": positive / max(counted, 1),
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
