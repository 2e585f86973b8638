"""From one RGB-D frame to the objects in it: instances, categories, pose distributions.

The composition that `flowgrasp estimate`, the pick pipeline's predicted perception and the
README's Python quick start share::

    from perception.frames.capture import Capture, Intrinsics
    from perception.estimator import PoseEstimator
    from perception.frame import estimate_frame
    estimator = PoseEstimator.from_checkpoint("perception/assets/default.safetensors")
    frame = Capture(color=rgb, depth=depth_m, intrinsics=Intrinsics(fx, fy, cx, cy, width, height))
    result = estimate_frame(estimator, frame)  # a frame's mask / categories are used if given
    for obj in result.objects:
        print(obj.category, obj.category_confidence, obj.T_cam_obj, obj.size)

The frame is a ``perception.frames.capture.Capture`` (colour, depth, intrinsics, optionally its
pose, an instance mask and categories). Instances come from the frame's instance mask when
it has one, else from ``perception.frames.segmentation``; categories from its mapping, else from
the estimator's category head (an instance it does not recognise is ``unknown`` and gets no
pose). All known objects are estimated in one batched solve.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from perception.category.head import UNKNOWN
from perception.estimator import PoseEstimate, PoseEstimator
from perception.frames.capture import Capture, deproject
from perception.frames.segmentation import Segmentation, SegmentationConfig, segment

MIN_POINTS = 32
"""An instance with fewer valid depth points gets no pose estimate."""


@dataclass
class FrameObject:
    """One object of a frame. Poses are camera-frame (OpenCV), metres."""

    id: int
    """Instance id (its label in ``FrameResult.labels``)."""
    category: str
    """Predicted (or given) category; ``unknown`` when none is recognised."""
    category_confidence: float
    """Calibrated probability of ``category`` (1.0 when the category was given)."""
    num_points: int
    """Valid depth points of the instance."""
    estimate: PoseEstimate | None
    """Pose distribution, fused pose and size; None for unknown or too few points."""
    category_source: str = "predicted"
    """'given' (the caller's or the capture's categories) or 'predicted' (the head)."""
    centroid_cam: np.ndarray | None = None
    """(3,) mean of the instance's points, metres, camera frame; None without points. Every
    instance has it, whatever its category, so that even an unknown one can be avoided."""
    extent_cam: np.ndarray | None = None
    """(3,) axis-aligned extent (max - min) of its points, metres, camera frame."""
    reason: str = ""
    """Why it has no pose estimate ('' when it has one)."""

    @property
    def T_cam_obj(self) -> np.ndarray | None:
        return None if self.estimate is None else self.estimate.T_cam_obj

    @property
    def size(self) -> np.ndarray | None:
        return None if self.estimate is None else self.estimate.size

    def to_dict(self, *, samples: bool = False, T_world_cam: np.ndarray | None = None) -> dict:
        """JSON-ready: id (the mask id), category, category_confidence, category_source,
        T_cam_obj (4x4), size (3, m), num_points, centroid_cam and extent_cam (and, with
        ``T_world_cam``, the points' centroid_world and axis-aligned extent_world), the
        reason when there is no pose, and with ``samples`` the pose samples and their
        log-likelihoods."""
        out = {
            "id": self.id,
            "category": self.category,
            "category_confidence": round(float(self.category_confidence), 4),
            "category_source": self.category_source,
            "T_cam_obj": None if self.estimate is None else self.T_cam_obj.tolist(),
            "size": None if self.estimate is None else self.size.tolist(),
            "num_points": self.num_points,
            "centroid_cam": _listed(self.centroid_cam),
            "extent_cam": _listed(self.extent_cam),
        }
        if T_world_cam is not None and self.points_cam is not None:
            world = self.points_cam @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]
            out["centroid_world"] = _listed(world.mean(0))
            out["extent_world"] = _listed(world.max(0) - world.min(0))
        if self.estimate is None:
            out["reason"] = self.reason
        if samples and self.estimate is not None:
            out["samples_T_cam_obj"] = self.estimate.samples_T_cam_obj.tolist()
            out["log_likelihoods"] = [
                None if not np.isfinite(v) else float(v) for v in self.estimate.log_likelihoods
            ]
        return out

    points_cam: np.ndarray | None = field(default=None, repr=False)
    """(N, 3) the instance's points, camera frame (None without points)."""


def _listed(v: np.ndarray | None) -> list[float] | None:
    return None if v is None else [round(float(x), 5) for x in v]


@dataclass
class FrameResult:
    """What ``estimate_frame`` found."""

    objects: list[FrameObject]
    labels: np.ndarray
    """(H, W) int32 instance id per pixel, 0 = background."""
    plane_cam: np.ndarray | None
    """(4,) table plane (n, d) in the camera frame, None if none was fitted."""
    reason: str
    """'' when objects were found, else why none was."""
    timing_ms: dict[str, float] = field(default_factory=dict)


def instance_points(
    frame: Capture,
    *,
    ignore: np.ndarray | None = None,
    config: SegmentationConfig | None = None,
) -> tuple[Segmentation | None, list[tuple[int, np.ndarray, np.ndarray]]]:
    """The instances of a frame and their points, as the category head and the estimator
    are given them.

    Returns (the segmentation, or None when the frame's own mask gave the instances, [(id,
    (H, W) bool mask of its pixels with valid depth, (N, 3) float64 camera-frame points in
    metres, row-major pixel order)]). ``ignore`` ((H, W) bool): pixels no object is found
    in (the robot's own); ``config``: how the frame is segmented when it has no mask.
    """
    depth, K, mask = frame.depth, frame.intrinsics.K, frame.mask
    if mask is None:
        seg = segment(
            frame.color, depth, K, T_world_cam=frame.T_world_cam, ignore=ignore, config=config
        )
        # float64 from the depth (the segmentation's own points are float32 rays)
        return seg, [(i.id, i.mask, deproject(depth, K, i.mask)) for i in seg.instances]
    valid = depth > 0
    masks = []
    for i in np.unique(mask):
        if i > 0:
            m = (mask == i) & valid
            masks.append((int(i), m, deproject(depth, K, m)))
    return None, masks


def find_instances(
    estimator: PoseEstimator | None,
    frame: Capture,
    *,
    ignore: np.ndarray | None = None,
    config: SegmentationConfig | None = None,
    generator: torch.Generator | None = None,
) -> tuple[Segmentation | None, list[tuple[int, np.ndarray, np.ndarray, str, float]], dict]:
    """Instances and their categories, before any pose.

    Returns (the segmentation or None when the frame's mask gave the instances, [(id,
    (H, W) bool mask, (N, 3) camera-frame points, category, confidence)], timing in ms).
    The frame's ``categories`` (id -> name) skip the category head for the ids they name;
    ``ignore`` ((H, W) bool) are pixels no object is found in (the robot's own).
    """
    categories = frame.categories
    timing: dict[str, float] = {}
    tick = time.perf_counter()
    seg, masks = instance_points(frame, ignore=ignore, config=config)
    timing["segment"] = 1e3 * (time.perf_counter() - tick)
    tick = time.perf_counter()
    given = categories or {}
    ask = [(i, p) for i, _, p in masks if i not in given and len(p) >= MIN_POINTS]
    predicted: dict[int, tuple[str, float]] = {}
    if ask:
        if estimator is None:
            raise ValueError("categories are missing for some instances and no estimator was given")
        points = [p for _, p in ask]
        for (i, _), p in zip(ask, estimator.classify_batch(points, generator=generator)):
            predicted[i] = (p.category if p.known else UNKNOWN, float(p.confidence))
    timing["classify"] = 1e3 * (time.perf_counter() - tick)
    if estimator is not None:
        known = (*estimator.categories, UNKNOWN)
        for i, name in given.items():
            if name not in known:
                raise ValueError(
                    f"instance {i} is given category {name!r}, which this model does not know "
                    f"(it knows {', '.join(estimator.categories)}); leave the instance out of "
                    "the categories to have the category head classify it"
                )
    out = []
    for i, m, p in masks:
        if i in given:
            out.append((i, m, p, given[i], 1.0))
        elif i in predicted:
            out.append((i, m, p, *predicted[i]))
        else:
            out.append((i, m, p, UNKNOWN, 0.0))
    return seg, out, timing


def estimate_frame(
    estimator: PoseEstimator,
    frame: Capture,
    *,
    num_candidates: int = 50,
    generator: torch.Generator | None = None,
    config: SegmentationConfig | None = None,
) -> FrameResult:
    """Every object of a frame with its category and pose distribution.

    Args:
        estimator: a loaded ``PoseEstimator`` (its category head is needed unless the
            frame's ``categories`` name every instance).
        frame: the RGB-D frame: colour (helps split touching objects), depth (metres, 0 =
            no reading), intrinsics; its ``T_world_cam`` (world z up) if known, else the
            table gives up; its ``mask`` (instance ids) if the instances are given, else
            they are segmented; its ``categories`` (instance id -> category) if given,
            else predicted.
        num_candidates: pose samples per object.
        generator: seeds subsampling and sampling (default: seed 0, so the same frame gets
            the same answer on every call).
        config: the segmentation's settings (without a mask); ``SegmentationConfig()`` if
            None.
    """
    if generator is None:
        generator = torch.Generator().manual_seed(0)
    depth = frame.depth
    start = time.perf_counter()
    seg, found, timing = find_instances(estimator, frame, config=config, generator=generator)
    labels = np.zeros(depth.shape, dtype=np.int32)
    objects = []
    given = frame.categories or {}
    for i, m, points, category, confidence in found:
        labels[m] = i
        has = len(points) > 0
        objects.append(
            FrameObject(
                i,
                category,
                confidence,
                len(points),
                None,
                category_source="given" if i in given else "predicted",
                centroid_cam=points.mean(0) if has else None,
                extent_cam=points.max(0) - points.min(0) if has else None,
                points_cam=points if has else None,
            )
        )
    tick = time.perf_counter()
    known = [(o, p) for o, (_, _, p, _, _) in zip(objects, found) if estimable(o, estimator)]
    if known:
        estimates = estimator.estimate_batch(
            [p for _, p in known],
            [o.category for o, _ in known],
            num_candidates=num_candidates,
            generator=generator,
        )
        for (o, _), e in zip(known, estimates):
            o.estimate = e
    for o in objects:
        if o.estimate is None:
            o.reason = no_pose_reason(o)
    timing["estimate"] = 1e3 * (time.perf_counter() - tick)
    timing["total"] = 1e3 * (time.perf_counter() - start)
    reason = "" if objects else (seg.reason if seg is not None else "the mask holds no instance")
    return FrameResult(
        objects=objects,
        labels=labels,
        plane_cam=None if seg is None else seg.plane_cam,
        reason=reason,
        timing_ms=timing,
    )


def no_pose_reason(obj: FrameObject) -> str:
    """Why ``obj`` (one ``estimable`` refuses) gets no pose, in words."""
    if obj.num_points < MIN_POINTS:
        return (
            f"only {obj.num_points} valid depth point(s); a pose needs {MIN_POINTS} (too small, "
            "too far, or its depth missing)"
        )
    if obj.category == UNKNOWN:
        if obj.category_source == "given":
            return "its category was given as unknown"
        return "the category head recognised no known category in it"
    return f"this model has no pose for category {obj.category!r}"


def estimable(obj: FrameObject, estimator: PoseEstimator) -> bool:
    """Whether ``obj`` gets a pose: a category ``estimator`` knows, enough points."""
    return (
        obj.category != UNKNOWN
        and obj.category in estimator.categories
        and obj.num_points >= MIN_POINTS
    )
