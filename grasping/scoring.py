"""Templates through a pose distribution: world grasp candidates and their robustness.

Every template under every generating pose gives a world grasp,
``T_world_grasp = T_world_obj @ T_obj_grasp``. A candidate's robustness is the weighted
fraction of the estimate's pose samples under which it still closes on the object where
the template expects to touch it: expressed in sample j's object frame,
``T_objj_grasp = inv(T_world_objj) @ T_world_grasp``, it must pass the probe test of
``grasping.contact`` and find both contacts within a tolerance of the template's. Separately,
the hand's swept volume from the pre-grasp to the grasp is checked against the observed
points of everything else (table, other objects) and against the support plane, which also
holds where the camera saw no table.

Shapes: G templates, K generating poses, M pose samples, C candidates, N scene points.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch

from grasping.contact import check_closure
from grasping.frames import invert
from grasping.gripper import swept_boxes
from grasping.shapes import ShapePrior
from grasping.support import Plane, meets_plane
from grasping.templates import GraspTemplates

WeightScheme = Literal["rank", "softmax", "uniform"]


def sample_weights(
    log_likelihoods: np.ndarray, *, scheme: WeightScheme = "rank", temperature: float = 1.0
) -> np.ndarray:
    """(M,) non-negative weights summing to 1 for M pose samples.

    - 'rank' (default): weight falls linearly with the likelihood rank (best M, worst 1).
      A flow's log-likelihoods spread over tens of nats, so their softmax puts nearly all
      the weight on one sample and throws the distribution away; ranks keep every sample
      and only use the ordering, which is what the likelihoods are trusted for.
    - 'softmax': softmax of log-likelihood / ``temperature``.
    - 'uniform': all equal.

    Non-finite log-likelihoods rank last (softmax: weight 0); if none is finite (an
    estimate made without likelihoods), the weights are uniform.
    """
    ll = np.asarray(log_likelihoods, dtype=float)
    num = len(ll)
    if num == 0:
        return np.zeros(0)
    finite = np.isfinite(ll)
    if scheme == "uniform" or not finite.any():
        return np.full(num, 1.0 / num)
    if scheme == "softmax":
        z = np.where(finite, ll / temperature, -np.inf)
        w = np.exp(z - z[finite].max())
        return w / w.sum()
    if scheme != "rank":
        raise ValueError(f"unknown weight scheme {scheme!r}")
    z = np.where(finite, ll, -np.inf)
    order = np.argsort(-z, kind="stable")
    ranks = np.empty(num)
    ranks[order] = np.arange(num)
    # Tied log-likelihoods share the mean of their ranks, so equal samples weigh the same.
    for value in np.unique(z):
        tied = z == value
        ranks[tied] = ranks[tied].mean()
    w = num - ranks
    return w / w.sum()


@dataclass(frozen=True)
class GraspCandidates:
    """C world grasp candidates of one object with their scores (world frame, metres)."""

    T_world_grasp: np.ndarray
    """(C, 4, 4) grasp poses of ``panda_grasptarget``."""
    template_index: np.ndarray
    """(C,) index of the template each candidate came from."""
    source_index: np.ndarray
    """(C,) index of the generating pose (into the poses the candidates were mapped through)."""
    width: np.ndarray
    """(C,) expected object span between the fingers."""
    opening: np.ndarray
    """(C,) finger opening before closing."""
    robustness: np.ndarray
    """(C,) weighted fraction of pose samples under which the grasp closes as expected."""
    collisions: np.ndarray
    """(C,) observed scene points inside the hand's swept volume (pre-grasp to grasp)."""
    name: tuple[str, ...]
    """(C,) template kind."""

    def __len__(self) -> int:
        return len(self.template_index)

    def select(self, index: np.ndarray) -> GraspCandidates:
        """The candidates at ``index`` (an integer or boolean array)."""
        index = np.arange(len(self))[index]
        return GraspCandidates(
            T_world_grasp=self.T_world_grasp[index],
            template_index=self.template_index[index],
            source_index=self.source_index[index],
            width=self.width[index],
            opening=self.opening[index],
            robustness=self.robustness[index],
            collisions=self.collisions[index],
            name=tuple(self.name[i] for i in index),
        )


def map_templates(
    templates: GraspTemplates, T_world_obj: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every template through every generating pose, near-duplicates merged.

    Args:
        templates: G templates.
        T_world_obj: (K, 4, 4) generating poses.
    Returns:
        T_world_grasp (C, 4, 4), template_index (C,), source_index (C,). Candidates that
        agree within 5 mm and ~0.1 in every axis direction are one (the first kept): for a
        symmetric object most samples only re-deal the same ring of grasps.
    """
    T_all = T_world_obj[:, None] @ templates.T_obj_grasp[None]
    num_templates = T_all.shape[1]
    T_all = T_all.reshape(-1, 4, 4)
    keys = np.concatenate(
        [np.round(T_all[:, :3, 3] / 0.005), np.round(T_all[:, :3, 1:3].reshape(-1, 6) / 0.1)],
        axis=1,
    ).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    first = np.sort(first)
    return T_all[first], first % num_templates, first // num_templates


def robustness(
    *,
    templates: GraspTemplates,
    T_world_grasp: np.ndarray,
    template_index: np.ndarray,
    samples_T_world_obj: np.ndarray,
    weights: np.ndarray,
    shape: ShapePrior,
    contact_tolerance: float = 0.015,
) -> np.ndarray:
    """(C,) weighted fraction of the M pose samples under which each candidate closes on
    the object with both contacts within ``contact_tolerance`` (metres) of the template's.

    Args:
        templates: the G templates the candidates came from.
        T_world_grasp: (C, 4, 4) candidates; template_index: (C,).
        samples_T_world_obj: (M, 4, 4) pose samples; weights: (M,) summing to 1.
        shape: the object's shape prior at the estimated size.
    """
    T_objs_world = invert(samples_T_world_obj)
    scores = np.zeros(len(T_world_grasp))
    # Chunks of candidates keep the (C, M, probes, 3) probe array to a few million points.
    chunk = max(1, 20000 // max(len(weights), 1))
    for start in range(0, len(T_world_grasp), chunk):
        sl = slice(start, start + chunk)
        idx = template_index[sl]
        T_obj_grasp = T_objs_world[None] @ T_world_grasp[sl, None]
        closure = check_closure(
            T_obj_grasp=T_obj_grasp, opening=templates.opening[idx][:, None], shape=shape
        )
        lo_ok = np.abs(closure.contact_lo - templates.contact_lo[idx][:, None]) <= contact_tolerance
        hi_ok = np.abs(closure.contact_hi - templates.contact_hi[idx][:, None]) <= contact_tolerance
        held = closure.closes & lo_ok & hi_ok
        scores[sl] = held.astype(float) @ weights
    return scores


def swept_collisions(
    *,
    T_world_grasp: np.ndarray,
    opening: np.ndarray,
    points_world: np.ndarray,
    approach_distance: float,
    margin: float = 0.005,
) -> np.ndarray:
    """(C,) number of scene points inside the hand's swept volume of each candidate.

    The volume is the hand body and the two open fingers moved from the pre-grasp
    (``approach_distance`` back along the approach) to the grasp, inflated by ``margin``.

    Args:
        T_world_grasp: (C, 4, 4); opening: (C,) metres.
        points_world: (N, 3) observed points of everything but the target object.
    """
    num = len(T_world_grasp)
    if len(points_world) == 0 or num == 0:
        return np.zeros(num, dtype=int)
    boxes = torch.as_tensor(swept_boxes(opening, approach_distance, margin), dtype=torch.float32)
    # Points farther from every grasp than the volume reaches cannot be inside it; the
    # candidates of one object lie close together, so one ball around them all will do.
    corner = swept_boxes(np.array([opening.max()]), approach_distance, margin)
    reach = float(np.linalg.norm(np.abs(corner).max(axis=(0, 1, 2))))
    origins = T_world_grasp[:, :3, 3]
    centre = origins.mean(axis=0)
    radius = reach + float(np.linalg.norm(origins - centre, axis=1).max())
    near = np.linalg.norm(points_world - centre, axis=1) <= radius
    points = torch.as_tensor(points_world[near].T, dtype=torch.float32)
    counts = np.zeros(num, dtype=int)
    if points.shape[1] == 0:
        return counts
    R = torch.as_tensor(T_world_grasp[:, :3, :3], dtype=torch.float32)
    t = torch.as_tensor(T_world_grasp[:, :3, 3], dtype=torch.float32)
    chunk = max(1, 4_000_000 // points.shape[1])
    for start in range(0, num, chunk):
        sl = slice(start, start + chunk)
        # p_grasp = R^T (p - t) = R^T p - R^T t: one matrix product for all grasps.
        Rt = R[sl].transpose(1, 2)
        p = (Rt.reshape(-1, 3) @ points).reshape(-1, 3, points.shape[1])
        p = p - (Rt @ t[sl, :, None])
        inside = torch.zeros(p.shape[0], p.shape[2], dtype=torch.bool)
        for box in range(boxes.shape[1]):
            lo, hi = boxes[sl, box, 0, :, None], boxes[sl, box, 1, :, None]
            inside |= ((p >= lo) & (p <= hi)).all(dim=1)
        counts[sl] = inside.sum(dim=1).numpy()
    return counts


def score_candidates(
    *,
    templates: GraspTemplates,
    shape: ShapePrior,
    generators_T_world_obj: np.ndarray,
    samples_T_world_obj: np.ndarray,
    weights: np.ndarray,
    scene_points_world: np.ndarray,
    approach_distance: float,
    contact_tolerance: float = 0.015,
    max_upward: float = 0.35,
    table_plane_world: Plane | None = None,
    timing: dict[str, float] | None = None,
) -> GraspCandidates:
    """Candidates from every template through every generating pose, scored.

    Args:
        templates: G templates at the estimated size.
        shape: shape prior at the same size.
        generators_T_world_obj: (K, 4, 4) poses the templates are mapped through.
        samples_T_world_obj: (M, 4, 4) pose samples the robustness is taken over, with
            ``weights`` (M,) summing to 1.
        scene_points_world: (N, 3) observed points of everything except the target.
        approach_distance: pre-grasp distance back along the approach, metres.
        contact_tolerance: see ``robustness``.
        max_upward: candidates whose approach points up by more than this (world z of the
            unit approach vector) come from under the object and are dropped unscored.
        table_plane_world: the support plane; candidates whose hand reaches below it
            (``meets_plane``) are dropped unscored. None: only the points count.
        timing: where given, filled with the milliseconds of 'robustness' (the templates
            through every sample) and 'sweep' (the hand's path against the points).
    """
    T_world_grasp, t_idx, s_idx = map_templates(templates, generators_T_world_obj)
    keep = T_world_grasp[:, 2, 2] <= max_upward
    if table_plane_world is not None:
        keep &= ~meets_plane(
            T_world_grasp=T_world_grasp,
            opening=templates.opening[t_idx],
            approach_distance=approach_distance,
            plane_world=table_plane_world,
        )
    T_world_grasp, t_idx, s_idx = T_world_grasp[keep], t_idx[keep], s_idx[keep]
    tick = time.perf_counter()
    robust = robustness(
        templates=templates,
        T_world_grasp=T_world_grasp,
        template_index=t_idx,
        samples_T_world_obj=samples_T_world_obj,
        weights=weights,
        shape=shape,
        contact_tolerance=contact_tolerance,
    )
    robust_done = time.perf_counter()
    collisions = swept_collisions(
        T_world_grasp=T_world_grasp,
        opening=templates.opening[t_idx],
        points_world=np.asarray(scene_points_world, dtype=float).reshape(-1, 3),
        approach_distance=approach_distance,
    )
    if timing is not None:
        timing["robustness"] = 1e3 * (robust_done - tick)
        timing["sweep"] = 1e3 * (time.perf_counter() - robust_done)
    return GraspCandidates(
        T_world_grasp=T_world_grasp,
        template_index=t_idx,
        source_index=s_idx,
        width=templates.width[t_idx],
        opening=templates.opening[t_idx],
        robustness=robust,
        collisions=collisions,
        name=tuple(templates.name[i] for i in t_idx),
    )
