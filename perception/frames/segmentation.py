"""Instance segmentation of a tabletop RGB-D frame, without ground truth.

Geometry and colour only. A RANSAC plane is the table; the pixels standing above it (and
the lowest millimetres of objects, within the depth noise but not of the table's colour)
are candidates; neighbouring candidates stay together unless a 3D jump or a chromaticity
jump separates them (objects of one scene mostly differ in colour, and shading changes
brightness far more than chromaticity). Pixels without depth join the neighbouring
instance of their colour, and pieces of one object that the cuts left apart (a mug's
inside and outside, a handle seen apart, two halves behind an occluder) merge when their
colours agree and the geometry allows it. Camera frame: OpenCV (x right, y down,
z forward), metres.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from geometry.pinhole import points_image
from perception.frames.creases import crease_components
from perception.frames.plane import fit_table_plane, signed_distance, table_region
from perception.frames.regions import (
    chroma_tolerance,
    chromaticity,
    colour_noise,
    fill_dropout,
    l1,
    label_components,
    merge_fragments,
)

Grouping = Literal["colour", "creases", "boundary", "votes"]
GROUPINGS: tuple[str, ...] = ("colour", "creases", "boundary", "votes")


@dataclass(frozen=True)
class SegmentationConfig:
    """Thresholds of ``segment``; the defaults were tuned on rendered development frames."""

    plane_distance: float = 0.006
    """RANSAC inlier distance to the table plane, metres."""
    plane_iterations: int = 128
    """RANSAC hypotheses (three points each), scored in one batch."""
    plane_stride: int = 3
    """The plane is fitted on the pixels of every ``plane_stride``-th row and column."""
    plane_sample: int = 1000
    """Points each hypothesis is scored on (drawn once from those pixels)."""
    plane_min_fraction: float = 0.15
    """The table must hold at least this fraction of the valid, not-ignored pixels."""
    up_tolerance: float = math.radians(20.0)
    """With ``T_world_cam``: largest angle between the table normal and world +z, rad."""
    min_height: float = 0.006
    """Candidates stand more than this above the plane, metres (~3 sigma of the simple
    depth noise model at 1.2 m), or more than ``noise_sigmas`` times the table's measured
    noise if that is higher."""
    noise_sigmas: float = 3.0
    """The table's own noise rarely passes: candidates stand more than this many robust
    standard deviations (1.4826 x the median absolute residual of the plane's inliers)
    above it. A stereo camera's noise (1-3.5 mm on our tables, docs/sensor.md) raises the
    bar above ``min_height``; correlated noise otherwise leaves table-height blobs."""
    max_height: float = 0.35
    """Candidates stand less than this above the plane, metres; a region reaching higher
    is not a graspable object (the robot's arm, a person, a shelf) and is dropped whole."""
    table_margin: float = 0.03
    """Candidates project onto the table's visible extent grown by this much, metres."""
    jump_abs: float = 0.004
    """Neighbouring pixels further apart in 3D than ``jump_abs + jump_pitch * pitch`` are
    cut apart, metres; ``pitch = z / fx`` is the pixel's footprint at its depth."""
    jump_pitch: float = 6.0
    """See ``jump_abs``; slanted surfaces stretch neighbours apart by 1 / cos(slant)."""
    colour_jump: float = 0.05
    """Neighbours whose chromaticities (rgb / (r + g + b)) differ by more than this (L1)
    are cut apart; within one object 99.9% of neighbours differ by < 0.015."""
    colour_noise_sigmas: float = 4.0
    """Colour links tolerate this many standard deviations of the colour sensor's noise on
    top of ``colour_jump`` (the noise is measured on each frame, ``regions.colour_noise``;
    a render has none, so the renders' segmentation is unchanged)."""
    grouping: Grouping = "colour"
    """How candidate pixels are grouped into objects: 'colour' (neighbours linked unless a
    3D or a chromaticity jump separates them, ``regions.label_components``) or 'creases'
    (surface patches joined unless a concave crease separates them, colour a soft cue:
    ``creases.crease_components``), or 'boundary' (the creases' grouping of the pixels
    away from the boundaries a network predicts between touching objects, grown back into
    them: ``perception.frames.boundary``), or 'votes' (the creases' groups, then split where a
    network's votes for each pixel's object centre gather in two places, and merged where
    neighbouring groups' votes meet: ``perception.frames.centres``)."""
    boundary_model: str = ""
    """'boundary': the network's weights; '' for the shipped one
    (``boundary.SHIPPED_BOUNDARY``)."""
    boundary_threshold: float = 0.7
    """'boundary': pixels whose boundary probability passes this are left out of the
    grouping, then take the label of a neighbour (``boundary.grow_into``)."""
    boundary_grow: float = 0.01
    """'boundary': ... a neighbour at most this close in 3D, metres ..."""
    boundary_passes: int = 8
    """'boundary': ... up to this many pixels deep (the band is 2 x 4 pixels wide)."""
    centres_model: str = ""
    """'votes': the centre-vote network's weights; '' for the shipped one
    (``centres.SHIPPED_CENTRES``)."""
    vote_split_distance: float = 0.04
    """'votes': a group whose votes gather in two places further apart than this, metres,
    ..."""
    vote_split_ratio: float = 3.0
    """... and this many times the votes' median distance to their place ..."""
    vote_split_share: float = 0.15
    """... each place with at least this share of the group's pixels ..."""
    vote_split_valley: float = 0.1
    """... and fewer than this share of its votes in the middle 40% between the two places
    (one object's votes smeared along it fill that middle) ..."""
    vote_split_consistency: float = 0.03
    """... and each place within this of the mean of its side's points, metres (each side
    is then an object whose centre its votes found; a side of one object split apart
    votes past its own points), is split in two."""
    vote_merge_distance: float = 0.03
    """'votes': neighbouring groups whose median votes lie this close, metres, merge."""
    boundary_keep_apart: bool = False
    """'boundary': pieces that meet in the band are never merged later, but for fragments
    (``crease_fragment``). Merges fewer touching pairs and splits more objects at their own
    rims, which the network also takes for boundaries: on development frames, touching
    pairs merged 4 / 55 instead of 13 / 55, precision 0.77 instead of 0.91 (README)."""
    step_min: float = 0.006
    """'creases': a step between neighbours longer than this, metres, ..."""
    step_ratio: float = 3.0
    """... and this many times longer than the steps on either side of it is cut: one
    surface seen past another's edge (a slanted surface's steps are all long)."""
    patch_pixels: int = 6
    """'creases': the side of the square cells that cut the surface into patches, pixels."""
    patch_min_points: int = 8
    """'creases': a patch with fewer points has no plane; it joins a neighbour."""
    crease_angle: float = math.radians(20.0)
    """'creases': touching patches of like colour are cut apart where their surface bends
    concavely by more than this, rad (a bowl's inside bends ~10-15 deg between patches)."""
    colour_crease_angle: float = math.radians(10.0)
    """'creases': ... and patches of unlike colour where it bends by more than this, rad."""
    convex_tolerance: float = 0.1
    """'creases': a junction is convex when each patch's centre lies behind the other's
    plane, or in front by at most this times their distance (depth noise), ratio."""
    crease_radius: float = 0.03
    """'creases': ... and in either case by more than their distance over this radius: a
    smooth concave surface of this radius or more (a bowl's or a mug's inside) is no
    crease, metres ..."""
    smooth_bend: float = math.radians(40.0)
    """... up to this bend at most, rad (patches far apart are as often two surfaces, one
    seen past the other, as one surface seen at a grazing angle)."""
    min_above_fraction: float = 0.3
    """An instance keeps only if this share of its pixels stands above ``min_height`` (the
    rest are its base, in the table's noise but not of the table's colour)."""
    fill_passes: int = 2
    """Pixels without depth join the neighbouring instance of their colour up to this many
    pixels deep (depth dropout at silhouettes is one or two pixels wide)."""
    merge_colour: float = 0.03
    """Pieces merge only if their mean chromaticities differ by at most this (L1); pieces
    of one object differ by < 0.01."""
    merge_border: int = 2
    """Pieces with pixels at most this many pixels apart (in u and in v) border each
    other in the image."""
    merge_border_distance: float = 0.05
    """Bordering pieces merge if their points come this close, metres (a mug's inside,
    cut from its outside at the rim, lies 1-3 cm from the outside's visible points)."""
    merge_enclosed: float = 0.35
    """'creases': bordering pieces merge only if the bigger borders this share of the smaller
    one's outline (a mug's inside is surrounded by its rim; another object of its colour
    behind it is not: ``regions.merge_fragments``)."""
    crease_fragment: float = 0.12
    """'creases': the fraction of another piece's pixels a fragment of it has at most (see
    ``merge_fraction``; a handle is 5-20% of its mug, another object beside one is more)."""
    merge_fraction: float = 0.5
    """A piece of at most this fraction of another's pixels is a fragment of it ..."""
    merge_distance: float = 0.02
    """... and merges if their points come this close, metres (a handle seen apart)."""
    merge_hidden_distance: float = 0.12
    """Pieces whose points come this close, metres, merge if the image between their
    nearest points shows only something nearer the camera (an occluder cut one in two)."""
    min_pixels: int = 40
    """Instances with fewer valid-depth pixels are dropped (the pose estimator needs 32)."""
    seed: int = 0
    """Seed of RANSAC's draws, so that one frame always segments the same way."""

    def __post_init__(self) -> None:
        if self.grouping not in GROUPINGS:
            raise ValueError(f"unknown grouping {self.grouping!r}; expected one of {GROUPINGS}")
        if min(self.vote_split_distance, self.vote_merge_distance) <= 0:
            raise ValueError("vote_split_distance and vote_merge_distance must be > 0 metres")
        if self.vote_merge_distance >= self.vote_split_distance:
            raise ValueError(
                f"vote_merge_distance ({self.vote_merge_distance}) must be below "
                f"vote_split_distance ({self.vote_split_distance}): a split would merge back"
            )
        if not 0.0 < self.vote_split_share <= 0.5:
            raise ValueError(f"vote_split_share must be in (0, 0.5], got {self.vote_split_share}")


@dataclass
class Instance:
    """One object found in the frame. N = its pixels with valid depth."""

    id: int
    """1..K, its value in ``Segmentation.labels``."""
    mask: np.ndarray
    """(H, W) bool, the instance's pixels with valid depth (``labels == id`` also covers
    the dropout pixels filled in); ``np.nonzero(mask)`` is the order of ``points_cam``."""
    points_cam: np.ndarray
    """(N, 3) float64 camera-frame points, metres, row-major pixel order."""
    colors: np.ndarray
    """(N, 3) uint8 RGB of those points."""


@dataclass
class Segmentation:
    """The instances of one frame, largest first."""

    labels: np.ndarray
    """(H, W) int32: 0 background / table / ignored, 1..K instances."""
    instances: list[Instance]
    plane_cam: np.ndarray | None
    """(4,) table plane (n, d) in the camera frame: n unit, n.x + d = 0, n pointing up
    (towards the camera); None if no table was found."""
    reason: str
    """'' when instances were found, else why there are none."""
    timing_ms: dict[str, float] = field(default_factory=dict)
    """Milliseconds spent: 'plane' (checks, deprojection, the table), 'components'
    (candidates, linking, dropout fill), 'merge' and 'total'; stages not reached are absent."""


def segment(
    color: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    *,
    T_world_cam: np.ndarray | None = None,
    ignore: np.ndarray | None = None,
    config: SegmentationConfig | None = None,
) -> Segmentation:
    """Find the objects standing on the table in one RGB-D frame.

    Args:
        color: (H, W, 3) uint8 RGB.
        depth: (H, W) float32/float64 depth along the optical axis, metres; 0 = no reading.
        K: (3, 3) pinhole camera matrix.
        T_world_cam: optional (4, 4) camera pose with world z up; the table is then the
            largest plane within ``up_tolerance`` of horizontal, else the dominant plane.
        ignore: optional (H, W) bool, pixels that are never objects (the robot's body).
        config: thresholds; ``SegmentationConfig()`` if None.
    Raises:
        ValueError: malformed arrays, non-finite or negative depth, no valid depth at all,
            or depth that looks like millimetres.
    """
    cfg = config or SegmentationConfig()
    t0 = time.perf_counter()
    color, depth, K, up_cam, ignore = _validate(color, depth, K, T_world_cam, ignore)
    h, w = depth.shape
    timing: dict[str, float] = {}
    valid = depth > 0
    usable = valid & ~ignore
    xyz = points_image(depth, K)

    def empty(reason: str, plane: np.ndarray | None = None) -> Segmentation:
        timing["total"] = 1e3 * (time.perf_counter() - t0)
        return Segmentation(np.zeros((h, w), np.int32), [], plane, reason, timing)

    step = cfg.plane_stride
    points = xyz[::step, ::step][usable[::step, ::step]]
    if len(points) < 100:
        return empty(f"no valid depth: {len(points)} usable pixels on a {step}-pixel grid (< 100)")
    plane, why = fit_table_plane(
        points,
        up_cam,
        distance=cfg.plane_distance,
        iterations=cfg.plane_iterations,
        sample=cfg.plane_sample,
        min_fraction=cfg.plane_min_fraction,
        up_tolerance=cfg.up_tolerance,
        rng=np.random.default_rng(cfg.seed),
    )
    t1 = time.perf_counter()
    timing["plane"] = 1e3 * (t1 - t0)
    if plane is None:
        return empty(f"no table plane: {why}")
    height = signed_distance(xyz, plane.astype(np.float32))
    residual = signed_distance(points, plane)
    table = np.abs(residual) < cfg.plane_distance
    min_height = _min_height(residual[table], cfg)
    above = usable & (height > min_height) & (height < cfg.max_height)
    above[above] = table_region(points[table], xyz[above], plane, cfg.table_margin)
    if not above.any():
        return empty("nothing above the table", plane)
    chroma = chromaticity(color)
    tolerance = chroma_tolerance(color, colour_noise(color), cfg.colour_noise_sigmas)
    # An object's lowest millimetres (and a bowl's floor) lie within the depth noise of the
    # table: keep those pixels when their colour is not the table's.
    table_chroma = np.median(chroma[::step, ::step][usable[::step, ::step]][table], axis=0)
    base = (
        usable
        & ~above
        & (np.abs(height) <= min_height)
        & (l1(chroma, table_chroma) > cfg.colour_jump + tolerance)
    )
    # Whatever connects to something taller than any object (the robot's arm) is not one.
    tall = usable & (height >= cfg.max_height)
    apart: set[tuple[int, int]] = set()
    never: set[tuple[int, int]] = set()
    if cfg.grouping == "boundary":
        labels, apart, never = _boundary_components(
            color, xyz, chroma, tolerance, above, base, tall, K, cfg
        )
    elif cfg.grouping in ("creases", "votes"):
        labels, apart = crease_components(xyz, chroma, tolerance, above, base, tall, K[0, 0], cfg)
    else:
        labels = label_components(xyz, chroma, tolerance, above, base, tall, K[0, 0], cfg)
    labels = fill_dropout(
        labels, ~valid & ~ignore, chroma, tolerance, cfg.colour_jump, cfg.fill_passes
    )
    t2 = time.perf_counter()
    geometric = cfg.grouping in ("creases", "boundary", "votes")
    # Pieces merge into bigger ones in one pass; a piece only a merged one borders (a
    # bottle's cap on its neck, the neck on the body) needs another.
    for _ in range(3 if geometric else 1):
        count = int(labels.max())
        merged = merge_fragments(
            labels, xyz, chroma, valid, K, cfg, apart=apart, never=never, geometric=geometric
        )
        apart = _renamed(apart, labels, merged)
        never = _renamed(never, labels, merged)
        labels = merged
        if int(labels.max()) == count:
            break
    if cfg.grouping == "votes":
        labels = _vote_refine(color, xyz, valid, labels, above | base, cfg)
    timing["components"] = 1e3 * (t2 - t1)
    timing["merge"] = 1e3 * (time.perf_counter() - t2)
    instances = []
    flat_xyz, flat_color = xyz.reshape(-1, 3), color.reshape(-1, 3)
    for k in range(1, int(labels.max()) + 1):
        mask = (labels == k) & valid
        pixel = np.flatnonzero(mask)
        points_k = flat_xyz[pixel].astype(np.float64)
        instances.append(Instance(k, mask, points_k, flat_color[pixel]))
    timing["total"] = 1e3 * (time.perf_counter() - t0)
    reason = ""
    if not instances:
        reason = (
            f"nothing above the table looks like an object: every region has under "
            f"{cfg.min_pixels} pixels, reaches above {cfg.max_height} m or lies mostly at "
            "table height"
        )
    return Segmentation(labels, instances, plane, reason, timing)


def _boundary_components(color, xyz, chroma, tolerance, above, base, tall, K, cfg):
    """'boundary' grouping: labels, the pairs a crease keeps apart (``crease_components``)
    and the pairs a predicted boundary separates (never merged)."""
    from perception.frames.boundary import grow_into

    model = _boundary_model(cfg.boundary_model)
    candidate = above | base | tall
    band = candidate & ~tall & (model.probability(color, xyz, candidate) > cfg.boundary_threshold)
    labels, apart = crease_components(
        xyz, chroma, tolerance, above & ~band, base & ~band, tall, K[0, 0], cfg
    )
    labels = grow_into(labels, band, xyz, cfg.boundary_grow, cfg.boundary_passes)
    return labels, apart, _meeting_in(labels, band) if cfg.boundary_keep_apart else set()


def _vote_refine(color, xyz, valid, labels, candidate, cfg):
    """'votes' grouping: the groups split and merged by the centre votes."""
    from perception.frames.centres import refine

    votes = _centre_model(cfg.centres_model).votes(color, xyz, candidate | (labels > 0))
    return refine(
        labels,
        votes,
        xyz,
        valid,
        split_distance=cfg.vote_split_distance,
        split_ratio=cfg.vote_split_ratio,
        split_share=cfg.vote_split_share,
        split_valley=cfg.vote_split_valley,
        split_consistency=cfg.vote_split_consistency,
        merge_distance=cfg.vote_merge_distance,
        min_pixels=cfg.min_pixels,
    )


@functools.cache
def _centre_model(path: str):
    """The centre-vote network of ``path`` ('' = the shipped one), loaded once."""
    from perception.frames.centres import SHIPPED_CENTRES, CentreModel

    return CentreModel.load(path or SHIPPED_CENTRES)


def _meeting_in(labels: np.ndarray, band: np.ndarray) -> set[tuple[int, int]]:
    """Pairs of labels (both orders) that neighbour each other at a ``band`` pixel: groups
    the predicted boundary told apart."""
    out: set[tuple[int, int]] = set()
    for (a, b), (ba, bb) in (
        ((labels[:, :-1], labels[:, 1:]), (band[:, :-1], band[:, 1:])),
        ((labels[:-1], labels[1:]), (band[:-1], band[1:])),
    ):
        meet = (a > 0) & (b > 0) & (a != b) & (ba | bb)
        for x, y in set(zip(a[meet].tolist(), b[meet].tolist())):
            out |= {(x, y), (y, x)}
    return out


@functools.cache
def _boundary_model(path: str):
    """The boundary network of ``path`` ('' = the shipped one), loaded once."""
    from perception.frames.boundary import SHIPPED_BOUNDARY, BoundaryModel

    return BoundaryModel.load(path or SHIPPED_BOUNDARY)


def _renamed(
    pairs: set[tuple[int, int]], before: np.ndarray, after: np.ndarray
) -> set[tuple[int, int]]:
    """``pairs`` of labels of ``before`` as the labels of ``after`` their pixels took
    (pairs that merged, or a label that was dropped, fall out)."""
    if not pairs:
        return set()
    inside = before > 0
    new = np.zeros(int(before.max()) + 1, np.int64)
    was, now = before[inside], after[inside]
    # Each piece's pixels all take one label (merge_fragments relabels whole pieces): then
    # any of them gives it, without np.maximum.at's slow scatter; else the largest.
    new[was] = now
    if not np.array_equal(new[was], now):
        new[:] = 0
        np.maximum.at(new, was, now)
    out = {(int(new[a]), int(new[b])) if max(a, b) < len(new) else (0, 0) for a, b in pairs}
    return {(a, b) for a, b in out if a > 0 and b > 0 and a != b}


def _min_height(residual: np.ndarray, cfg: SegmentationConfig) -> float:
    """Height above the table a candidate pixel needs, metres, from the (N,) residuals of
    the plane's inliers."""
    sigma = 1.4826 * float(np.median(np.abs(residual))) if len(residual) else 0.0
    return max(cfg.min_height, cfg.noise_sigmas * sigma)


def _validate(color, depth, K, T_world_cam, ignore):
    """Checked arrays and world up in the camera frame ((3,) or None)."""
    depth = np.asarray(depth)
    if depth.ndim != 2 or depth.dtype not in (np.float32, np.float64):
        hint = " (integer depth is usually millimetres: pass depth / 1000.0)"
        integer = np.issubdtype(depth.dtype, np.integer)
        raise ValueError(
            f"depth must be (H, W) float metres, got {depth.shape} {depth.dtype}"
            + (hint if integer else "")
        )
    h, w = depth.shape
    color = np.asarray(color)
    if color.shape != (h, w, 3) or color.dtype != np.uint8:
        raise ValueError(f"color must be ({h}, {w}, 3) uint8 RGB, got {color.shape} {color.dtype}")
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"K must be a finite (3, 3) camera matrix with fx, fy > 0, got {K}")
    if not np.all(np.isfinite(depth)):
        raise ValueError("depth holds NaN or inf; mark missing readings with 0")
    if (depth < 0).any():
        raise ValueError(f"depth must be >= 0 metres, got a minimum of {depth.min():.3g}")
    if not (depth > 0).any():
        raise ValueError("depth has no valid reading (all zero)")
    positive = depth[depth > 0]
    # The median passes 20 only if half the readings do at least: count them first.
    median = 0.0
    if np.count_nonzero(positive > 20.0) >= len(positive) // 2:
        median = float(np.median(positive))
    if median > 20.0:
        raise ValueError(
            f"depth looks like millimetres (median {median:.0f}); pass metres (depth / 1000)"
        )
    if ignore is None:
        ignore = np.zeros((h, w), bool)
    ignore = np.asarray(ignore)
    if ignore.shape != (h, w) or ignore.dtype != bool:
        raise ValueError(f"ignore must be ({h}, {w}) bool, got {ignore.shape} {ignore.dtype}")
    up_cam = None
    if T_world_cam is not None:
        T = np.asarray(T_world_cam, dtype=np.float64)
        R = T[:3, :3] if T.shape == (4, 4) else None
        if R is None or not np.allclose(R.T @ R, np.eye(3), atol=1e-6):
            raise ValueError("T_world_cam must be a (4, 4) rigid transform")
        up_cam = R[2]  # world +z in camera coordinates: row 2 of R_world_cam
    return color, depth.astype(np.float32, copy=False), K, up_cam, ignore
