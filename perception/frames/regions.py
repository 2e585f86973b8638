"""Grouping a frame's candidate pixels into object regions, in the image.

Pixels are linked to their 4-neighbours unless a 3D or chromaticity jump separates them;
the linked components are then completed with the depth-dropout pixels of their colour,
and fragments are merged into the region they came from. Points are (H, W, 3) float32
camera-frame coordinates, metres; colours are chromaticities rgb / (r + g + b).
"""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING

import cv2
import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

if TYPE_CHECKING:
    from perception.frames.segmentation import SegmentationConfig


def chromaticity(color: np.ndarray) -> np.ndarray:
    """(H, W, 3) float32 chromaticity rgb / (r + g + b); the +1s keep black pixels finite."""
    flat = color.reshape(-1, 3)
    total = flat[:, 0].astype(np.float32) + flat[:, 1] + flat[:, 2] + 3.0
    # Explicit columns: numpy's reductions over a length-3 last axis are several times slower.
    out = flat.astype(np.float32)
    out += 1.0
    out /= total[:, None]
    return out.reshape(color.shape)


def colour_noise(color: np.ndarray) -> float:
    """The colour sensor's noise, 8-bit levels (standard deviation per channel and pixel),
    measured on the frame itself: 1.4826 x the median absolute difference of horizontal
    neighbours, over sqrt(2). Edges are too few to move the median; a render is ~0."""
    if color.shape[0] == 0 or color.shape[1] < 2:
        return float("nan")
    rows = color.reshape(color.shape[0], -1)
    d = cv2.absdiff(rows[:, 3:], rows[:, :-3]).ravel()
    # The median of 8-bit levels from their histogram: np.median's value, without a sort
    # (OpenCV's counts are float32, exact to 2**24).
    if len(d) < 2**24:
        counts = cv2.calcHist([d], [0], None, [256], [0, 256]).ravel().astype(np.int64)
    else:
        counts = np.bincount(d, minlength=256)
    cum = np.cumsum(counts)
    half = len(d) // 2
    middle = float(np.searchsorted(cum, half, side="right"))
    if len(d) % 2 == 0:
        middle = (float(np.searchsorted(cum, half - 1, side="right")) + middle) / 2.0
    return 1.4826 * middle / np.sqrt(2.0)


def chroma_tolerance(color: np.ndarray, noise: float, sigmas: float) -> np.ndarray:
    """(H, W) float32: how far a pixel's chromaticity may stray by the sensor's ``noise``
    (8-bit levels) alone, ``sigmas`` standard deviations. A chromaticity channel's noise is
    about noise / (r + g + b + 3): a dark pixel's colour is far less certain than a bright
    one's, so a fixed colour jump cuts dark objects into specks under a camera's noise."""
    total = color[..., 0].astype(np.float32) + color[..., 1] + color[..., 2] + 3.0
    return (sigmas * noise) / total


def l1(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(...,) L1 distance of (..., 3) arrays."""
    # Channel by channel: numpy broadcasts a (3,) array over (..., 3) slowly.
    d0, d1, d2 = (np.abs(a[..., k] - b[..., k]) for k in range(3))
    return d0 + d1 + d2


def label_components(
    xyz: np.ndarray,
    chroma: np.ndarray,
    tolerance: np.ndarray,
    above: np.ndarray,
    base: np.ndarray,
    tall: np.ndarray,
    fx: float,
    cfg: SegmentationConfig,
) -> np.ndarray:
    """(H, W) int32 labels (0 or 1..C) of the 4-connected components of the ``above``,
    ``base`` and ``tall`` pixels, with the links between neighbours cut at 3D and
    chromaticity jumps (beyond ``colour_jump`` plus both pixels' ``tolerance``, see
    ``chroma_tolerance``); components made mostly of ``base`` pixels, or holding a ``tall``
    one, are dropped."""
    h, w = above.shape
    candidate = (above | base | tall).ravel()
    pixel = np.flatnonzero(candidate)
    n = len(pixel)
    index = np.full(h * w + w + 1, -1, np.int64)  # padded: neighbours past the end are -1
    index[pixel] = np.arange(n)
    points = xyz.reshape(-1, 3)[pixel]
    colour = chroma.reshape(-1, 3)[pixel]
    slack = tolerance.reshape(-1)[pixel]
    # Only the candidates are gathered (a few thousand pixels, not the whole frame).
    right = np.where(pixel % w < w - 1, index[pixel + 1], -1)
    down = index[pixel + w]
    rows, cols = [], []
    for other in (right, down):
        i = np.flatnonzero(other >= 0)
        j = other[i]
        limit = cfg.jump_abs + cfg.jump_pitch * 0.5 * (points[i, 2] + points[j, 2]) / fx
        step = (points[i] - points[j]) ** 2
        near = step[:, 0] + step[:, 1] + step[:, 2] < limit**2
        alike = l1(colour[i], colour[j]) < cfg.colour_jump + slack[i] + slack[j]
        rows.append(i[near & alike])
        cols.append(j[near & alike])
    r, c = np.concatenate(rows), np.concatenate(cols)
    graph = coo_matrix((np.ones(len(r), np.int8), (r, c)), shape=(n, n))
    count, component = connected_components(graph, directed=False)
    high = np.bincount(component, above.ravel()[pixel], minlength=count)
    total = np.bincount(component, minlength=count)
    too_tall = np.bincount(component, tall.ravel()[pixel], minlength=count) > 0
    objects = (high >= cfg.min_above_fraction * total) & ~too_tall
    lookup = np.where(objects, np.arange(1, count + 1), 0)
    labels = np.zeros(h * w, np.int32)
    labels[pixel] = lookup[component]
    return labels.reshape(h, w)


def fill_dropout(
    labels: np.ndarray,
    holes: np.ndarray,
    chroma: np.ndarray,
    tolerance: np.ndarray,
    colour_jump: float,
    passes: int,
) -> np.ndarray:
    """Grow the labels into ``holes`` pixels (no depth) through neighbours of their colour
    (within ``colour_jump`` plus both pixels' ``tolerance``), ``passes`` pixels deep:
    dropout takes both sides of a silhouette, and only colour tells the object's side from
    the table's."""

    def cost(v, u, vv, uu):
        # The jump beyond what noise explains: the neighbour nearest in colour wins.
        diff = l1(chroma[v, u], chroma[vv, uu]) - tolerance[v, u] - tolerance[vv, uu]
        diff[diff >= colour_jump] = np.inf
        return diff

    return grow_labels(labels, holes, cost, passes)


def grow_labels(labels: np.ndarray, where: np.ndarray, cost, passes: int) -> np.ndarray:
    """Grow the labels ((H, W) int, 0 = none) into the unlabelled ``where`` pixels ((H, W)
    bool), one pixel deeper a pass for ``passes`` passes: each such pixel next to a label
    takes its 8-neighbour's of the lowest ``cost(v, u, vv, uu)`` ((N,) float, inf: not
    through this neighbour) for pixels (v, u) and neighbours (vv, uu), (N,) each."""
    out = labels.copy()
    # Nothing past ``passes`` pixels of a label can take one: work on that box (grown by one
    # more pixel, the neighbours'), a view into ``out``.
    labelled = out > 0
    rows, cols = np.flatnonzero(labelled.any(axis=1)), np.flatnonzero(labelled.any(axis=0))
    if len(rows) == 0:
        return out
    v0, u0 = max(0, rows[0] - passes - 1), max(0, cols[0] - passes - 1)
    crop = out[v0 : rows[-1] + passes + 2, u0 : cols[-1] + passes + 2]
    inside = where[v0 : v0 + crop.shape[0], u0 : u0 + crop.shape[1]]
    ch, cw = crop.shape
    offsets = [(dv, du) for dv in (-1, 0, 1) for du in (-1, 0, 1) if dv or du]
    for _ in range(passes):
        near = cv2.dilate((crop > 0).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        v, u = np.nonzero(inside & near & (crop == 0))
        if len(v) == 0:
            break
        best = np.zeros(len(v), np.int32)
        best_cost = np.full(len(v), np.inf)
        for dv, du in offsets:
            vv, uu = np.clip(v + dv, 0, ch - 1), np.clip(u + du, 0, cw - 1)
            other = crop[vv, uu]
            c = cost(v + v0, u + u0, vv + v0, uu + u0)
            take = (other > 0) & (c < best_cost)
            best[take], best_cost[take] = other[take], c[take]
        crop[v, u] = best
    return out


def merge_fragments(
    labels: np.ndarray,
    xyz: np.ndarray,
    chroma: np.ndarray,
    valid: np.ndarray,
    K: np.ndarray,
    cfg: SegmentationConfig,
    *,
    apart: set[tuple[int, int]] = frozenset(),
    never: set[tuple[int, int]] = frozenset(),
    geometric: bool = False,
) -> np.ndarray:
    """Merge pieces of one object, drop what stays under ``min_pixels`` valid-depth pixels,
    and relabel 1..K by decreasing size.

    Each piece (smallest first) joins the nearest bigger piece of like mean colour
    (``merge_colour``) that borders it in the image within ``merge_border_distance``, or
    that it is a small fragment of within ``merge_distance``, or that it is hidden from
    within ``merge_hidden_distance`` (see ``_hidden_between``).

    Args:
        labels: (H, W) int32, 0 or piece ids (not necessarily contiguous).
        xyz: (H, W, 3) camera-frame points, metres.
        chroma: (H, W, 3) chromaticities.
        valid: (H, W) bool, pixels with depth (only they count and carry points).
        K: (3, 3) camera matrix.
        apart: pairs of piece ids that a crease separates where they touch
            (``creases.crease_components``): never merged as hidden from each other.
        never: pairs of piece ids (both orders) never merged, unless one is a fragment of
            the other (a learned boundary separates them where they meet:
            ``SegmentationConfig.boundary_keep_apart``).
        geometric: pieces that colour did not separate (``creases``), so that like
            colour says little: bordering pieces merge only if the bigger one borders at
            least ``merge_enclosed`` of the smaller one's outline (``_enclosure``: a mug's
            inside, seen over its rim, is all but surrounded by the outside; an object
            behind another of its colour mostly is not), a fragment is at most ``crease_fragment``
            of the other (a handle; a can beside a box is more), neither needs the other's
            colour (a label's), and pieces hidden from each other merge only if their
            colours agree and something nearer does hide part of the way between them.
    """
    flat = labels.ravel()
    num = int(flat.max())
    have = np.flatnonzero(valid.ravel() & (flat > 0))
    if len(have) == 0:
        return np.zeros_like(labels)
    label = flat[have]
    sizes = np.bincount(label, minlength=num + 1)
    colour = chroma.reshape(-1, 3)[have]
    mean = np.stack([np.bincount(label, colour[:, i], num + 1) for i in range(3)], 1)
    mean /= np.maximum(sizes, 1)[:, None]
    # Specks of a few pixels are depth noise above the table, not fragments worth a tree.
    keep = np.flatnonzero(sizes >= 3)
    keep = keep[keep > 0][np.argsort(-sizes[keep[keep > 0]], kind="stable")]
    order = np.argsort(label, kind="stable")
    starts = np.searchsorted(label[order], np.arange(num + 2))
    pts = xyz.reshape(-1, 3)[have[order]]
    target = np.arange(num + 1)
    bordering = _bordering(labels, cfg.merge_border)
    boxes = ndimage.find_objects(labels) if geometric else []
    trees: dict[int, cKDTree] = {}
    reach = max(cfg.merge_border_distance, cfg.merge_distance, cfg.merge_hidden_distance)
    fragment = cfg.crease_fragment if geometric else cfg.merge_fraction

    def members(k: int) -> np.ndarray:
        return pts[starts[k] : starts[k + 1]]

    # Each piece's axis-aligned box: the gap between two boxes bounds their points' gap from
    # below, so pieces out of reach are passed over without a tree query.
    lo = np.full((num + 1, 3), np.inf)
    hi = np.full((num + 1, 3), -np.inf)
    present = np.flatnonzero(sizes)  # pieces with points: ``pts`` holds them in this order
    lo[present] = np.minimum.reduceat(pts, starts[present], axis=0)
    hi[present] = np.maximum.reduceat(pts, starts[present], axis=0)
    for i in range(len(keep) - 1, 0, -1):
        small = int(keep[i])
        bigger = keep[:i]
        best, best_gap = -1, np.inf
        alike = l1(mean[bigger], mean[small]) <= cfg.merge_colour
        apart_box = np.maximum(0.0, np.maximum(lo[bigger] - hi[small], lo[small] - hi[bigger]))
        box_gap = np.einsum("ij,ij->i", apart_box, apart_box)
        within = box_gap < reach**2
        for at in np.flatnonzero(within if geometric else within & alike).tolist():
            big = int(bigger[at])
            is_fragment = sizes[small] <= fragment * sizes[big]
            if (small, big) in never and not is_fragment:
                continue
            is_bordering = (small, big) in bordering
            may_hide = (small, big) not in apart and (not geometric or alike[at])
            # Only a gap below the largest threshold of a test this pair can pass matters.
            bound = min(
                best_gap,
                max(
                    cfg.merge_border_distance if is_bordering else 0.0,
                    cfg.merge_distance if is_fragment else 0.0,
                    cfg.merge_hidden_distance if may_hide else 0.0,
                ),
            )
            if not bound > 0.0 or box_gap[at] >= (bound * (1.0 + 1e-6)) ** 2:
                continue
            if big not in trees:
                trees[big] = cKDTree(members(big), balanced_tree=False, compact_nodes=False)
            mine = members(small)
            closest = _closest(trees[big], mine, lo[big], hi[big], bound)
            if closest is None:
                continue
            d, nearest, partner = closest
            # Pieces that border each other in the image (a mug's inside, cut from its
            # outside at the rim) may be further apart in 3D than a fragment seen on its
            # own (a handle), which must be much smaller; pieces of one object that
            # something in front cuts apart are further still.
            if (
                (
                    is_bordering
                    and d < cfg.merge_border_distance
                    and (
                        not geometric
                        or _enclosure(labels, small, big, cfg.merge_border, boxes)
                        >= cfg.merge_enclosed
                    )
                )
                or (is_fragment and d < cfg.merge_distance)
                or (
                    d < cfg.merge_hidden_distance
                    and may_hide
                    and _hidden_between(
                        mine[nearest],
                        members(big)[partner],
                        (small, big),
                        labels,
                        xyz,
                        K,
                        occluded=geometric,
                    )
                )
            ):
                best, best_gap = big, d
        if best > 0:
            target[small] = best
    # Chains (a -> b -> c) resolve in a few passes: targets are always bigger.
    for _ in range(len(keep)):
        if np.array_equal(target[target], target):
            break
        target = target[target]
    total = np.bincount(target[label], minlength=num + 1)
    total[0] = 0
    ranked = np.argsort(-total, kind="stable")
    ranked = ranked[total[ranked] >= cfg.min_pixels]
    relabel = np.zeros(num + 1, np.int32)
    relabel[ranked] = np.arange(1, len(ranked) + 1)
    return relabel[target][labels]


def _hidden_between(
    a: np.ndarray,
    b: np.ndarray,
    pair: tuple[int, int],
    labels: np.ndarray,
    xyz: np.ndarray,
    K: np.ndarray,
    samples: int = 9,
    occluded: bool = False,
) -> bool:
    """Whether the segment from point ``a`` to ``b`` ((3,), metres) is hidden behind
    something nearer wherever it does not run over the two pieces ``pair`` themselves
    (with ``occluded``, somewhere at least: two pieces touching are not hidden apart)."""
    h, w = labels.shape
    t = _along(samples)
    q = a[None, :] * (1 - t) + b[None, :] * t
    u = np.round(K[0, 0] * q[:, 0] / q[:, 2] + K[0, 2]).astype(int)
    v = np.round(K[1, 1] * q[:, 1] / q[:, 2] + K[1, 2]).astype(int)
    if not ((u >= 0) & (u < w) & (v >= 0) & (v < h)).all():
        return False
    label = labels[v, u]
    seen = xyz[v, u, 2]
    # 1 cm of slack: the segment's samples lie on or inside the object, not on a surface.
    # A pixel of another instance without depth (dropout at its silhouette) counts as in
    # front: visible table between the two pieces is what must stop the merge.
    nearer = (seen > 0) & (seen < q[:, 2] - 0.01)
    own = (label == pair[0]) | (label == pair[1])
    if occluded and own.all():
        return False
    return bool(np.all(own | nearer | ((label > 0) & (seen == 0))))


@functools.cache
def _along(samples: int) -> np.ndarray:
    """(samples, 1) the fractions of the way ``_hidden_between`` looks at."""
    t = np.linspace(0.1, 0.9, samples)[:, None]
    t.flags.writeable = False
    return t


def _enclosure(labels: np.ndarray, small: int, big: int, radius: int, boxes: list) -> float:
    """Share of piece ``small``'s outline pixels with a pixel of piece ``big`` at most
    ``radius`` pixels away (in u and in v); ``boxes``: ``ndimage.find_objects(labels)``."""
    rows, cols = boxes[small - 1]
    h, w = labels.shape
    v0, v1 = max(0, rows.start - radius - 1), min(h, rows.stop + radius + 1)
    u0, u1 = max(0, cols.start - radius - 1), min(w, cols.stop + radius + 1)
    crop = labels[v0:v1, u0:u1]
    mine = (crop == small).astype(np.uint8)
    outline = (mine > 0) & (cv2.erode(mine, np.ones((3, 3), np.uint8), borderValue=0) == 0)
    kernel = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    near = cv2.dilate((crop == big).astype(np.uint8), kernel) > 0
    return float((outline & near).sum()) / max(int(outline.sum()), 1)


_SEEDS = 64
"""Points ``_closest`` queries first, to bound the rest's search."""


def _closest(
    tree: cKDTree, points: np.ndarray, lo: np.ndarray, hi: np.ndarray, bound: float
) -> tuple[float, int, int] | None:
    """The smallest distance (metres, under ``bound``) from the (N, 3) ``points`` to the
    ``tree``'s points, which lie in the box [``lo``, ``hi``]; the first of the ``points``
    at it and its nearest point in the tree. None if none comes under ``bound``.

    As one query of all the points, only faster: a point's distance to the box bounds its
    distance to the tree's points from below, so the points nearest the box, queried first,
    give a bound that leaves out most of the others; every point at the smallest distance
    stays in, so the first of them is the first."""
    out = np.maximum(0.0, np.maximum(lo - points, points - hi))
    box = np.einsum("ij,ij->i", out, out)
    # A hair of slack: the box's distance must never pass a point's true distance.
    close = np.flatnonzero(box < (bound * (1.0 + 1e-6)) ** 2)
    if len(close) == 0:
        return None
    reach = bound
    if len(close) > _SEEDS:
        seeds = close[np.argpartition(box[close], _SEEDS)[:_SEEDS]]
        found = float(tree.query(points[seeds], distance_upper_bound=bound)[0].min())
        if found < bound:
            reach = found * (1.0 + 1e-6) + 1e-12
            close = close[box[close] < (reach * (1.0 + 1e-6)) ** 2]
    gap, j = tree.query(points[close], distance_upper_bound=reach)
    first = int(np.argmin(gap))
    if not gap[first] < bound:
        return None
    return float(gap[first]), int(close[first]), int(j[first])


def _bordering(labels: np.ndarray, radius: int) -> set[tuple[int, int]]:
    """Pairs (a, b) of distinct labels (both orders) with pixels at most ``radius`` apart
    in u and in v."""
    # The labelled pixels' box, grown by ``radius``, is all that can hold a pair.
    rows, cols = np.flatnonzero(labels.any(axis=1)), np.flatnonzero(labels.any(axis=0))
    if len(rows) == 0:
        return set()
    labels = labels[
        max(0, rows[0] - radius) : rows[-1] + radius + 1,
        max(0, cols[0] - radius) : cols[-1] + radius + 1,
    ]
    base = int(labels.max()) + 1  # pairs coded as a * base + b
    # Only pixels with another label within reach can border: find them with a max and a
    # min filter (background counted as the largest label in the min), then test those.
    kernel = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    as_float = labels.astype(np.float32)
    high = cv2.dilate(as_float, kernel)
    low = cv2.erode(np.where(labels > 0, as_float, np.float32(base)), kernel)
    v, u = np.nonzero((labels > 0) & ((high != as_float) | (low != as_float)))
    own = labels[v, u]
    padded = np.pad(labels, radius)
    found = []
    for dv in range(radius + 1):
        for du in range(-radius, radius + 1):
            if dv == 0 and du <= 0:
                continue  # each offset once: the pair is stored both ways below
            other = padded[v + radius + dv, u + radius + du]
            hit = (other > 0) & (other != own)
            found.append(own[hit].astype(np.int64) * base + other[hit])
    if not found:
        return set()
    codes = np.unique(np.concatenate(found))
    a, b = np.divmod(codes, base)
    return {(int(i), int(j)) for i, j in zip(a, b)} | {(int(j), int(i)) for i, j in zip(a, b)}
