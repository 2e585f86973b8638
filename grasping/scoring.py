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

import heapq
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch

from geometry.rigid import invert
from grasping.contact import check_closure
from grasping.gripper import swept_boxes
from grasping.shapes import ShapePrior
from grasping.support import Plane, TableExtent, meets_plane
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
    """(C,) index of the template each candidate came from (the model-free planner: of its
    kind, ``grasping.antipodal.KINDS``)."""
    source_index: np.ndarray
    """(C,) index of the generating pose (into the poses the candidates were mapped through;
    the model-free planner: of the seed point)."""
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
    table_extent: TableExtent | None = None,
    timing: dict[str, float] | None = None,
    sweep: bool = True,
    score: bool = True,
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
        table_extent: where that plane holds (None: everywhere).
        timing: where given, filled with the milliseconds of 'robustness' (the templates
            through every sample) and 'sweep' (the hand's path against the points).
        sweep: False leaves every candidate's ``collisions`` at -1 (not checked), for a
            planner that sweeps only the candidates it gets to (``LazySweep``).
        score: False leaves every ``robustness`` NaN (not scored), for a planner that
            scores only the candidates its ranking reaches (``LazyRanking``).
    """
    T_world_grasp, t_idx, s_idx = map_templates(templates, generators_T_world_obj)
    keep = T_world_grasp[:, 2, 2] <= max_upward
    if table_plane_world is not None:
        keep &= ~meets_plane(
            T_world_grasp=T_world_grasp,
            opening=templates.opening[t_idx],
            approach_distance=approach_distance,
            plane_world=table_plane_world,
            extent=table_extent,
        )
    T_world_grasp, t_idx, s_idx = T_world_grasp[keep], t_idx[keep], s_idx[keep]
    tick = time.perf_counter()
    if score:
        robust = robustness(
            templates=templates,
            T_world_grasp=T_world_grasp,
            template_index=t_idx,
            samples_T_world_obj=samples_T_world_obj,
            weights=weights,
            shape=shape,
            contact_tolerance=contact_tolerance,
        )
    else:
        robust = np.full(len(T_world_grasp), np.nan)
    robust_done = time.perf_counter()
    if sweep:
        collisions = swept_collisions(
            T_world_grasp=T_world_grasp,
            opening=templates.opening[t_idx],
            points_world=np.asarray(scene_points_world, dtype=float).reshape(-1, 3),
            approach_distance=approach_distance,
        )
    else:
        collisions = np.full(len(T_world_grasp), -1, dtype=int)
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


class LazySweep:
    """The swept-volume check of ``swept_collisions``, run only on the candidates a planner
    gets to, in its order: asked about a candidate not yet checked, it checks the next
    ``chunk`` unchecked candidates of ``order`` from there in one batch and writes their
    counts into ``candidates.collisions`` (-1 stays for the ones never reached). A planner
    that walks its ranking best first and stops at the first reachable grasp picks exactly
    what it would pick with every candidate checked up front, at a fraction of the cost.
    """

    def __init__(
        self,
        candidates: GraspCandidates,
        *,
        order: np.ndarray | LazyRanking,
        points_world: np.ndarray,
        approach_distance: float,
        max_collisions: int,
        chunk: int = 32,
        margin: float = 0.005,
    ) -> None:
        self.candidates = candidates
        self.order = order if isinstance(order, LazyRanking) else _ArrayOrder(order)
        self.points = np.asarray(points_world, dtype=float).reshape(-1, 3)
        self.approach_distance = approach_distance
        self.max_collisions = max_collisions
        self.chunk = chunk
        self.margin = margin
        self.elapsed_ms = 0.0

    def clear(self, index: int) -> bool:
        """Whether candidate ``index`` (one of ``order``) has at most ``max_collisions``
        observed points in its swept volume."""
        counts = self.candidates.collisions
        if counts[index] < 0:
            ahead = np.asarray(self.order.ahead(int(index), 2 * self.chunk), dtype=int)
            batch = ahead[counts[ahead] < 0][: self.chunk]
            tick = time.perf_counter()  # (scoring the ranking ahead is the ranking's time)
            counts[batch] = swept_collisions(
                T_world_grasp=self.candidates.T_world_grasp[batch],
                opening=self.candidates.opening[batch],
                points_world=self.points,
                approach_distance=self.approach_distance,
                margin=self.margin,
            )
            self.elapsed_ms += 1e3 * (time.perf_counter() - tick)
        return bool(counts[index] <= self.max_collisions)


class LazyRanking:
    """Candidates best first by value = robustness x prior + bonus, scoring robustness only
    as far down the ranking as a walk goes.

    Robustness is at most 1, so ``bound`` = prior + bonus bounds each value from above; a
    heap holds every candidate under its bound until it is scored (``score(indices)`` ->
    their robustness, a batch of ``chunk`` of the highest bounds at a time) and under its
    value after. A scored candidate is yielded once no other's key beats it, so iterating
    gives exactly ``np.argsort(-value, kind="stable")`` over the candidates at or above
    ``min_robustness``, as scoring every candidate first would, but a walk that stops at
    its first reachable grasp scores only the top of the ranking. Iterating again replays
    what was yielded and goes on from there.
    """

    def __init__(
        self,
        *,
        bound: np.ndarray,
        weight: np.ndarray,
        offset: np.ndarray,
        robustness: np.ndarray,
        value: np.ndarray,
        score: Callable[[np.ndarray], np.ndarray],
        min_robustness: float,
        chunk: int = 32,
    ) -> None:
        """
        Args:
            bound: (C,) upper bounds of the values (weight + offset).
            weight, offset: (C,) value = robustness x weight + offset.
            robustness: (C,) array filled in place as candidates are scored (NaN before).
            value: (C,) array filled in place alike (-inf below ``min_robustness``).
            score: robustness of the candidates at the given indices.
            min_robustness: candidates below it are never yielded.
            chunk: candidates scored per batch.
        """
        self.weight, self.offset = weight, offset
        self.robustness = robustness
        self.value = value
        self.score = score
        self.min_robustness = min_robustness
        self.chunk = chunk
        self.elapsed_ms = 0.0
        self._heap = [(-float(b), i, False) for i, b in enumerate(bound)]
        heapq.heapify(self._heap)
        self._yielded: list[int] = []
        self._position: dict[int, int] = {}

    def ahead(self, index: int, count: int) -> list[int]:
        """Up to ``count`` candidates of the ranking from ``index`` (one already yielded)
        on, extending the ranking as far as needed."""
        start = self._position[index]
        while len(self._yielded) < start + count:
            if self._extend() is None:
                break
        return self._yielded[start : start + count]

    def _extend(self) -> int | None:
        nxt = self._next()
        if nxt is not None:
            self._position[nxt] = len(self._yielded)
            self._yielded.append(nxt)
        return nxt

    def __iter__(self) -> Iterator[int]:
        k = 0
        while True:
            while k < len(self._yielded):  # what is known, some of it found by others
                yield self._yielded[k]
                k += 1
            if self._extend() is None:
                return

    def _next(self) -> int | None:
        heap = self._heap
        while heap:
            key, i, scored = heap[0]
            if scored:
                heapq.heappop(heap)
                return i
            batch = [heapq.heappop(heap)[1]]
            while heap and len(batch) < self.chunk and not heap[0][2]:
                batch.append(heapq.heappop(heap)[1])
            tick = time.perf_counter()
            index = np.asarray(batch, dtype=int)
            self.robustness[index] = self.score(index)
            self.elapsed_ms += 1e3 * (time.perf_counter() - tick)
            for j in batch:
                if self.robustness[j] >= self.min_robustness:
                    self.value[j] = self.robustness[j] * self.weight[j] + self.offset[j]
                    heapq.heappush(heap, (-float(self.value[j]), j, True))
                else:
                    self.value[j] = -np.inf
        return None


class _ArrayOrder:
    """A fixed ranking (an index array) with ``LazyRanking.ahead``."""

    def __init__(self, order: np.ndarray) -> None:
        self.order = np.asarray(order, dtype=int)
        self.position = {int(i): k for k, i in enumerate(self.order)}

    def __iter__(self) -> Iterator[int]:
        return iter(self.order.tolist())

    def ahead(self, index: int, count: int) -> np.ndarray:
        start = self.position[index]
        return self.order[start : start + count]
