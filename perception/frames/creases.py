"""Grouping a frame's candidate pixels into objects by their surfaces' creases (LCCP-like).

Colour is what a camera gets least right (noise, white balance) and what real objects vary
most (labels, prints, stripes), while one object's visible surface is mostly convex and two
objects in contact meet at a concave crease (a box on a box, two cans side by side, a box
against a can). So, after Stein et al. (CVPR 2014, "Object Partitioning using Local
Convexity"), on small surface patches instead of supervoxels:

1. neighbouring candidate pixels are linked unless a 3D jump separates them (colour plays
   no part here);
2. the image is cut into square cells; a cell's pixels of one linked component are a patch,
   with a plane fitted to its points (normal towards the camera);
3. two patches that touch stay together unless their junction is not convex (convex: each
   centre lies behind the other's plane, n_a . (c_b - c_a) <= 0 and n_b . (c_a - c_b) <= 0,
   within a tolerance; a concave crease and a step past an edge both fail it) and bends
   beyond ``crease_angle`` (or the smaller ``colour_crease_angle`` where their colours
   also differ: colour as a soft cue);
4. patches too small for a plane join the neighbour they share most links with.

What a crease cannot tell: two objects whose visible surfaces continue each other flat
(equal boxes flush side by side, tops coplanar) are one surface to the depth; only a
visible gap or a colour change with a bend separates them.
Points are (H, W, 3) float32 camera-frame coordinates, metres.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from perception.frames.regions import l1

if TYPE_CHECKING:
    from perception.frames.segmentation import SegmentationConfig


def crease_components(
    xyz: np.ndarray,
    chroma: np.ndarray,
    tolerance: np.ndarray,
    above: np.ndarray,
    base: np.ndarray,
    tall: np.ndarray,
    fx: float,
    cfg: SegmentationConfig,
) -> tuple[np.ndarray, set[tuple[int, int]]]:
    """(H, W) int32 labels (0 or 1..C) of the ``above``, ``base`` and ``tall`` pixels grouped
    by surface convexity (the module docstring), and the pairs of labels (both orders) that
    a crease separates where they touch: pieces to keep apart when fragments are merged
    later. As ``regions.label_components``, groups made mostly of ``base`` pixels, or
    holding a ``tall`` one, are dropped.

    Args:
        xyz: (H, W, 3) camera-frame points, metres.
        chroma: (H, W, 3) chromaticities; tolerance: (H, W) their noise allowance
            (``regions.chroma_tolerance``).
        above, base, tall: (H, W) bool candidate pixels (see ``segmentation.segment``).
        fx: focal length, pixels.
    """
    h, w = above.shape
    candidate = (above | base | tall).ravel()
    pixel = np.flatnonzero(candidate)
    n = len(pixel)
    labels = np.zeros(h * w, np.int32)
    if n == 0:
        return labels.reshape(h, w), set()
    index = np.full(h * w + w + 1, -1, np.int64)  # padded: neighbours past the end are -1
    index[pixel] = np.arange(n)
    points = xyz.reshape(-1, 3)[pixel].astype(np.float64)
    right = np.where(pixel % w < w - 1, index[pixel + 1], -1)
    down = index[pixel + w]
    rows, cols = [], []
    for axis, other in ((1, right), (0, down)):
        i = np.flatnonzero(other >= 0)
        j = other[i]
        limit = cfg.jump_abs + cfg.jump_pitch * 0.5 * (points[i, 2] + points[j, 2]) / fx
        step = points[i] - points[j]
        length = np.sqrt(np.einsum("ij,ij->i", step, step))
        # A step much longer than the steps on either side of it is an edge where one
        # surface is seen past another, not a slanted surface (whose steps are all long).
        # Only the links short enough to keep and long enough to be an edge need them.
        edge = (length > cfg.step_min) & (length < limit)
        before, after = _around(xyz, pixel[i[edge]], axis)
        edge[edge] = length[edge] > cfg.step_ratio * np.maximum(before, after)
        near = (length < limit) & ~edge
        rows.append(i[near])
        cols.append(j[near])
    r, c = np.concatenate(rows), np.concatenate(cols)
    _, component = connected_components(
        coo_matrix((np.ones(len(r), np.int8), (r, c)), shape=(n, n)), directed=False
    )
    # Patches: one cell's pixels of one linked component.
    g = cfg.patch_pixels
    v, u = np.divmod(pixel, w)
    cell = (v // g) * (w // g + 1) + u // g
    _, patch = np.unique(component.astype(np.int64) * (h * w) + cell, return_inverse=True)
    patch = patch.ravel()
    count = np.bincount(patch)
    centroid, normal = _planes(points, patch, count)
    colour = (
        np.stack([np.bincount(patch, chroma.reshape(-1, 3)[pixel, k]) for k in range(3)], axis=1)
        / count[:, None]
    )
    slack = np.bincount(patch, tolerance.reshape(-1)[pixel]) / count
    reliable = count >= cfg.patch_min_points
    # The links between patches, with how many pixel links each pair shares.
    a, b = patch[r], patch[c]
    across = a != b
    code = np.minimum(a, b)[across].astype(np.int64) * len(count) + np.maximum(a, b)[across]
    pairs, shared = np.unique(code, return_counts=True)
    pa, pb = np.divmod(pairs, len(count))
    keep = _joined(centroid, normal, colour, slack, pa, pb, cfg) | ~(reliable[pa] & reliable[pb])
    solid = reliable[pa] & reliable[pb] & keep
    graph = coo_matrix(
        (np.ones(int(solid.sum()), np.int8), (pa[solid], pb[solid])), shape=(len(count),) * 2
    )
    _, group = connected_components(graph, directed=False)
    group = _adopt(group, reliable, pa[keep], pb[keep], shared[keep])
    final = group[patch]
    groups = int(final.max()) + 1
    high = np.bincount(final, above.ravel()[pixel], minlength=groups)
    total = np.bincount(final, minlength=groups)
    too_tall = np.bincount(final, tall.ravel()[pixel], minlength=groups) > 0
    objects = (high >= cfg.min_above_fraction * total) & ~too_tall
    lookup = np.where(objects, np.arange(1, groups + 1), 0)
    labels[pixel] = lookup[final]
    cut = reliable[pa] & reliable[pb] & ~keep
    la, lb = lookup[group[pa[cut]]], lookup[group[pb[cut]]]
    split = (la > 0) & (lb > 0) & (la != lb)
    apart = {(int(x), int(y)) for x, y in zip(la[split], lb[split])}
    return labels.reshape(h, w), apart | {(y, x) for x, y in apart}


def _steps(xyz: np.ndarray, pixel: np.ndarray, axis: int) -> np.ndarray:
    """(E,) the 3D distance from each of the flat ``pixel`` (E,) of ``xyz`` ((H, W, 3)) to
    its next neighbour along ``axis`` (1: the pixel to the right, 0: below), metres; 0 where
    either has no depth or there is none."""
    h, w = xyz.shape[:2]
    last = pixel % w == w - 1 if axis == 1 else pixel >= (h - 1) * w
    flat = xyz.reshape(-1, 3)
    a = flat[pixel]
    b = flat[np.where(last, pixel, pixel + (1 if axis == 1 else w))]
    d = np.sqrt(((a - b) ** 2).sum(axis=1))
    d[last | (a[:, 2] <= 0) | (b[:, 2] <= 0)] = 0.0
    return d


def _around(xyz: np.ndarray, pixel: np.ndarray, axis: int):
    """(E,) the steps (``_steps``) just before and just after the step from flat ``pixel``
    (E,) along ``axis`` (0 past the image)."""
    h, w = xyz.shape[:2]
    offset = 1 if axis == 1 else w
    behind, ahead = pixel - offset, pixel + offset
    has_before, has_after = behind >= 0, ahead < h * w
    if axis == 1:
        has_before &= pixel % w > 0
        has_after &= pixel % w < w - 2
    before = np.zeros(len(pixel), xyz.dtype)
    after = np.zeros(len(pixel), xyz.dtype)
    before[has_before] = _steps(xyz, behind[has_before], axis)
    after[has_after] = _steps(xyz, ahead[has_after], axis)
    return before, after


def _planes(points: np.ndarray, patch: np.ndarray, count: np.ndarray):
    """(P, 3) centroids and (P, 3) unit normals (towards the camera at the origin) of the
    planes fitted to each patch's (N, 3) points (``patch``: (N,) patch index)."""
    sums = np.stack([np.bincount(patch, points[:, k]) for k in range(3)], axis=1)
    centroid = sums / count[:, None]
    local = points - centroid[patch]
    cov = np.zeros((len(count), 3, 3))
    for i in range(3):
        for j in range(i, 3):
            cov[:, i, j] = cov[:, j, i] = np.bincount(patch, local[:, i] * local[:, j])
    # The smallest axis of the scatter is the normal (eigh sorts ascending).
    normal = np.linalg.eigh(cov)[1][:, :, 0]
    towards = np.einsum("ij,ij->i", normal, centroid) > 0
    normal[towards] *= -1
    return centroid, normal


def _joined(centroid, normal, colour, slack, pa, pb, cfg: SegmentationConfig) -> np.ndarray:
    """(E,) whether the touching patches ``pa`` and ``pb`` ((E,) indices) belong together:
    their junction is convex, or bends less than the crease angle for their colours."""
    gap = centroid[pa] - centroid[pb]
    distance = np.maximum(np.linalg.norm(gap, axis=1), 1e-9)
    # Convex: each centre lies behind the other's plane (a step, one surface seen past
    # another's edge, has one in front even where the sum of the two says convex).
    ahead = np.maximum(
        np.einsum("ij,ij->i", normal[pa], -gap), np.einsum("ij,ij->i", normal[pb], gap)
    )
    concave = ahead > cfg.convex_tolerance * distance
    bend = np.arccos(np.clip(np.einsum("ij,ij->i", normal[pa], normal[pb]), -1.0, 1.0))
    alike = l1(colour[pa], colour[pb]) < cfg.colour_jump + slack[pa] + slack[pb]
    # A crease bends sharply; a smooth concave surface (a bowl's inside, seen at a grazing
    # angle its patches lie far apart) bends by at most its distance over its radius.
    limit = np.where(alike, cfg.crease_angle, cfg.colour_crease_angle)
    limit = np.maximum(limit, np.minimum(distance / cfg.crease_radius, cfg.smooth_bend))
    return ~concave | (bend <= limit)


def _adopt(group, reliable, pa, pb, shared, passes: int = 4) -> np.ndarray:
    """(P,) groups of the patches: a patch too small for a plane takes the group of the
    reliable (or already adopted) neighbour it shares most links with; one that has none
    keeps a group of its own."""
    group = group.copy()
    settled = reliable.copy()
    for _ in range(passes):
        # Each unsettled patch looks at its settled neighbours, both directions of a pair.
        src = np.concatenate([pa, pb])
        dst = np.concatenate([pb, pa])
        weight = np.concatenate([shared, shared])
        take = ~settled[dst] & settled[src]
        if not take.any():
            break
        src, dst, weight = src[take], dst[take], weight[take]
        # The heaviest link per destination wins: sort by weight, the last write stays.
        order = np.argsort(weight, kind="stable")
        group[dst[order]] = group[src[order]]
        settled[dst] = True
    return group
