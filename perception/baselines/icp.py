"""Classical baseline, no learning: align a category template to the observed points.

For one object's masked depth points (camera frame) and its category's template (surface
points with normals in the canonical frame, nominal extents), the estimator

1. builds initial rotations from the principal axes of the observed points: every
   assignment of the template's axes to them (the 24 rotations of the cube group), cut
   down by the category's symmetry (one per coset of a discrete group, one per axis
   direction for a continuous axis) and, where the yaw about z matters, several yaws;
2. screens them with a few ICP iterations and refines the best ``num_candidates``;
3. keeps the candidate of lowest residual.

The ICP is two-way and trimmed. Observed points pull on the template through point-to-plane
residuals (the template's normal at the nearest template point), which a finite sampling of
the template does not bias. The template points the camera should see (facing it and in
front in a coarse z-buffer) pull on their nearest observed points point-to-point: that
direction pins down the size, since a template too large leaves visible surface where
nothing was observed. Its nearest-neighbour distances are noisy (the observed points are a
finite sample too), so it gets a small weight: enough to fix the outline, not to drown the
point-to-plane term. Each iteration is one Gauss-Newton step in rotation, translation and
per-axis scale (one scale across a continuous symmetry axis, whose cross-section is
round). A weak prior on the aspect (each axis' scale over the mean scale) keeps the
template's proportions along axes the view does not span (the depth of a box seen
face-on). The size is the fitted per-axis scale times the template's extents.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from perception.baselines.hypotheses import exp_so3, hat, initial_rotations, principal_axes
from perception.baselines.template import CategoryTemplate
from perception.estimator import MIN_POINTS, PoseEstimate
from perception.symmetry import Symmetry


@dataclass(frozen=True)
class IcpConfig:
    """Settings of the ICP baseline."""

    num_points: int = 384
    """Observed points (a seeded random subset) that pull on the template."""
    num_visible: int = 384
    """Visible template points (an even subset) that pull on the observed points."""
    screen_iterations: int = 3
    """ICP iterations every initial rotation gets before the screening."""
    iterations: int = 30
    """ICP iterations of each candidate kept after the screening (screening included)."""
    yaws_per_quarter: int = 2
    """Initial yaws about the object's z per quarter turn (2: every 45 deg), for categories
    without a continuous axis; the cube group already holds the quarter turns."""
    visible_weight: float = 0.1
    """Weight of the visible-template term against the observed-points term."""
    trim: float = 0.9
    """Fraction of correspondences kept in each direction (the nearest ones)."""
    aspect_std: float = 1.0
    """Prior std of log(axis scale / mean scale), against the residuals' ``noise_std``."""
    scale_bounds: tuple[float, float] = (0.4, 2.5)
    """Bounds on each axis' scale relative to the template's nominal size."""
    noise_std: float = 0.003
    """Residual std (m) of the Gaussian model behind the costs and log-likelihoods."""
    seed: int = 0
    """Seed of the observed-point subset."""


@dataclass
class _Fit:
    R: np.ndarray  # (3, 3) object -> camera
    t: np.ndarray  # (3,) metres
    scale: np.ndarray  # (3,) per-axis factor on the template
    cost: float = np.inf  # mean squared residuals of both directions + aspect prior, m^2


def _scale_basis(symmetry: Symmetry) -> np.ndarray:
    """(3, k) map from the k free scale parameters to the three axes' scales."""
    axis = np.abs(np.asarray(symmetry.axis, dtype=np.float64))
    if symmetry.kind == "axis" and np.count_nonzero(axis > 1e-9) == 1:
        along = (axis > 0.5).astype(np.float64)
        return np.stack([1.0 - along, along], axis=1)
    return np.eye(3)


def _visible(model: np.ndarray, normals: np.ndarray, spacing: float) -> np.ndarray:
    """(P,) mask of model points (camera frame) the camera at the origin would see.

    A point must face the camera and lie near the front of its cell of a z-buffer whose
    cells span about two template spacings at the object's depth.
    """
    facing = np.einsum("ij,ij->i", normals, model) < 0
    depth = np.maximum(model[:, 2], 1e-6)
    cell = 2.0 * spacing / np.median(depth)
    ij = np.floor(model[:, :2] / depth[:, None] / cell).astype(np.int64)
    ij -= ij.min(axis=0)
    _, inverse = np.unique(ij[:, 0] * (ij[:, 1].max() + 1) + ij[:, 1], return_inverse=True)
    front = np.full(inverse.max() + 1, np.inf)
    np.minimum.at(front, inverse[facing], depth[facing])
    return facing & (depth <= front[inverse] + 2.0 * spacing)


def _trimmed(d: np.ndarray, keep: float) -> np.ndarray:
    return d <= np.quantile(d, keep)


@dataclass(frozen=True)
class _Context:
    """One object's observation and its category's template, shared by all candidates."""

    pts: np.ndarray  # (N, 3) observed points, camera frame
    obs_tree: cKDTree  # over all the observed points
    tpl: CategoryTemplate
    tpl_tree: cKDTree  # over tpl.points_obj


class IcpEstimator:
    """Template alignment by PCA initialisation + two-way ICP with per-axis scale.

    ``templates`` maps a category name to its ``CategoryTemplate`` (canonical frame).
    """

    def __init__(
        self, templates: Mapping[str, CategoryTemplate], config: IcpConfig | None = None
    ) -> None:
        self.templates = dict(templates)
        self.config = config or IcpConfig()
        self._trees = {name: cKDTree(tpl.points_obj) for name, tpl in self.templates.items()}
        self._hypotheses = {
            name: initial_rotations(tpl.symmetry, self.config.yaws_per_quarter)
            for name, tpl in self.templates.items()
        }

    @property
    def categories(self) -> tuple[str, ...]:
        """The categories this estimator has templates for."""
        return tuple(self.templates)

    def estimate(
        self, points_cam: np.ndarray, category: str, *, num_candidates: int = 8
    ) -> PoseEstimate:
        """Estimate the pose and size of one object.

        points_cam: (N, 3) metres, camera frame, the object's masked depth points.
        Returns the learned estimator's ``PoseEstimate``: the fused pose is the best
        candidate; the samples are the ``M <= num_candidates`` refined candidates, best
        first. Their ``log_likelihoods`` are scores, not densities over poses: a Gaussian
        log-likelihood of the mean squared residual per point (aspect prior included),
        ``-cost / (2 noise_std^2)``, up to a constant.
        """
        start = time.perf_counter()
        if num_candidates < 1:
            raise ValueError(f"num_candidates must be >= 1, got {num_candidates}")
        cfg = self.config
        ctx = self._context(points_cam, category)
        pts = ctx.pts
        E = principal_axes(pts)
        fits = [self._initial_fit(ctx, E @ Q) for Q in self._hypotheses[category]]
        for fit in fits:
            self._refine(fit, ctx, cfg.screen_iterations)
        timing = {"screen": 1e3 * (time.perf_counter() - start)}
        fits = sorted(fits, key=lambda f: f.cost)[:num_candidates]
        for fit in fits:
            self._refine(fit, ctx, cfg.iterations - cfg.screen_iterations)
        fits.sort(key=lambda f: f.cost)
        timing["refine"] = 1e3 * (time.perf_counter() - start) - timing["screen"]
        samples = np.tile(np.eye(4), (len(fits), 1, 1))
        for k, fit in enumerate(fits):
            samples[k, :3, :3], samples[k, :3, 3] = fit.R, fit.t
        costs = np.array([f.cost for f in fits])
        return PoseEstimate(
            category=category,
            symmetry=ctx.tpl.symmetry,
            T_frame_obj=samples[0].copy(),
            size=fits[0].scale * ctx.tpl.size,
            samples_T_frame_obj=samples,
            log_likelihoods=-0.5 * costs / cfg.noise_std**2,
            frame="cam",
            timing_ms={**timing, "total": 1e3 * (time.perf_counter() - start)},
        )

    def estimate_batch(
        self,
        points_cam: Sequence[np.ndarray],
        categories: Sequence[str],
        *,
        num_candidates: int = 8,
        generator: object = None,
    ) -> list[PoseEstimate]:
        """``estimate`` for each object of a scene, in order (no batching: the
        ``perception.estimator.Estimator`` protocol). ``generator`` is accepted for that
        protocol and not drawn from: ICP is deterministic (its one subsampling is seeded by
        ``IcpConfig.seed``)."""
        if len(points_cam) != len(categories):
            raise ValueError(f"got {len(points_cam)} point clouds but {len(categories)} categories")
        return [
            self.estimate(p, c, num_candidates=num_candidates)
            for p, c in zip(points_cam, categories)
        ]

    def track(
        self, points_cam: np.ndarray, category: str, previous: PoseEstimate, *, iterations: int = 10
    ) -> PoseEstimate:
        """The classical tracker: ICP started from the previous frame's pose and size.

        ``previous`` (a camera-frame estimate in this frame's camera frame, e.g. this
        estimator's or the learned one's) gives the starting rotation and translation and
        the per-axis scale (its size over the template's); ``iterations`` Gauss-Newton
        steps refine them. One sample, the refined pose; its log-likelihood
        the same residual score as :meth:`estimate`'s.
        """
        start = time.perf_counter()
        if not isinstance(previous, PoseEstimate) or previous.frame != "cam":
            raise ValueError("previous must be a camera-frame PoseEstimate")
        if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 1:
            raise ValueError(f"iterations must be an integer >= 1, got {iterations!r}")
        cfg = self.config
        ctx = self._context(points_cam, category)
        tpl = ctx.tpl
        scale = np.clip(np.asarray(previous.size) / tpl.size, *cfg.scale_bounds)
        T = previous.T_cam_obj
        fit = _Fit(R=T[:3, :3].copy(), t=T[:3, 3].copy(), scale=scale)
        self._refine(fit, ctx, iterations)
        sample = np.eye(4)
        sample[:3, :3], sample[:3, 3] = fit.R, fit.t
        return PoseEstimate(
            category=category,
            symmetry=tpl.symmetry,
            T_frame_obj=sample,
            size=fit.scale * tpl.size,
            samples_T_frame_obj=sample[None].copy(),
            log_likelihoods=np.array([-0.5 * fit.cost / cfg.noise_std**2]),
            frame="cam",
            timing_ms={"total": 1e3 * (time.perf_counter() - start)},
        )

    def _context(self, points_cam: np.ndarray, category: str) -> _Context:
        """One object's checked points (subsampled to ``num_points``), the tree over all
        of them and its category's template."""
        if category not in self.templates:
            raise KeyError(f"no template for category {category!r}")
        pts = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
        # The same input contract as the learned estimator, so benchmarks skip the same objects.
        if len(pts) < MIN_POINTS:
            raise ValueError(f"{len(pts)} points; at least {MIN_POINTS} are needed")
        if not np.all(np.isfinite(pts)):
            raise ValueError("points_cam contains NaN or infinite coordinates")
        # Every point serves as a target of the visible template: a sparser target set
        # would pull the template's outline inwards by about half its spacing.
        obs_tree = cKDTree(pts)
        if len(pts) > self.config.num_points:
            rng = np.random.default_rng(self.config.seed)
            pts = pts[rng.choice(len(pts), self.config.num_points, replace=False)]
        return _Context(pts, obs_tree, self.templates[category], self._trees[category])

    def _initial_fit(self, ctx: _Context, R: np.ndarray) -> _Fit:
        """Start a candidate at rotation R: uniform scale and centre from the visible part."""
        tpl, centroid = ctx.tpl, ctx.pts.mean(axis=0)
        vis = _visible(tpl.points_obj @ R.T + centroid, tpl.normals_obj @ R.T, tpl.spacing)
        if vis.sum() < 4:
            vis[:] = True
        seen = tpl.points_obj[vis] @ R.T
        spread = np.sqrt(np.trace(np.cov(ctx.pts.T)) / max(np.trace(np.cov(seen.T)), 1e-12))
        s = float(np.clip(spread, *self.config.scale_bounds))
        return _Fit(R=R, t=centroid - s * seen.mean(axis=0), scale=np.full(3, s))

    def _refine(self, fit: _Fit, ctx: _Context, iters: int) -> None:
        """Run up to ``iters`` Gauss-Newton ICP steps on ``fit`` in place; update its cost."""
        B = _scale_basis(ctx.tpl.symmetry)
        for _ in range(iters):
            H, g = self._normal_equations(fit, ctx, B)
            H[np.diag_indices_from(H)] *= 1.0 + 1e-4  # Levenberg damping for flat directions
            step = np.linalg.solve(H + 1e-12 * np.eye(len(H)), g)
            fit.R = exp_so3(step[:3]) @ fit.R
            fit.t = fit.t + step[3:6]
            fit.scale = np.clip(fit.scale + B @ step[6:], *self.config.scale_bounds)
            if np.abs(step[:3]).max() < 1e-5 and np.abs(step[3:]).max() < 1e-6:
                break
        self._normal_equations(fit, ctx, B)

    def _normal_equations(
        self, fit: _Fit, ctx: _Context, B: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Gauss-Newton system ``H x = g`` in x = (rotation vector, translation, scale
        parameters) at ``fit``: H (6+k, 6+k), g (6+k,). Sets ``fit.cost``."""
        cfg, tpl, s, R, t = self.config, ctx.tpl, fit.scale, fit.R, fit.t
        # Observed -> template, point-to-plane. The nearest template point is searched in
        # the unscaled template frame, which is close enough while the aspect stays mild.
        _, j = ctx.tpl_tree.query(((ctx.pts - t) @ R) / s)
        p = tpl.points_obj[j]
        n_obj = tpl.normals_obj[j] / s
        n_obj /= np.linalg.norm(n_obj, axis=1, keepdims=True)
        a = (p * s) @ R.T
        n_cam = n_obj @ R.T
        diff = ctx.pts - t - a
        keep = _trimmed(np.linalg.norm(diff, axis=1), cfg.trim)
        r = np.einsum("ij,ij->i", n_cam, diff)[keep]
        J = np.concatenate([np.cross(a, n_cam), n_cam, (n_obj * p) @ B], axis=1)[keep]
        H, g = J.T @ J / len(r), J.T @ r / len(r)
        cost = float(np.mean(r**2))
        # Visible template -> observed, point-to-point.
        model = (tpl.points_obj * s) @ R.T + t
        normals = (tpl.normals_obj / s) @ R.T
        vis = np.flatnonzero(_visible(model, normals, tpl.spacing * float(s.mean())))
        if len(vis) < 4:  # a pose that shows the camera nothing explains nothing
            cost = np.inf
        else:
            vis = vis[np.linspace(0, len(vis) - 1, min(len(vis), cfg.num_visible)).astype(int)]
            d, i = ctx.obs_tree.query(model[vis])
            keep = _trimmed(d, cfg.trim)
            vis, i = vis[keep], i[keep]
            e = (ctx.obs_tree.data[i] - model[vis]).reshape(-1)
            a = model[vis] - t
            Jb = np.concatenate(
                [
                    -hat(a),
                    np.broadcast_to(np.eye(3), (len(vis), 3, 3)),
                    (R[None] * tpl.points_obj[vis][:, None, :]) @ B,
                ],
                axis=2,
            ).reshape(-1, J.shape[1])
            wb = cfg.visible_weight / len(vis)
            H += wb * Jb.T @ Jb
            g += wb * Jb.T @ e
            cost += wb * float(e @ e)
        # Aspect prior on log(s_k / geometric mean of s), in the residuals' units.
        weight = (cfg.noise_std / cfg.aspect_std) ** 2
        C = np.eye(3) - 1.0 / 3.0
        ep = C @ np.log(s)
        Jp = C @ np.diag(1.0 / s) @ B
        H[6:, 6:] += weight * Jp.T @ Jp
        g[6:] -= weight * Jp.T @ ep
        fit.cost = cost + weight * float(ep @ ep)
        return H, g
