"""The estimator API: masked object points in, a pose distribution and a fused pose out.

``PoseEstimator.from_checkpoint(path).estimate(points_cam, category)`` draws M pose
candidates from the generative model, scores each by its log-likelihood, fuses them into
one pose (symmetry-aware) and predicts the box size. ``estimate_batch`` does the same for
every object of a scene in one batched solve. With a category head beside the checkpoint
(``perception.category.head``), ``classify_batch`` predicts each object's category or "unknown".
"""

from __future__ import annotations

import math
import numbers
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np
import torch

from perception.category.head import (
    CategoryHead,
    CategoryPrediction,
    category_head_paths,
    load_category_head,
)
from perception.checkpoint import CheckpointMeta, load_checkpoint
from perception.fusion import DEFAULT_FUSION, FusionConfig, fuse
from perception.methods.base import Candidates, LikelihoodMode, SamplerConfig
from perception.methods.registry import get_method
from perception.methods.solver import SolverMethod
from perception.networks import RFMPoseModel
from perception.refine import BOXES, refine_box_pose
from perception.symmetry import Symmetry, symmetry_from_size
from perception.tracking import DEFAULT_TRACK, LostReason, TrackConfig, inlier_share

__all__ = ["MIN_POINTS", "Classifier", "Estimator", "PoseEstimate", "PoseEstimator", "Track"]

MIN_POINTS = 32
"""Fewer masked points than this carry too little shape to estimate a pose from."""
MAX_COORDINATE_M = 10.0
"""A tabletop object's points lie within this distance of the camera (per coordinate)."""
MAX_EXTENT_M = 2.0
"""...and span less than this; beyond either, the points are most likely millimetres."""
MIN_EXTENT_M = 0.001
"""Points spanning less than this are (nearly) one point: no shape to estimate from."""
MAX_CANDIDATES = 10_000
"""More candidates per object than any use needs; far more would exhaust memory, not fail."""
MAX_STEPS = 1_000
"""More integration steps than any solver setting needs."""


@dataclass(frozen=True)
class PoseEstimate:
    """One object's estimate; numpy float64, metres.

    The poses are stored frame-neutrally, ``T_frame_obj`` with ``frame`` naming the frame
    ('cam' as the estimator returns them, 'world' after :meth:`transformed`). Read them
    through the frame-named accessors (``T_cam_obj``, ``T_world_obj`` and their
    ``samples_``), which raise unless the estimate is in that frame, so a name never holds
    a pose of another frame.
    """

    category: str
    """Category name."""
    symmetry: Symmetry
    """The object's symmetry: poses differing by it are the same estimate. Its category's,
    or a larger group where the estimated size says two sides tie
    (``perception.symmetry.symmetry_from_size``: a square-section box has 8 equivalents)."""
    T_frame_obj: np.ndarray
    """(4, 4) fused pose, canonical object frame -> ``frame``."""
    size: np.ndarray
    """(3,) bounding-box extents (x, y, z) of the canonical frame, metres."""
    samples_T_frame_obj: np.ndarray  # noqa: N815 (frame-named, as the contract spells it)
    """(M, 4, 4) every sampled candidate pose, canonical object frame -> ``frame``."""
    log_likelihoods: np.ndarray
    """(M,) log density of each candidate (w.r.t. Haar volume x metres^3; a rigid change
    of frame leaves it unchanged); NaN when the estimate was made without likelihoods."""
    frame: str
    """The frame the poses are expressed in: 'cam' or 'world'."""
    timing_ms: dict[str, float] = field(default_factory=dict)
    """Wall time of the stages of the call that produced this estimate, milliseconds:
    'encode', 'sample' (likelihood included), 'fuse' (with the size and a box's
    refinement), 'total'; for a batch, the whole batch's."""

    def __post_init__(self) -> None:
        if not isinstance(self.frame, str) or not self.frame:
            raise ValueError(f"frame must name a frame ('cam', 'world'), got {self.frame!r}")
        if np.shape(self.T_frame_obj) != (4, 4):
            raise ValueError(f"T_frame_obj must be (4, 4), got {np.shape(self.T_frame_obj)}")
        shape = np.shape(self.samples_T_frame_obj)
        if len(shape) != 3 or shape[1:] != (4, 4):
            raise ValueError(f"samples_T_frame_obj must be (M, 4, 4), got {shape}")

    @property
    def T_cam_obj(self) -> np.ndarray:
        """(4, 4) fused pose in the camera frame; raises unless ``frame`` is 'cam'."""
        return self._in("cam", "T", self.T_frame_obj)

    @property
    def samples_T_cam_obj(self) -> np.ndarray:
        """(M, 4, 4) candidate poses in the camera frame; raises unless ``frame`` is 'cam'."""
        return self._in("cam", "samples_T", self.samples_T_frame_obj)

    @property
    def T_world_obj(self) -> np.ndarray:
        """(4, 4) fused pose in the world frame; raises unless ``frame`` is 'world'."""
        return self._in("world", "T", self.T_frame_obj)

    @property
    def samples_T_world_obj(self) -> np.ndarray:
        """(M, 4, 4) candidate poses in the world frame; raises unless ``frame`` is 'world'."""
        return self._in("world", "samples_T", self.samples_T_frame_obj)

    def _in(self, frame: str, prefix: str, value: np.ndarray) -> np.ndarray:
        if self.frame != frame:
            named = f"{prefix}_{self.frame}_obj or " if self.frame in ("cam", "world") else ""
            raise ValueError(
                f"this estimate is in the {self.frame} frame; use {named}{prefix}_frame_obj"
            )
        return value

    def transformed(self, T_world_cam: np.ndarray) -> PoseEstimate:
        """The same estimate in the world frame: every camera-frame pose premultiplied by
        ``T_world_cam`` (4, 4). The estimate must be in the camera frame ('cam'), so that
        the subscripts cancel: ``T_world_cam @ T_cam_obj = T_world_obj``."""
        T_world_cam = np.asarray(T_world_cam, dtype=np.float64)
        if T_world_cam.shape != (4, 4):
            raise ValueError(f"T_world_cam must be (4, 4), got {T_world_cam.shape}")
        if self.frame != "cam":
            raise ValueError(
                f"transformed(T_world_cam) moves a camera-frame estimate; this one is in "
                f"the {self.frame} frame"
            )
        return replace(
            self,
            T_frame_obj=T_world_cam @ self.T_cam_obj,
            samples_T_frame_obj=T_world_cam @ self.samples_T_cam_obj,
            frame="world",
        )

    def in_camera(self, T_world_cam: np.ndarray) -> PoseEstimate:
        """The inverse of :meth:`transformed`: a world-frame estimate in the camera frame of
        a camera at ``T_world_cam`` (4, 4), e.g. a moved camera's, for tracking."""
        T_world_cam = np.asarray(T_world_cam, dtype=np.float64)
        if T_world_cam.shape != (4, 4):
            raise ValueError(f"T_world_cam must be (4, 4), got {T_world_cam.shape}")
        if self.frame != "world":
            raise ValueError(
                f"in_camera(T_world_cam) moves a world-frame estimate; this one is in the "
                f"{self.frame} frame"
            )
        T_cam_world = np.linalg.inv(T_world_cam)
        return replace(
            self,
            T_frame_obj=T_cam_world @ self.T_world_obj,
            samples_T_frame_obj=T_cam_world @ self.samples_T_world_obj,
            frame="cam",
        )


@dataclass(frozen=True)
class Track:
    """One object's tracked estimate in a frame (``PoseEstimator.track_batch``)."""

    estimate: PoseEstimate
    """This frame's estimate (camera frame)."""
    inlier_share: float
    """Share of the observed points inside the estimated box (NaN when not checked)."""
    reference_log_likelihood: float
    """The median candidate log-likelihood of the track's first tracked frame, against
    which a collapse is judged (NaN until the track has one)."""
    reinitialised: bool = False
    """Whether the warm-started estimate was judged lost and this one made from scratch."""
    lost_reason: LostReason | None = None
    """Why the warm-started estimate was dropped, when ``reinitialised``."""


def _homogeneous(R: torch.Tensor, t: torch.Tensor) -> np.ndarray:
    """R: (..., 3, 3), t: (..., 3) -> (..., 4, 4) float64."""
    T = np.zeros((*R.shape[:-2], 4, 4))
    T[..., :3, :3] = R.double().numpy()
    T[..., :3, 3] = t.double().numpy()
    T[..., 3, 3] = 1.0
    return T


@runtime_checkable
class Estimator(Protocol):
    """What a pipeline asks of any pose estimator, learned (``PoseEstimator``, whatever its
    generative method) or classical (``perception.baselines.IcpEstimator``): the categories
    it has poses for, and a camera-frame ``PoseEstimate`` per object of a scene."""

    @property
    def categories(self) -> tuple[str, ...]: ...

    def estimate_batch(
        self,
        points_cam: Sequence[np.ndarray],
        categories: Sequence[str],
        *,
        num_candidates: int,
        generator: torch.Generator | None = None,
    ) -> list[PoseEstimate]:
        """B (N_b, 3) camera-frame point clouds, metres, and their B category names -> B
        estimates, in order; ``generator`` seeds what the estimator draws at random."""
        ...


@runtime_checkable
class Classifier(Protocol):
    """An estimator that also names an object's category (its category head)."""

    def classify_batch(
        self, points_cam: Sequence[np.ndarray], *, generator: torch.Generator | None = None
    ) -> list: ...


class PoseEstimator:
    """A trained model with its categories, symmetries and sampling method, and optionally
    a category head on its encoder."""

    def __init__(
        self,
        model: RFMPoseModel,
        meta: CheckpointMeta,
        category_head: CategoryHead | None = None,
    ) -> None:
        self.model = model.eval().requires_grad_(False)
        self.meta = meta
        self.method = get_method(meta.method)
        self._category_index = {name: i for i, name in enumerate(meta.categories)}
        if category_head is not None:
            unknown = [c for c in category_head.categories if c not in self._category_index]
            if unknown or category_head.cfg.feature_dim != model.cfg.encoder_dims[-1]:
                raise ValueError(
                    f"the category head does not fit this model: categories {unknown} unknown "
                    f"to it, or feature size {category_head.cfg.feature_dim} != "
                    f"{model.cfg.encoder_dims[-1]}"
                )
        self.category_head = category_head

    @classmethod
    def from_checkpoint(
        cls, path: str | Path, *, category_head: bool = True, device: torch.device | None = None
    ) -> PoseEstimator:
        """Loads a checkpoint directory or a ``NAME.safetensors`` / ``NAME.json`` pair, and
        (unless ``category_head`` is False) the category head stored beside it when there
        is one (``perception.category.head.category_head_paths``); a head fitted on another
        encoder is refused with a ValueError. ``device``: where the networks run (None: the
        CPU; ``perception.device.resolve_device`` makes one from a name)."""
        model, meta = load_checkpoint(path)
        head = None
        if category_head and any(p.exists() for p in category_head_paths(path)):
            head = load_category_head(path, model)
        return cls(model.to(device or "cpu"), meta, head)

    @property
    def device(self) -> torch.device:
        """Where the pose networks run. Inputs and outputs stay numpy on the CPU, as do the
        random draws (CPU generators) and the fusion; only the networks' work moves."""
        return next(self.model.parameters()).device

    @property
    def categories(self) -> tuple[str, ...]:
        return self.meta.categories

    @property
    def has_category_head(self) -> bool:
        """Whether :meth:`classify_batch` can run."""
        return self.category_head is not None

    def classify_batch(
        self, points_cam: Sequence[np.ndarray], *, generator: torch.Generator | None = None
    ) -> list[CategoryPrediction]:
        """The category of each of B objects, or "unknown" (one encoder pass each).

        points_cam: B arrays (N_b, 3), metres, camera frame, N_b >= 32 masked points, checked
        and subsampled as :meth:`estimate_batch` does (``generator`` seeds the subsampling).
        """
        if self.category_head is None:
            raise ValueError(
                "this estimator has no category head: train one with `flowgrasp "
                "train-category --checkpoint CHECKPOINT` (it writes NAME.category.safetensors "
                "+ NAME.category.json beside the checkpoint, which from_checkpoint then loads)"
            )
        if generator is not None and not isinstance(generator, torch.Generator):
            raise ValueError(
                f"generator must be a torch.Generator or None, got {type(generator).__name__}"
            )
        if isinstance(points_cam, np.ndarray) and points_cam.ndim == 2:
            raise ValueError(
                f"points_cam must be one (N, 3) array per object, got a single array of shape "
                f"{points_cam.shape}"
            )
        try:
            if len(points_cam) == 0:
                raise ValueError("classify_batch needs at least one object")
        except TypeError as err:
            raise ValueError(f"points_cam must be a sequence of (N, 3) arrays ({err})") from err
        points = torch.stack(
            [
                self._subsample(self._checked_points(p, i), generator)
                for i, p in enumerate(points_cam)
            ]
        )
        with torch.no_grad():
            feature = self.model.encoder(self.model.normalise(points.to(self.device))[0])
        return self.category_head.predict(feature.cpu())

    def estimate(
        self,
        points_cam: np.ndarray,
        category: str,
        *,
        num_candidates: int = 50,
        steps: int = 10,
        solver: SolverMethod = "euler",
        likelihood: LikelihoodMode = "hutchinson",
        fusion: FusionConfig = DEFAULT_FUSION,
        generator: torch.Generator | None = None,
    ) -> PoseEstimate:
        """Pose distribution, fused pose and size of one object.

        points_cam: (N, 3) metres, camera frame, N >= 32 masked points of the object
        (subsampled at random to the model's point count). ``likelihood``: 'hutchinson'
        (one-probe divergence, the fast default), 'exact' or 'none' (then fusion must not
        be 'likelihood'). ``steps`` and ``solver`` ('euler', or 'midpoint' at twice the
        cost) set the integration. ``generator`` seeds subsampling and sampling.
        """
        return self.estimate_batch(
            [points_cam],
            [category],
            num_candidates=num_candidates,
            steps=steps,
            solver=solver,
            likelihood=likelihood,
            fusion=fusion,
            generator=generator,
        )[0]

    def estimate_batch(
        self,
        points_cam: Sequence[np.ndarray],
        categories: Sequence[str],
        *,
        num_candidates: int = 50,
        steps: int = 10,
        solver: SolverMethod = "euler",
        likelihood: LikelihoodMode = "hutchinson",
        fusion: FusionConfig = DEFAULT_FUSION,
        generator: torch.Generator | None = None,
    ) -> list[PoseEstimate]:
        """:meth:`estimate` for B objects (e.g. a scene's), sampled in one batched solve.

        points_cam: B arrays (N_b, 3); categories: B names -> B estimates, in order.
        """
        start = time.perf_counter()
        self._check_options(num_candidates, steps, solver, likelihood, fusion, generator)
        self._check_batch(points_cam, categories)
        points, cond, centroid, timing = self._encode(points_cam, categories, generator)
        with torch.no_grad():
            tick = time.perf_counter()
            config = SamplerConfig(steps=steps, solver=solver, likelihood=likelihood)
            cand = _on_cpu(
                self.method.sample(
                    self.model,
                    cond,
                    num_candidates=num_candidates,
                    config=config,
                    generator=generator,
                )
            )
            timing["sample"] = _ms(tick)
        return self._finish(cand, points, cond, centroid, categories, fusion, timing, start)

    def track(
        self,
        points_cam: np.ndarray,
        category: str,
        previous: PoseEstimate | Track,
        *,
        config: TrackConfig = DEFAULT_TRACK,
        likelihood: LikelihoodMode = "hutchinson",
        fusion: FusionConfig = DEFAULT_FUSION,
        generator: torch.Generator | None = None,
    ) -> Track:
        """One object tracked from its previous estimate (see :meth:`track_batch`)."""
        return self.track_batch(
            [points_cam],
            [category],
            [previous],
            config=config,
            likelihood=likelihood,
            fusion=fusion,
            generator=generator,
        )[0]

    def track_batch(
        self,
        points_cam: Sequence[np.ndarray],
        categories: Sequence[str],
        previous: Sequence[PoseEstimate | Track],
        *,
        config: TrackConfig = DEFAULT_TRACK,
        likelihood: LikelihoodMode = "hutchinson",
        fusion: FusionConfig = DEFAULT_FUSION,
        generator: torch.Generator | None = None,
    ) -> list[Track]:
        """B objects' estimates in this frame, each warm-started from its previous one.

        The flow starts at ``config.start`` from points between prior draws and the previous
        estimate's poses (``perception.methods.flow.warm_start``) and integrates
        ``config.steps`` steps for ``config.num_candidates`` candidates; fusion, size and a
        box's refinement are :meth:`estimate_batch`'s. A track is lost when too few observed
        points lie in the estimated box, or when its median log-likelihood falls more than
        ``config.max_likelihood_drop`` below its reference; that object is then estimated
        from scratch (``reinitialised``, with the reason). ``previous``: per object, its
        last :class:`Track` or an estimate (e.g. from :meth:`estimate_batch`), in this
        frame's camera frame (``PoseEstimate.in_camera`` moves a world-frame one).
        """
        start = time.perf_counter()
        if not isinstance(config, TrackConfig):
            raise ValueError(f"config must be a TrackConfig, got {type(config).__name__}")
        # TrackConfig checked its counts; these are the options estimate_batch checks.
        self._check_options(1, 1, "euler", likelihood, fusion, generator)
        self._check_batch(points_cam, categories)
        sample_near = getattr(self.method, "sample_near", None)
        if sample_near is None:
            raise ValueError(
                f"the method {self.meta.method!r} has no warm start; tracking needs the "
                "flow on SO(3) x R^3 ('rfm')"
            )
        previous = self._checked_previous(previous, categories)
        points, cond, centroid, timing = self._encode(points_cam, categories, generator)
        anchors = [
            p.estimate.T_cam_obj[None]
            if config.anchors == "fused"
            else p.estimate.samples_T_cam_obj
            for p in previous
        ]
        count = max(len(a) for a in anchors)
        # Objects with fewer anchors repeat theirs: the same mixture, one batched solve.
        T_prev = np.stack([np.resize(a, (count, 4, 4)) if len(a) < count else a for a in anchors])
        with torch.no_grad():
            tick = time.perf_counter()
            R_prev = torch.from_numpy(T_prev[..., :3, :3]).to(cond.dtype)
            t_prev = self.model.from_camera(
                torch.from_numpy(T_prev[..., :3, 3]).to(cond.dtype), centroid[:, None]
            )
            cand = _on_cpu(
                sample_near(
                    self.model,
                    cond,
                    R_prev,
                    t_prev,
                    num_candidates=config.num_candidates,
                    start=config.start,
                    config=SamplerConfig(steps=config.steps, likelihood=likelihood),
                    generator=generator,
                )
            )
            timing["sample"] = _ms(tick)
        tracked = self._finish(cand, points, cond, centroid, categories, fusion, timing, start)
        results: list[Track] = []
        lost: dict[int, LostReason] = {}
        for b, estimate in enumerate(tracked):
            share = self._inlier_share(points[b], estimate, config)
            median = float(np.median(estimate.log_likelihoods))
            reference = previous[b].reference_log_likelihood
            if math.isnan(reference):
                reference = median
            if share < config.min_inlier_share:
                lost[b] = "points_outside"
            elif median < reference - config.max_likelihood_drop:
                lost[b] = "likelihood"
            results.append(Track(estimate, inlier_share=share, reference_log_likelihood=reference))
        if lost:
            fresh = self.estimate_batch(
                [points_cam[b] for b in lost],
                [categories[b] for b in lost],
                num_candidates=config.reinit_candidates,
                steps=config.reinit_steps,
                likelihood=likelihood,
                fusion=fusion,
                generator=generator,
            )
            for (b, reason), estimate in zip(lost.items(), fresh, strict=True):
                results[b] = Track(
                    estimate,
                    inlier_share=self._inlier_share(points[b], estimate, config),
                    reference_log_likelihood=math.nan,
                    reinitialised=True,
                    lost_reason=reason,
                )
        total = _ms(start)
        return [
            replace(
                r, estimate=replace(r.estimate, timing_ms={**r.estimate.timing_ms, "total": total})
            )
            for r in results
        ]

    @staticmethod
    def _inlier_share(points: torch.Tensor, estimate: PoseEstimate, config: TrackConfig) -> float:
        return inlier_share(
            points.double().numpy(), estimate.T_cam_obj, estimate.size, margin=config.box_margin_m
        )

    def _checked_previous(
        self, previous: Sequence[PoseEstimate | Track], categories: Sequence[str]
    ) -> list[Track]:
        try:
            count = len(previous)
        except TypeError as err:
            raise ValueError(f"previous must be a sequence of estimates ({err})") from err
        if count != len(categories):
            raise ValueError(f"got {len(categories)} objects but {count} previous estimates")
        out = []
        for b, item in enumerate(previous):
            if isinstance(item, PoseEstimate):
                item = Track(item, inlier_share=math.nan, reference_log_likelihood=math.nan)
            if not isinstance(item, Track):
                raise ValueError(
                    f"object {b}: previous must be a PoseEstimate or a Track, got "
                    f"{type(item).__name__}"
                )
            if item.estimate.frame != "cam":
                raise ValueError(
                    f"object {b}: the previous estimate is in the {item.estimate.frame} frame; "
                    "give it in this frame's camera frame (PoseEstimate.in_camera)"
                )
            if item.estimate.category != categories[b]:
                raise ValueError(
                    f"object {b}: the previous estimate is of a {item.estimate.category!r}, "
                    f"this frame names {categories[b]!r}"
                )
            out.append(item)
        return out

    def _encode(
        self,
        points_cam: Sequence[np.ndarray],
        categories: Sequence[str],
        generator: torch.Generator | None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, dict[str, float]]:
        """Checked, subsampled points (B, P, 3), their condition (B, C), centroid (B, 3) and
        the timing so far."""
        cat_index = torch.tensor([self._index_of(c) for c in categories])
        points = torch.stack(
            [
                self._subsample(self._checked_points(p, i), generator)
                for i, p in enumerate(points_cam)
            ]
        )
        timing: dict[str, float] = {}
        with torch.no_grad():
            tick = time.perf_counter()
            points_n, centroid = self.model.normalise(points.to(self.device))
            cond = self.model.condition(points_n, cat_index.to(self.device))
            timing["encode"] = _ms(tick)
        # The centroid maps candidates back to the camera, on the CPU with them.
        return points, cond, centroid.cpu(), timing

    def _finish(
        self,
        cand: Candidates,
        points: torch.Tensor,
        cond: torch.Tensor,
        centroid: torch.Tensor,
        categories: Sequence[str],
        fusion: FusionConfig,
        timing: dict[str, float],
        start: float,
    ) -> list[PoseEstimate]:
        """Candidates -> estimates: fused (symmetry-aware), sized, a box refined."""
        with torch.no_grad():
            tick = time.perf_counter()
            fused = [
                fuse(
                    cand.R[b],
                    cand.t[b],
                    None if cand.log_likelihood is None else cand.log_likelihood[b],
                    symmetry=self.meta.symmetries[categories[b]],
                    config=fusion,
                )
                for b in range(len(categories))
            ]
            R_fused = torch.stack([f.R for f in fused])
            t_fused = torch.stack([f.t for f in fused])
            sizes = self._size(cond, R_fused)
            # An object may have more symmetry than its category (a box whose short sides
            # tie): the estimated size decides, and its candidates are fused again with it.
            groups = [
                symmetry_from_size(self.meta.symmetries[name], sizes[b].double().numpy())
                for b, name in enumerate(categories)
            ]
            refuse = [
                b for b, name in enumerate(categories) if groups[b] != self.meta.symmetries[name]
            ]
            for b in refuse:
                again = fuse(
                    cand.R[b],
                    cand.t[b],
                    None if cand.log_likelihood is None else cand.log_likelihood[b],
                    symmetry=groups[b],
                    config=fusion,
                )
                R_fused[b], t_fused[b] = again.R, again.t
            if refuse:
                sizes[refuse] = self._size(cond[refuse], R_fused[refuse])
        T_fused = _homogeneous(R_fused, self.model.to_camera(t_fused, centroid))
        t_cam = self.model.to_camera(cand.t, centroid[:, None])
        T_samples = _homogeneous(cand.R, t_cam)
        boxes = [b for b, name in enumerate(categories) if fusion.refine_boxes and name in BOXES]
        for b in boxes:
            fit = refine_box_pose(points[b].double().numpy(), T_fused[b], sizes[b].double().numpy())
            if fit.accepted:
                # The candidates move rigidly with the fused pose (about its centre).
                T_samples[b] = fit.T_cam_obj @ np.linalg.inv(T_fused[b]) @ T_samples[b]
                T_fused[b] = fit.T_cam_obj
        if boxes:
            with torch.no_grad():
                R_boxes = torch.from_numpy(T_fused[boxes, :3, :3]).to(cond.dtype)
                sizes[boxes] = self._size(cond[boxes], R_boxes)
        timing["fuse"] = _ms(tick)
        if cand.log_likelihood is None:
            log_lik = np.full(cand.t.shape[:2], np.nan)
        else:
            # Densities in metres: t_cam = c + scale * t has Jacobian scale^3.
            shift = 3.0 * math.log(self.model.cfg.metric_scale)
            log_lik = cand.log_likelihood.double().numpy() - shift
        timing["total"] = _ms(start)
        return [
            PoseEstimate(
                category=name,
                symmetry=groups[b],
                T_frame_obj=T_fused[b],
                size=sizes[b].double().numpy(),
                samples_T_frame_obj=T_samples[b],
                log_likelihoods=log_lik[b],
                frame="cam",
                timing_ms=dict(timing),
            )
            for b, name in enumerate(categories)
        ]

    def _size(self, cond: torch.Tensor, R: torch.Tensor) -> torch.Tensor:
        """The scale network's extents (B, 3), on the CPU, of conditions (B, C) on the
        networks' device at CPU rotations (B, 3, 3)."""
        return self.model.size(cond, R.to(cond.device)).cpu()

    # -- input checks -------------------------------------------------------------------
    def _index_of(self, category: str) -> int:
        if not isinstance(category, str):
            raise ValueError(
                f"a category is a name (str), got {category!r} ({type(category).__name__})"
            )
        if category not in self._category_index:
            raise ValueError(
                f"unknown category {category!r}; this model knows {list(self.categories)}"
            )
        return self._category_index[category]

    @staticmethod
    def _check_options(
        num_candidates: int,
        steps: int,
        solver: str,
        likelihood: str,
        fusion: FusionConfig,
        generator: torch.Generator | None = None,
    ) -> None:
        for name, value, most in (
            ("num_candidates", num_candidates, MAX_CANDIDATES),
            ("steps", steps, MAX_STEPS),
        ):
            # bool is an int and 5.0 compares equal to 5: neither is a count.
            if isinstance(value, bool) or not isinstance(value, numbers.Integral):
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
            if not 1 <= value <= most:
                raise ValueError(f"{name} must be an integer >= 1 (at most {most}), got {value}")
        if solver not in ("euler", "midpoint"):
            raise ValueError(f"unknown solver {solver!r}; expected 'euler' or 'midpoint'")
        if likelihood not in ("hutchinson", "exact", "none"):
            raise ValueError(
                f"unknown likelihood {likelihood!r}; expected 'hutchinson', 'exact' or 'none'"
            )
        if not isinstance(fusion, FusionConfig):
            raise ValueError(f"fusion must be a FusionConfig, got {type(fusion).__name__}")
        if likelihood == "none" and fusion.method == "likelihood":
            raise ValueError("fusion 'likelihood' needs likelihood 'hutchinson' or 'exact'")
        if generator is not None and not isinstance(generator, torch.Generator):
            raise ValueError(
                f"generator must be a torch.Generator or None, got {type(generator).__name__}"
            )

    @staticmethod
    def _check_batch(points_cam: Sequence[np.ndarray], categories: Sequence[str]) -> None:
        if isinstance(categories, str):
            raise ValueError(
                f"categories must be a sequence of names, got the string {categories!r} "
                "(estimate() takes one object and one name)"
            )
        if isinstance(points_cam, np.ndarray) and points_cam.ndim == 2:
            raise ValueError(
                f"points_cam must be one (N, 3) array per object, got a single array of shape "
                f"{points_cam.shape} (estimate() takes one object)"
            )
        try:
            num_clouds, num_names = len(points_cam), len(categories)
        except TypeError as err:
            raise ValueError(f"points_cam and categories must be sequences ({err})") from err
        if num_clouds != num_names:
            raise ValueError(f"got {num_clouds} point clouds but {num_names} categories")
        if num_clouds == 0:
            raise ValueError("estimate_batch needs at least one object")

    @staticmethod
    def _checked_points(points_cam: np.ndarray, index: int) -> np.ndarray:
        """(N, 3) float64 copy of one object's points, or a ValueError saying what is wrong:
        not numbers, not (N, 3), too few, not finite, or not metres of a tabletop object."""
        where = f"object {index}"
        if isinstance(points_cam, torch.Tensor):
            points_cam = points_cam.detach().cpu().numpy()
        try:
            raw = np.asarray(points_cam)
            # Integers are accepted (the range check below catches millimetres); booleans,
            # complex numbers, strings and dates are not coordinates.
            if raw.dtype.kind not in "iufO":
                raise TypeError(f"dtype {raw.dtype}")
            points = raw.astype(np.float64)
        except (TypeError, ValueError) as err:
            raise ValueError(
                f"{where}: points_cam must be an (N, 3) array of real numbers (metres): {err}"
            ) from err
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"{where}: points_cam must have shape (N, 3), got {points.shape}")
        if len(points) < MIN_POINTS:
            raise ValueError(f"{where}: {len(points)} points; at least {MIN_POINTS} are needed")
        if not np.isfinite(points).all():
            raise ValueError(f"{where}: points_cam contains NaN or infinite coordinates")
        reach = float(np.abs(points).max())
        extent = float((points.max(axis=0) - points.min(axis=0)).max())
        if reach > MAX_COORDINATE_M or extent > MAX_EXTENT_M:
            raise ValueError(
                f"{where}: points_cam reach {reach:.4g} m from the camera and span {extent:.4g} "
                f"m; a tabletop object lies within {MAX_COORDINATE_M:g} m and spans under "
                f"{MAX_EXTENT_M:g} m. Are they in millimetres? points_cam is in metres"
            )
        if extent < MIN_EXTENT_M:
            raise ValueError(
                f"{where}: points_cam span {extent:.2g} m, under {1e3 * MIN_EXTENT_M:g} mm: the "
                "points are (nearly) one point"
            )
        return points

    def _subsample(self, points: np.ndarray, generator: torch.Generator | None) -> torch.Tensor:
        """(N, 3) -> (P, 3) float32: without replacement when N >= P, with it otherwise."""
        num, target = len(points), self.model.cfg.num_points
        if num >= target:
            index = torch.randperm(num, generator=generator)[:target]
        else:
            index = torch.randint(0, num, (target,), generator=generator)
        return torch.from_numpy(points).float()[index]


def _on_cpu(candidates: Candidates) -> Candidates:
    """The candidates on the CPU, where fusion and the records take them (no copy there)."""
    ll = candidates.log_likelihood
    return Candidates(
        R=candidates.R.cpu(), t=candidates.t.cpu(), log_likelihood=None if ll is None else ll.cpu()
    )


def _ms(since: float) -> float:
    return 1000.0 * (time.perf_counter() - since)
