"""Tracking every object of a frame sequence: instances associated with tracks, each track
carried by a single-object tracker.

``MultiTracker.step(instances, T_world_cam)`` takes one frame's instances (their points and
categories, from any segmentation) and the camera's pose, and returns one
:class:`TrackedObject` per instance: an instance continues the track of its category whose
last centre (in the world frame, so a moving camera is no motion of the objects) is
nearest its points' centroid within ``gate``, each track taking at most one instance and
the nearest pairs first; any other instance starts a track. A track no instance continues
waits ``max_missed`` frames (an occluded or out-of-view object) and is then dropped.

The single-object tracker is a pair of functions, so that the learned tracker
(:meth:`MultiTracker.learned`: ``PoseEstimator.track_batch``, tracks started from noise)
and the classical one (:meth:`MultiTracker.icp`: ICP from the previous pose) are
associated, aged and counted the same way.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from perception.estimator import PoseEstimate, Track
from perception.tracking import DEFAULT_TRACK, TrackConfig, inlier_share

__all__ = ["MultiTracker", "TrackedObject"]

Instance = tuple[np.ndarray, str]
"""(points_cam (N, 3) metres, category)."""


@dataclass(frozen=True)
class TrackedObject:
    """One instance of a frame with its track."""

    track_id: int
    """The track's number, from 0 in the order tracks began."""
    estimate: PoseEstimate
    """This frame's estimate, camera frame."""
    started: bool
    """Whether the track began at this frame (no earlier track took the instance)."""
    restarted: bool
    """Whether the track was lost at this frame and estimated again from scratch."""


@dataclass
class _Item:
    track_id: int
    category: str
    track: Track
    T_world_cam: np.ndarray
    missed: int = 0


class MultiTracker:
    """Tracks of one sequence. ``continue_(instances, previous, generator)`` carries the
    previous ``Track`` of each instance (in this frame's camera frame) into this frame;
    ``start(instances, generator)`` begins a track for each."""

    def __init__(
        self,
        continue_: Callable[[Sequence[Instance], list[Track], torch.Generator | None], list[Track]],
        start: Callable[[Sequence[Instance], torch.Generator | None], list[Track]],
        *,
        gate: float = 0.08,
        max_missed: int = 5,
    ) -> None:
        if not gate > 0:
            raise ValueError(f"gate must be > 0 m, got {gate}")
        if isinstance(max_missed, bool) or not isinstance(max_missed, int) or max_missed < 0:
            raise ValueError(f"max_missed must be an integer >= 0, got {max_missed!r}")
        self.continue_, self.start = continue_, start
        self.gate, self.max_missed = float(gate), max_missed
        self.items: list[_Item] = []
        self.started = 0
        """Tracks begun so far."""
        self.restarts = 0
        """Tracks lost and estimated again from scratch so far."""

    @classmethod
    def learned(
        cls,
        estimator,
        config: TrackConfig = DEFAULT_TRACK,
        *,
        gate: float = 0.08,
        max_missed: int = 5,
    ) -> MultiTracker:
        """The learned tracker (``PoseEstimator.track_batch``); a track begins from noise
        at the re-initialisation budget (``config.reinit_candidates``, ``reinit_steps``)."""

        def continue_(instances, previous, generator):
            return estimator.track_batch(
                [x[0] for x in instances],
                [x[1] for x in instances],
                previous,
                config=config,
                generator=generator,
            )

        def start(instances, generator):
            fresh = estimator.estimate_batch(
                [x[0] for x in instances],
                [x[1] for x in instances],
                num_candidates=config.reinit_candidates,
                steps=config.reinit_steps,
                generator=generator,
            )
            return [_fresh(e) for e in fresh]

        return cls(continue_, start, gate=gate, max_missed=max_missed)

    @classmethod
    def icp(
        cls,
        icp,
        config: TrackConfig = DEFAULT_TRACK,
        *,
        gate: float = 0.08,
        max_missed: int = 5,
    ) -> MultiTracker:
        """The classical tracker: ICP from the previous pose (``IcpEstimator.track``), lost
        by the learned tracker's points test (``config.min_inlier_share``) and then, as a
        track begins, estimated by ICP from scratch."""

        def start(instances, generator=None):
            return [_fresh(icp.estimate(p, c)) for p, c in instances]

        def continue_(instances, previous, generator):
            out = []
            for (points, category), prev in zip(instances, previous, strict=True):
                estimate = icp.track(points, category, prev.estimate)
                share = inlier_share(
                    points, estimate.T_cam_obj, estimate.size, margin=config.box_margin_m
                )
                if share < config.min_inlier_share:
                    (again,) = start([(points, category)])
                    out.append(
                        dataclasses.replace(again, reinitialised=True, lost_reason="points_outside")
                    )
                else:
                    out.append(Track(estimate, inlier_share=share, reference_log_likelihood=np.nan))
            return out

        return cls(continue_, start, gate=gate, max_missed=max_missed)

    def step(
        self,
        instances: Sequence[Instance],
        T_world_cam: np.ndarray | None = None,
        *,
        generator: torch.Generator | None = None,
    ) -> list[TrackedObject]:
        """One frame: a :class:`TrackedObject` per instance, in order. ``T_world_cam`` (4, 4)
        the camera's pose (None: a camera that does not move)."""
        T_world_cam = np.eye(4) if T_world_cam is None else np.asarray(T_world_cam, float)
        if T_world_cam.shape != (4, 4):
            raise ValueError(f"T_world_cam must be (4, 4), got {T_world_cam.shape}")
        centres = [
            T_world_cam[:3, :3] @ np.asarray(p, float).mean(0) + T_world_cam[:3, 3]
            for p, _ in instances
        ]
        pairs = []
        for i, ((_, category), centre) in enumerate(zip(instances, centres, strict=True)):
            for k, item in enumerate(self.items):
                if item.category != category:
                    continue
                T_world_obj = item.T_world_cam @ item.track.estimate.T_cam_obj
                distance = float(np.linalg.norm(T_world_obj[:3, 3] - centre))
                if distance <= self.gate:
                    pairs.append((distance, i, k))
        taken: dict[int, int] = {}  # instance -> track index
        used: set[int] = set()
        for _, i, k in sorted(pairs):
            if i not in taken and k not in used:
                taken[i] = k
                used.add(k)
        out: list[TrackedObject | None] = [None] * len(instances)
        cont = sorted(taken)
        if cont:
            previous = []
            for i in cont:
                item = self.items[taken[i]]
                moved = item.track.estimate.transformed(item.T_world_cam).in_camera(T_world_cam)
                previous.append(dataclasses.replace(item.track, estimate=moved))
            tracks = self.continue_([instances[i] for i in cont], previous, generator)
            for i, track in zip(cont, tracks, strict=True):
                item = self.items[taken[i]]
                item.track, item.T_world_cam, item.missed = track, T_world_cam, 0
                self.restarts += int(track.reinitialised)
                out[i] = TrackedObject(item.track_id, track.estimate, False, track.reinitialised)
        # Tracks no instance continued wait (occluded, out of view), a while.
        for k, item in enumerate(self.items):
            if k not in used:
                item.missed += 1
        self.items = [item for item in self.items if item.missed <= self.max_missed]
        new = [i for i in range(len(instances)) if i not in taken]
        if new:
            fresh = self.start([instances[i] for i in new], generator)
            for i, track in zip(new, fresh, strict=True):
                item = _Item(self.started, instances[i][1], track, T_world_cam)
                self.items.append(item)
                self.started += 1
                out[i] = TrackedObject(item.track_id, track.estimate, True, False)
        return out  # type: ignore[return-value]


def _fresh(estimate: PoseEstimate) -> Track:
    return Track(estimate, inlier_share=np.nan, reference_log_likelihood=np.nan)
