"""What a camera frame becomes before any pose is estimated: instances and their categories.

Two perceptions with one interface, chosen in one place (``make_perception``), so the
pipeline has no oracle branches:

- ``PredictedPerception`` (the default): the table plane and the objects above it from the
  depth and colour alone (``perception.frames.segmentation``), then each instance's category from
  the estimator's category head (``PoseEstimator.classify_batch``); an instance below the
  head's confidence or beyond its out-of-distribution threshold is ``unknown``.
- ``OraclePerception`` (``--perception oracle``): the simulator's instance masks and true
  categories; reported as its own column, never the default. It reads the simulator's
  truth on purpose, behind its flag, so it lives here beside the perception it stands in
  for; the truth the evaluations score against (which body an instance is, its true pose)
  is ``flowgrasp.eval.truth``'s.

Both fit the table plane from the depth (planning needs it in either case), and both ignore
the robot's own pixels: the robot knows its body, and its pixels are those whose depth
points lie on its model at the joint angles it reports (``envs.arm_pixels``).
``PredictedPerception`` sees the frame as a camera gives it (``camera_frame``: a
``perception.frames.capture.Capture`` of colour, depth, intrinsics and pose, no segmentation
buffer); nothing of the simulator's truth is read at run time.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from flowgrasp.options import PerceptionName
from perception.category.head import UNKNOWN
from perception.frames.segmentation import Grouping, SegmentationConfig

if TYPE_CHECKING:
    from envs.camera import RGBD
    from envs.scene import TabletopScene
    from perception.estimator import PoseEstimator
    from perception.frames.capture import Capture


@dataclass
class FoundInstance:
    """One object instance in a frame, before its pose is estimated."""

    id: int
    """Its label in ``Found.labels`` (1..K)."""
    mask: np.ndarray
    """(H, W) bool, its pixels with valid depth."""
    points_cam: np.ndarray
    """(N, 3) those pixels' points, camera frame, metres (row-major pixel order)."""
    category: str
    """Predicted (or, for the oracle, true) category; ``UNKNOWN`` if none is recognised."""
    confidence: float
    """Calibrated probability of ``category`` (1.0 for the oracle)."""

    @property
    def known(self) -> bool:
        return self.category != UNKNOWN


@dataclass
class Found:
    """The instances of one frame and the table they stand on."""

    labels: np.ndarray
    """(H, W) int32 instance label per pixel, 0 = background (table, robot, nothing)."""
    instances: list[FoundInstance]
    plane_world: np.ndarray | None
    """(4,) table plane (n, d) in the world frame, n . x + d = 0, n up; None if none fits."""
    reason: str
    """'' when instances were found, else why none was (no plane, nothing above it, ...)."""
    ignore: np.ndarray
    """(H, W) bool, the robot's own pixels (never an object, never an obstacle)."""
    timing_ms: dict[str, float] = field(default_factory=dict)


def robot_pixels(rgbd: RGBD, scene: TabletopScene) -> np.ndarray:
    """(H, W) bool, the pixels of the robot's own body (its self-filter): those whose depth
    point lies on the robot's model at its joint state, never the simulator's mask."""
    from envs.arm_pixels import panda_pixels

    if scene.panda is None:
        return np.zeros(rgbd.depth.shape, dtype=bool)
    return panda_pixels(rgbd.depth, rgbd.intrinsics.K, rgbd.T_world_cam, scene.panda)


def camera_frame(rgbd: RGBD) -> Capture:
    """What the camera gives of a rendered frame: colour, depth, intrinsics and its pose
    (the simulator's segmentation is left behind)."""
    from perception.frames.capture import Capture, Intrinsics

    c = rgbd.intrinsics
    intrinsics = Intrinsics(fx=c.fx, fy=c.fy, cx=c.cx, cy=c.cy, width=c.width, height=c.height)
    return Capture(
        color=rgbd.rgb, depth=rgbd.depth, intrinsics=intrinsics, T_world_cam=rgbd.T_world_cam
    )


def _segment(rgbd: RGBD, ignore: np.ndarray):
    from perception.frames.segmentation import segment

    return segment(
        rgbd.rgb, rgbd.depth, rgbd.intrinsics.K, T_world_cam=rgbd.T_world_cam, ignore=ignore
    )


def _plane_world(plane_cam: np.ndarray | None, T_world_cam: np.ndarray) -> np.ndarray | None:
    """A camera-frame plane (n, d) moved to the world frame."""
    if plane_cam is None:
        return None
    n_cam, d = np.asarray(plane_cam[:3], float), float(plane_cam[3])
    n_world = T_world_cam[:3, :3] @ n_cam
    # A point on the plane: -d n in the camera frame.
    on_plane = T_world_cam[:3, :3] @ (-d * n_cam) + T_world_cam[:3, 3]
    return np.concatenate([n_world, [-float(n_world @ on_plane)]])


class PredictedPerception:
    """Segmentation from depth and colour, categories from the estimator's head."""

    name: PerceptionName = "predicted"

    def __init__(self, classifier: PoseEstimator, segmenter: Grouping = "colour") -> None:
        if not classifier.has_category_head:
            raise ValueError(
                "predicted perception needs the estimator's category head beside its "
                "checkpoint (NAME.category.safetensors); train one with "
                "`flowgrasp train-category`, or run with --perception oracle"
            )
        self.classifier = classifier
        self.segmentation = SegmentationConfig(grouping=segmenter)
        """How the frame is segmented (``perception.frames.segmentation``)."""

    def find(self, rgbd: RGBD, scene: TabletopScene, generator=None) -> Found:
        """The instances of ``rgbd`` seen as a camera gives it; ``scene`` is read for the
        robot's joint state alone (its self-filter)."""
        import time

        tick = time.perf_counter()
        ignore = robot_pixels(rgbd, scene)
        self_filter_ms = 1e3 * (time.perf_counter() - tick)
        found = self.find_in(camera_frame(rgbd), ignore, generator)
        found.timing_ms = {"self_filter": self_filter_ms, **found.timing_ms}
        return found

    def find_in(self, frame: Capture, ignore: np.ndarray, generator=None) -> Found:
        """The instances of a camera ``frame``, never an object in the ``ignore`` pixels
        ((H, W) bool: the robot's own)."""
        from perception.frame import find_instances

        seg, found, timing = find_instances(
            self.classifier, frame, ignore=ignore, config=self.segmentation, generator=generator
        )
        instances = [
            FoundInstance(id=i, mask=m, points_cam=p, category=category, confidence=confidence)
            for i, m, p, category, confidence in found
        ]
        return Found(
            labels=seg.labels,
            instances=instances,
            plane_world=_plane_world(seg.plane_cam, frame.T_world_cam),
            reason=seg.reason,
            ignore=ignore,
            timing_ms=timing,
        )


class OraclePerception:
    """The simulator's instance masks and true categories (an explicit oracle: it reads the
    simulator's truth by design, only under ``--perception oracle``)."""

    name: PerceptionName = "oracle"

    def __init__(self, min_pixels: int = 50) -> None:
        self.min_pixels = min_pixels
        """Objects with fewer valid depth pixels are not seen (as ``envs.observation``)."""

    def find(self, rgbd: RGBD, scene: TabletopScene, generator=None) -> Found:
        import time

        ignore = robot_pixels(rgbd, scene)
        tick = time.perf_counter()
        # The plane comes from the depth, as for the predicted perception, so both columns
        # plan against the same kind of geometry.
        plane = _plane_world(_segment(rgbd, ignore).plane_cam, rgbd.T_world_cam)
        labels = np.zeros(rgbd.depth.shape, dtype=np.int32)
        instances = []
        for k, obj in enumerate(scene.objects, start=1):
            mask = (rgbd.seg == obj.body_id) & (rgbd.depth > 0)
            if int(mask.sum()) < self.min_pixels:
                continue
            labels[mask] = k
            instances.append(
                FoundInstance(
                    id=k,
                    mask=mask,
                    points_cam=rgbd.points_cam(mask),
                    category=obj.category,
                    confidence=1.0,
                )
            )
        reason = "" if instances else "no object has enough valid depth pixels in this view"
        return Found(
            labels=labels,
            instances=instances,
            plane_world=plane,
            reason=reason,
            ignore=ignore,
            timing_ms={"segment": 1e3 * (time.perf_counter() - tick), "classify": 0.0},
        )


def make_perception(name: PerceptionName, classifier_loader, segmenter: Grouping = "colour"):
    """The perception called ``name``; ``classifier_loader()`` gives the estimator whose
    category head the predicted perception uses (loaded only when needed), ``segmenter``
    how it groups the frame's pixels (``SegmentationConfig.grouping``)."""
    if name == "predicted":
        return PredictedPerception(classifier_loader(), segmenter)
    if name == "oracle":
        return OraclePerception()
    raise ValueError(f"unknown perception {name!r}; expected 'predicted' or 'oracle'")
