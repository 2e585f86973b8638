"""Views of objects as the run-time pipeline cuts them out: the category head's second source.

A ``CategoryViews`` file (``.npz``) holds the points of instances that a segmenter found in
rendered camera frames, each labelled with the category of the scene body its mask
matched (``flowgrasp.category_views`` renders them; perception renders nothing). Their mask
edges are the segmenter's, not the simulator's: a rim cut off, a sliver of a neighbour or
of the table left on. ``perception.category.train`` mixes them into its batches and holds
a share of their frames apart for the calibration (``held_apart``).

V views, P points each (an instance's own points subsampled without replacement, or
repeated when it has fewer, as the estimator does).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from perception.training.data import Augment, _subsample

__all__ = ["CategoryViews", "ViewSampler", "read_category_views"]

_ARRAYS = {  # name -> (dtype, dimensions)
    "points_cam": (np.float32, 3),
    "category": (np.int64, 1),
    "frame_seed": (np.int64, 1),
    "segmenter": (np.int64, 1),
    "kind": (np.int64, 1),
    "iou": (np.float32, 1),
}
_NAMES = ("categories", "segmenters", "kinds")


@dataclass(frozen=True)
class CategoryViews:
    """V labelled views of segmented instances."""

    points_cam: np.ndarray
    """(V, P, 3) float32 metres, camera frame."""
    category: np.ndarray
    """(V,) int64 index into ``categories``: the matched body's true category."""
    frame_seed: np.ndarray
    """(V,) int64 episode seed of the frame the view was cut from."""
    segmenter: np.ndarray
    """(V,) int64 index into ``segmenters``: the grouping that found the instance."""
    kind: np.ndarray
    """(V,) int64 index into ``kinds``: the frame's scene kind."""
    iou: np.ndarray
    """(V,) float32 mask IoU of the instance with its matched body."""
    categories: tuple[str, ...]
    segmenters: tuple[str, ...]
    kinds: tuple[str, ...]
    settings: dict = field(default_factory=dict)
    """What rendered them (seeds, frames, segmenters, camera), for the file's readers."""

    def __post_init__(self) -> None:
        num = len(self.points_cam)
        if self.points_cam.ndim != 3 or self.points_cam.shape[-1] != 3:
            raise ValueError(f"points_cam must be (V, P, 3), got {self.points_cam.shape}")
        for name in _ARRAYS:
            if len(getattr(self, name)) != num:
                raise ValueError(f"{name} must hold {num} entries, got {len(getattr(self, name))}")
        for name, names in (
            ("category", self.categories),
            ("segmenter", self.segmenters),
            ("kind", self.kinds),
        ):
            index = getattr(self, name)
            if num and (index.min() < 0 or index.max() >= len(names)):
                raise ValueError(f"{name} indices must lie in [0, {len(names)})")

    def __len__(self) -> int:
        return len(self.points_cam)

    def write(self, path: str | Path) -> Path:
        """Writes the views to ``path`` (npz, compressed; through a temporary file)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp.npz")
        names = {n: np.array(json.dumps(list(getattr(self, n)))) for n in _NAMES}
        arrays = {n: np.asarray(getattr(self, n), dtype) for n, (dtype, _) in _ARRAYS.items()}
        np.savez_compressed(tmp, **arrays, **names, settings=np.array(json.dumps(self.settings)))
        tmp.replace(path)
        return path

    def labels(self, categories: tuple[str, ...]) -> np.ndarray:
        """(V,) int64 index of each view's category in ``categories`` (a model's order)."""
        missing = sorted(set(self.categories) - set(categories))
        if missing:
            raise ValueError(f"the views hold categories {missing} the model does not know")
        lookup = np.array([categories.index(c) for c in self.categories], np.int64)
        return lookup[self.category] if len(self) else np.zeros(0, np.int64)

    def held_apart(self, fraction: float, seed: int = 0) -> np.ndarray:
        """(V,) bool, the views of a seeded ``fraction`` of the frames (whole frames, so that
        no frame is both trained and calibrated on)."""
        frames = np.unique(self.frame_seed)
        order = np.random.default_rng([seed, 59]).permutation(len(frames))
        chosen = frames[order[: int(round(fraction * len(frames)))]]
        return np.isin(self.frame_seed, chosen)

    def subset(self, keep: np.ndarray) -> CategoryViews:
        """The views where ``keep`` ((V,) bool) is True."""
        arrays = {n: getattr(self, n)[keep] for n in _ARRAYS}
        names = {n: getattr(self, n) for n in _NAMES}
        return CategoryViews(**arrays, **names, settings=self.settings)


def read_category_views(path: str | Path) -> CategoryViews:
    """The views stored at ``path``; FileNotFoundError when missing, otherwise a one-line
    ValueError naming what is wrong (a missing array, a wrong shape or dtype)."""
    try:
        data = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise FileNotFoundError(
            f"category views not found: {path} (flowgrasp train-category renders them)"
        ) from None
    except (ValueError, OSError) as err:
        raise ValueError(f"{path}: not a category-view file ({err})") from None
    with data:
        missing = [n for n in (*_ARRAYS, *_NAMES, "settings") if n not in data.files]
        if missing:
            raise ValueError(f"{path}: not a category-view file (missing {', '.join(missing)})")
        arrays = {}
        for name, (dtype, ndim) in _ARRAYS.items():
            value = data[name]
            if value.ndim != ndim or not np.can_cast(value.dtype, dtype, casting="same_kind"):
                raise ValueError(
                    f"{path}: {name} must be {ndim}-D {np.dtype(dtype).name}, got "
                    f"{value.ndim}-D {value.dtype} {value.shape}"
                )
            arrays[name] = value.astype(dtype)
        try:
            names = {n: tuple(json.loads(str(data[n]))) for n in _NAMES}
            settings = json.loads(str(data["settings"]))
        except json.JSONDecodeError as err:
            raise ValueError(f"{path}: unreadable names in a category-view file ({err})") from None
    try:
        return CategoryViews(**arrays, **names, settings=settings)
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from None


class ViewSampler:
    """Draws training batches of views: random views, their points subsampled and augmented
    as the training split's objects are (``perception.training.data``)."""

    def __init__(
        self,
        views: CategoryViews,
        categories: tuple[str, ...],
        *,
        num_points: int,
        augment: Augment | None,
        rng: np.random.Generator,
    ) -> None:
        if len(views) == 0:
            raise ValueError("no category views to train on")
        self.views, self.labels = views, views.labels(categories)
        self.num_points, self.augment, self.rng = num_points, augment, rng

    def sample(self, batch: int) -> tuple[torch.Tensor, torch.Tensor]:
        """((batch, num_points, 3) float32 metres, (batch,) int64 labels)."""
        pick = self.rng.integers(len(self.views), size=batch)
        points = _subsample(self.views.points_cam[pick], self.num_points, self.augment, self.rng)
        return torch.from_numpy(points), torch.from_numpy(self.labels[pick])
