"""The estimator API: masked object points in, a pose distribution and a fused pose out.

``PoseEstimator.from_checkpoint(path).estimate(points_cam, category)`` draws M pose
candidates from the generative model, scores each by its log-likelihood, fuses them into
one pose (symmetry-aware) and predicts the box size. ``estimate_batch`` does the same for
every object of a scene in one batched solve.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from perception.checkpoint import CheckpointMeta, load_checkpoint
from perception.fusion import DEFAULT_FUSION, FusionConfig, fuse
from perception.methods import LikelihoodMode, SamplerConfig, get_method
from perception.networks import RFMPoseModel
from perception.solver import SolverMethod
from perception.symmetry import Symmetry

__all__ = ["MIN_POINTS", "PoseEstimate", "PoseEstimator"]

MIN_POINTS = 32
"""Fewer masked points than this carry too little shape to estimate a pose from."""


@dataclass(frozen=True)
class PoseEstimate:
    """One object's estimate; numpy float64, metres. Frames as named, unless ``frame`` says
    the estimate was moved to another frame by :meth:`transformed`."""

    category: str
    """Category name."""
    symmetry: Symmetry
    """The category's symmetry: poses differing by it are the same estimate."""
    T_cam_obj: np.ndarray
    """(4, 4) fused pose, canonical object frame -> camera (or ``frame``)."""
    size: np.ndarray
    """(3,) bounding-box extents (x, y, z) of the canonical frame, metres."""
    samples_T_cam_obj: np.ndarray  # noqa: N815 (frame-named, as the contract spells it)
    """(M, 4, 4) every sampled candidate pose."""
    log_likelihoods: np.ndarray
    """(M,) log density of each candidate (w.r.t. Haar volume x metres^3 of the camera
    frame); NaN when the estimate was made without likelihoods."""
    timing_ms: dict[str, float] = field(default_factory=dict)
    """Wall time of the stages of the call that produced this estimate, milliseconds:
    'encode', 'sample' (likelihood included), 'fuse' (with the size), 'total'; for a batch,
    the whole batch's."""
    frame: str = "cam"
    """The frame the poses are expressed in: 'cam', or the target of :meth:`transformed`."""

    def transformed(self, T_world_cam: np.ndarray, *, frame: str = "world") -> PoseEstimate:
        """The same estimate with every pose premultiplied by ``T_world_cam`` (4, 4), so
        that ``T_cam_obj`` and ``samples_T_cam_obj`` hold ``T_world_obj``."""
        T_world_cam = np.asarray(T_world_cam, dtype=np.float64)
        if T_world_cam.shape != (4, 4):
            raise ValueError(f"T_world_cam must be (4, 4), got {T_world_cam.shape}")
        return replace(
            self,
            T_cam_obj=T_world_cam @ self.T_cam_obj,
            samples_T_cam_obj=T_world_cam @ self.samples_T_cam_obj,
            frame=frame,
        )


def _homogeneous(R: torch.Tensor, t: torch.Tensor) -> np.ndarray:
    """R: (..., 3, 3), t: (..., 3) -> (..., 4, 4) float64."""
    T = np.zeros((*R.shape[:-2], 4, 4))
    T[..., :3, :3] = R.double().numpy()
    T[..., :3, 3] = t.double().numpy()
    T[..., 3, 3] = 1.0
    return T


class PoseEstimator:
    """A trained model with its categories, symmetries and sampling method."""

    def __init__(self, model: RFMPoseModel, meta: CheckpointMeta) -> None:
        self.model = model.eval().requires_grad_(False)
        self.meta = meta
        self.method = get_method(meta.method)
        self._category_index = {name: i for i, name in enumerate(meta.categories)}

    @classmethod
    def from_checkpoint(cls, path: str | Path) -> PoseEstimator:
        """Loads a checkpoint directory or a ``NAME.safetensors`` / ``NAME.json`` pair."""
        return cls(*load_checkpoint(path))

    @property
    def categories(self) -> tuple[str, ...]:
        return self.meta.categories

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
        self._check_options(num_candidates, steps, solver, likelihood, fusion)
        if len(points_cam) != len(categories):
            raise ValueError(f"got {len(points_cam)} point clouds but {len(categories)} categories")
        if len(points_cam) == 0:
            raise ValueError("estimate_batch needs at least one object")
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
            points_n, centroid = self.model.normalise(points)
            cond = self.model.condition(points_n, cat_index)
            timing["encode"] = _ms(tick)
            tick = time.perf_counter()
            config = SamplerConfig(steps=steps, solver=solver, likelihood=likelihood)
            cand = self.method.sample(
                self.model, cond, num_candidates=num_candidates, config=config, generator=generator
            )
            timing["sample"] = _ms(tick)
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
            sizes = self.model.size(cond, R_fused)
            timing["fuse"] = _ms(tick)
        t_cam = self.model.to_camera(cand.t, centroid[:, None])
        if cand.log_likelihood is None:
            log_lik = np.full(cand.t.shape[:2], np.nan)
        else:
            # Densities in metres: t_cam = c + scale * t has Jacobian scale^3.
            shift = 3.0 * math.log(self.model.cfg.metric_scale)
            log_lik = cand.log_likelihood.double().numpy() - shift
        T_fused = _homogeneous(R_fused, self.model.to_camera(t_fused, centroid))
        T_samples = _homogeneous(cand.R, t_cam)
        timing["total"] = _ms(start)
        return [
            PoseEstimate(
                category=name,
                symmetry=self.meta.symmetries[name],
                T_cam_obj=T_fused[b],
                size=sizes[b].double().numpy(),
                samples_T_cam_obj=T_samples[b],
                log_likelihoods=log_lik[b],
                timing_ms=dict(timing),
            )
            for b, name in enumerate(categories)
        ]

    # -- input checks -------------------------------------------------------------------
    def _index_of(self, category: str) -> int:
        if category not in self._category_index:
            raise ValueError(
                f"unknown category {category!r}; this model knows {list(self.categories)}"
            )
        return self._category_index[category]

    @staticmethod
    def _check_options(
        num_candidates: int, steps: int, solver: str, likelihood: str, fusion: FusionConfig
    ) -> None:
        if int(num_candidates) != num_candidates or num_candidates < 1:
            raise ValueError(f"num_candidates must be an integer >= 1, got {num_candidates}")
        if int(steps) != steps or steps < 1:
            raise ValueError(f"steps must be an integer >= 1, got {steps}")
        if solver not in ("euler", "midpoint"):
            raise ValueError(f"unknown solver {solver!r}; expected 'euler' or 'midpoint'")
        if likelihood not in ("hutchinson", "exact", "none"):
            raise ValueError(
                f"unknown likelihood {likelihood!r}; expected 'hutchinson', 'exact' or 'none'"
            )
        if likelihood == "none" and fusion.method == "likelihood":
            raise ValueError("fusion 'likelihood' needs likelihood 'hutchinson' or 'exact'")

    @staticmethod
    def _checked_points(points_cam: np.ndarray, index: int) -> np.ndarray:
        points = np.asarray(points_cam, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(
                f"object {index}: points_cam must have shape (N, 3), got {points.shape}"
            )
        if len(points) < MIN_POINTS:
            raise ValueError(
                f"object {index}: {len(points)} points; at least {MIN_POINTS} are needed"
            )
        if not np.isfinite(points).all():
            raise ValueError(f"object {index}: points_cam contains NaN or infinite coordinates")
        return points

    def _subsample(self, points: np.ndarray, generator: torch.Generator | None) -> torch.Tensor:
        """(N, 3) -> (P, 3) float32: without replacement when N >= P, with it otherwise."""
        num, target = len(points), self.model.cfg.num_points
        if num >= target:
            index = torch.randperm(num, generator=generator)[:target]
        else:
            index = torch.randint(0, num, (target,), generator=generator)
        return torch.from_numpy(points).float()[index]


def _ms(since: float) -> float:
    return 1000.0 * (time.perf_counter() - since)
