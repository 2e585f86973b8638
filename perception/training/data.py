"""Reading the data generator's shards (format in docs/architecture.md) for training.

A split directory holds ``manifest.json`` and ``shard_XXXXX.npz`` files. Training streams
them: shards in random order, one at a time in memory, each mixed with the leftover half of
the previous one so that a batch does not come from a single run of scenes. Points are
subsampled per object and augmented (jitter, random dropout).
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from perception.symmetry import Symmetry

__all__ = [
    "Augment",
    "Batch",
    "ShardStream",
    "Split",
    "load_objects",
    "merge_categories",
    "merge_groups",
]

MIN_VISIBLE = 32
"""Objects with fewer visible pixels are skipped (the estimator refuses them too)."""


@dataclass(frozen=True)
class Split:
    """A split directory's manifest."""

    path: Path
    categories: tuple[str, ...]
    symmetries: dict[str, Symmetry]
    shards: tuple[Path, ...]
    num_objects: int
    groups: tuple[Symmetry, ...] = ()
    """The objects' own groups; shard ``symmetry`` indices point here (format 2). Empty for
    format 1: every object has its category's group."""

    @staticmethod
    def read(path: str | Path) -> Split:
        path = Path(path)
        manifest_path = path / "manifest.json"
        if not manifest_path.is_file():
            raise FileNotFoundError(f"no manifest.json in split directory {path}")
        try:
            manifest = json.loads(manifest_path.read_text())
        except (UnicodeDecodeError, json.JSONDecodeError) as err:
            raise ValueError(f"{manifest_path}: not valid JSON ({err})") from err
        if not isinstance(manifest, dict) or manifest.get("format_version") not in (1, 2):
            raise ValueError(f"{manifest_path}: unsupported format_version")
        try:
            categories = tuple(manifest["categories"])
            groups = manifest["symmetry_groups"] if manifest["format_version"] == 2 else []
            return Split(
                path=path,
                categories=categories,
                symmetries={c: Symmetry.from_dict(manifest["symmetries"][c]) for c in categories},
                shards=tuple(path / s["file"] for s in manifest["shards"]),
                num_objects=int(manifest["num_objects"]),
                groups=tuple(Symmetry.from_dict(g) for g in groups),
            )
        except (KeyError, TypeError, ValueError) as err:
            # A hand-edited or foreign manifest: name the file rather than a bare KeyError.
            raise ValueError(
                f"{manifest_path}: malformed manifest ({type(err).__name__}: {err})"
            ) from err


def merge_categories(splits: Sequence[Split]) -> tuple[tuple[str, ...], dict[str, Symmetry]]:
    """Union of the splits' categories (first-seen order) and their symmetries.

    Raises ValueError when two splits disagree on a category's symmetry.
    """
    names: list[str] = []
    symmetries: dict[str, Symmetry] = {}
    for split in splits:
        for name in split.categories:
            sym = split.symmetries[name]
            if name in symmetries and symmetries[name] != sym:
                raise ValueError(f"{split.path}: category {name!r} has a different symmetry")
            if name not in symmetries:
                names.append(name)
                symmetries[name] = sym
    return tuple(names), symmetries


def merge_groups(
    splits: Sequence[Split], categories: Sequence[str], symmetries: dict[str, Symmetry]
) -> tuple[Symmetry, ...]:
    """The table of object groups a model trains with: its categories' groups in category
    order (index c is category c's), then every other group the splits' objects have."""
    table = [symmetries[c] for c in categories]
    for split in splits:
        table += [g for g in split.groups if g not in table]
    return tuple(table)


@dataclass(frozen=True)
class Augment:
    """Point-cloud augmentation applied in training."""

    jitter: float = 0.001
    """Std of the Gaussian noise added to each point, metres."""
    max_dropout: float = 0.3
    """Each object loses a uniform random fraction of its points in [0, max_dropout]
    before subsampling."""


@dataclass(frozen=True)
class Batch:
    """B objects for a training step (torch, float32)."""

    points_cam: torch.Tensor
    """(B, N, 3) metres, camera frame."""
    R_cam_obj: torch.Tensor
    """(B, 3, 3) ground-truth rotations."""
    t_cam_obj: torch.Tensor
    """(B, 3) ground-truth translations, metres."""
    size: torch.Tensor
    """(B, 3) bounding-box extents, metres."""
    category: torch.Tensor
    """(B,) int64 indices into the model's category list."""
    symmetry: torch.Tensor
    """(B,) int64 indices of each object's own group into the training group table
    (``merge_groups``)."""


def _load_shard(path: Path, remap: np.ndarray, group_remap: np.ndarray) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as data:
            keep = data["num_visible"] >= MIN_VISIBLE
            category = remap[data["category"][keep].astype(np.int64)]
            if "symmetry" in data.files:
                symmetry = group_remap[data["symmetry"][keep].astype(np.int64)]
            else:
                symmetry = category  # format 1: the category's group, first in the table
            return {
                "points_cam": data["points_cam"][keep].astype(np.float32),
                "T_cam_obj": data["T_cam_obj"][keep].astype(np.float32),
                "size": data["size"][keep].astype(np.float32),
                "category": category,
                "symmetry": symmetry,
            }
    except (KeyError, IndexError, ValueError, zipfile.BadZipFile) as err:
        # A truncated shard, a foreign .npz, a category index beyond the manifest's list.
        raise ValueError(f"{path}: not a readable shard ({type(err).__name__}: {err})") from err


def _remap(split: Split, categories: Sequence[str]) -> np.ndarray:
    missing = [c for c in split.categories if c not in categories]
    if missing:
        raise ValueError(f"{split.path}: categories {missing} are unknown to the model")
    return np.array([categories.index(c) for c in split.categories], dtype=np.int64)


def _group_remap(split: Split, groups: Sequence[Symmetry]) -> np.ndarray:
    """Split group index -> training table index (``groups``)."""
    missing = [g.to_dict() for g in split.groups if g not in groups]
    if missing:
        raise ValueError(f"{split.path}: object symmetries {missing} are not in the group table")
    return np.array([list(groups).index(g) for g in split.groups], dtype=np.int64)


def _concat(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {k: np.concatenate((a[k], b[k])) for k in b} if a else b


def _take(data: dict[str, np.ndarray], index: np.ndarray) -> dict[str, np.ndarray]:
    return {k: v[index] for k, v in data.items()}


def _subsample(
    points: np.ndarray, num_points: int, augment: Augment | None, rng: np.random.Generator
) -> np.ndarray:
    """(B, P, 3) -> (B, num_points, 3): random points per object, after random dropout."""
    B, P, _ = points.shape
    keys = rng.random((B, P))
    if augment is not None and augment.max_dropout > 0:
        # Dropped points get keys above 1 so they sort last; refill by repetition below.
        drop = rng.random((B, P)) < rng.uniform(0.0, augment.max_dropout, (B, 1))
        keys = keys + drop
        kept = np.maximum((~drop).sum(axis=1), 1)
    else:
        kept = np.full(B, P)
    order = np.argsort(keys, axis=1)
    slots = np.arange(num_points)[None, :] % np.minimum(kept, P)[:, None]
    index = np.take_along_axis(order, slots, axis=1)
    out = np.take_along_axis(points, index[..., None], axis=1)
    if augment is not None and augment.jitter > 0:
        out = out + rng.normal(0.0, augment.jitter, out.shape).astype(np.float32)
    return out


def _to_batch(
    data: dict[str, np.ndarray], num_points: int, augment: Augment | None, rng: np.random.Generator
) -> Batch:
    T = torch.from_numpy(data["T_cam_obj"])
    return Batch(
        points_cam=torch.from_numpy(_subsample(data["points_cam"], num_points, augment, rng)),
        R_cam_obj=T[:, :3, :3].contiguous(),
        t_cam_obj=T[:, :3, 3].contiguous(),
        size=torch.from_numpy(data["size"]),
        category=torch.from_numpy(data["category"]),
        symmetry=torch.from_numpy(data["symmetry"]),
    )


class ShardStream:
    """Endless stream of training batches over the shards of one or more splits."""

    def __init__(
        self,
        splits: Sequence[Split],
        *,
        categories: Sequence[str],
        batch_size: int,
        num_points: int,
        augment: Augment | None,
        rng: np.random.Generator,
        groups: Sequence[Symmetry] | None = None,
    ) -> None:
        """``groups``: the training group table (``merge_groups``); None builds it from the
        splits and the categories' own groups."""
        if groups is None:
            groups = merge_groups(splits, categories, merge_categories(splits)[1])
        self.shards = [
            (path, _remap(s, categories), _group_remap(s, groups))
            for s in splits
            for path in s.shards
        ]
        if not self.shards:
            raise ValueError("the training splits hold no shards")
        self.batch_size, self.num_points = batch_size, num_points
        self.augment, self.rng = augment, rng

    def __iter__(self) -> Iterator[Batch]:
        pool: dict[str, np.ndarray] = {}
        while True:
            if pool and len(pool["category"]) == 0:
                raise ValueError("the training shards hold no usable objects")
            for i in self.rng.permutation(len(self.shards)):
                path, remap, group_remap = self.shards[i]
                pool = _concat(pool, _load_shard(path, remap, group_remap))
                pool = _take(pool, self.rng.permutation(len(pool["category"])))
                # Emit until half the pool is left, which mixes into the next shard.
                size = len(pool["category"])
                start = 0
                while size - start - self.batch_size >= size // 2:
                    batch = _take(pool, np.arange(start, start + self.batch_size))
                    start += self.batch_size
                    yield _to_batch(batch, self.num_points, self.augment, self.rng)
                pool = _take(pool, np.arange(start, size))


def load_objects(
    split: Split,
    *,
    categories: Sequence[str],
    max_objects: int,
    num_points: int,
    rng: np.random.Generator,
    groups: Sequence[Symmetry] | None = None,
) -> Batch:
    """Up to ``max_objects`` objects from the first shards of a split, no augmentation
    (validation). ``groups``: the group table ``Batch.symmetry`` indexes (``merge_groups``;
    None: this split's categories' groups, then its own)."""
    remap = _remap(split, categories)
    if groups is None:
        # A model category this split lacks has no objects here; its slot is a placeholder.
        own = {c: split.symmetries.get(c, Symmetry.none()) for c in categories}
        groups = merge_groups([split], categories, own)
    group_remap = _group_remap(split, groups)
    data: dict[str, np.ndarray] = {}
    for path in split.shards:
        data = _concat(data, _load_shard(path, remap, group_remap))
        if len(data["category"]) >= max_objects:
            break
    if not data or len(data["category"]) == 0:
        raise ValueError(f"{split.path}: no usable objects")
    return _to_batch(
        _take(data, np.arange(min(max_objects, len(data["category"])))), num_points, None, rng
    )
