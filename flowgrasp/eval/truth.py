"""Evaluation truth: which scene body a perceived instance is, its true pose, and what the
records say of a pick from the simulator's side.

The pipeline calls these once perception is done, for the records; planning reads none of
it. The exceptions are the explicit oracles, each behind its own flag and reported as its
own column: the oracle estimator (``oracle_estimates``, here, since it is the true pose this
module finds), the oracle planner (``true_world_estimate``) and ``OraclePerception`` in
``flowgrasp.perceivers``, which reads the simulator's masks and categories by design.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from envs.execute import ExecutionConfig
from geometry.rigid import invert
from grasping.planners import oracle_estimate
from perception.evaluation.metrics import rotation_error

if TYPE_CHECKING:
    from envs.camera import RGBD
    from envs.scene import TabletopScene
    from flowgrasp.pipeline import Attempt, Perceived, PerceivedObject
    from perception.estimator import PoseEstimate
    from perception.symmetry import Symmetry


def match_bodies(
    labels: np.ndarray, seg: np.ndarray, body_ids: list[int], *, min_iou: float = 0.5
) -> dict[int, int]:
    """Instance label -> the scene body whose true mask it overlaps with IoU >= ``min_iou``
    (each body matched at most once, best IoU first).

    labels: (H, W) predicted instance labels (0 = none); seg: (H, W) true body id per pixel.
    """
    ids = [int(i) for i in np.unique(labels) if i > 0]
    if not ids or not body_ids:
        return {}
    pred = labels.ravel()
    true = seg.ravel()
    iou = np.zeros((len(ids), len(body_ids)))
    for a, i in enumerate(ids):
        mine = pred == i
        for b, body in enumerate(body_ids):
            theirs = true == body
            union = np.count_nonzero(mine | theirs)
            iou[a, b] = np.count_nonzero(mine & theirs) / union if union else 0.0
    out: dict[int, int] = {}
    for flat in np.argsort(-iou, axis=None):
        a, b = np.unravel_index(flat, iou.shape)
        if iou[a, b] < min_iou:
            break
        if ids[a] not in out and body_ids[b] not in out.values():
            out[ids[a]] = body_ids[b]
    return out


def true_T_cam_obj(scene: TabletopScene, body_id: int, T_world_cam: np.ndarray) -> np.ndarray:
    """(4, 4) true pose of ``body_id`` in the camera frame."""
    return invert(T_world_cam) @ scene.T_world_obj(body_id)


def match_objects(
    scene: TabletopScene, rgbd: RGBD, labels: np.ndarray, objects: list[PerceivedObject]
) -> None:
    """Set each perceived object's ``body_id`` (the scene body whose true mask its label in
    ``labels`` (H, W) matches, or None) and ``T_cam_obj_true`` (that body's pose when
    ``rgbd`` was taken)."""
    matched = match_bodies(labels, rgbd.seg, [o.body_id for o in scene.objects])
    for o in objects:
        o.body_id = matched.get(o.id)
        if o.body_id is not None:
            o.T_cam_obj_true = true_T_cam_obj(scene, o.body_id, rgbd.T_world_cam)


def oracle_estimates(
    scene: TabletopScene, objects: list[PerceivedObject], *, min_points: int
) -> None:
    """The oracle estimator: each matched object with at least ``min_points`` points gets
    a one-sample camera-frame estimate at its body's true pose (with the oracle perception
    only, which ``PipelineConfig`` checks, so every instance is a body)."""
    for o in objects:
        if o.body_id is None or len(o.points_cam) < min_points:
            continue
        obj = scene.object(o.body_id)
        o.estimate = oracle_estimate(
            category=obj.category,
            symmetry=obj.symmetry,
            T_frame_obj=o.T_cam_obj_true,
            frame="cam",
            size=obj.size,
        )


def true_world_estimate(scene: TabletopScene, body_id: int) -> PoseEstimate:
    """The oracle planner's estimate: one world-frame sample at ``body_id``'s true pose."""
    obj = scene.object(body_id)
    return oracle_estimate(
        category=obj.category,
        symmetry=obj.symmetry,
        T_frame_obj=scene.T_world_obj(body_id),
        frame="world",
        size=obj.size,
    )


def pose_error(
    estimate: PoseEstimate, T_cam_obj_true: np.ndarray, symmetry: Symmetry | None = None
) -> tuple[float, float]:
    """Symmetry-aware rotation error (deg) and translation error (cm) of the fused pose of a
    camera-frame estimate against the true ``T_cam_obj_true`` (4, 4). ``symmetry``: the
    object's own (``ObjectInstance.symmetry``, which may differ from its category's);
    the estimate's category symmetry if None."""
    group = estimate.symmetry if symmetry is None else symmetry
    rot = rotation_error(T_cam_obj_true[:3, :3], estimate.T_cam_obj[:3, :3], group)
    trans = np.linalg.norm(T_cam_obj_true[:3, 3] - estimate.T_cam_obj[:3, 3])
    return float(np.degrees(rot)), float(100.0 * trans)


def describe_target(record: Attempt, scene: TabletopScene, target: PerceivedObject) -> None:
    """The truth of an executed (or failed) pick's record: the true category of the object
    the target instance is ('' if none) and the error of its fused pose."""
    record.category = "" if target.body_id is None else scene.object(target.body_id).category
    if target.estimate is not None and target.T_cam_obj_true is not None:
        record.rot_err_deg, record.trans_err_cm = pose_error(
            target.estimate, target.T_cam_obj_true, scene.object(target.body_id).symmetry
        )


def describe_refusal(record: Attempt, scene: TabletopScene, perceived: Perceived) -> None:
    """The truth of a refused pick's record: the largest instance that is an object (its
    true category, and what perception called it), so per-category rates count the
    refusal; left as it is when no instance is an object."""
    seen = [o for o in perceived.objects if o.body_id is not None]
    if seen:
        top = max(seen, key=lambda o: len(o.points_cam))
        record.category = scene.object(top.body_id).category
        record.predicted_category = top.category
        record.category_confidence = top.instance.confidence


def up_axes(scene: TabletopScene) -> dict[int, np.ndarray]:
    """body -> (3,) world direction of each object's up axis now (for ``tipped_others``)."""
    return {o.body_id: scene.T_world_obj(o.body_id)[:3, 2] for o in scene.objects}


def tipped_others(scene: TabletopScene, up_before: dict, target_body: int | None) -> list[str]:
    """Categories of the objects still in ``scene``, other than the target, whose up axis
    turned past ``ExecutionConfig.tipped_angle`` from ``up_before`` (``up_axes`` before the
    pick)."""
    limit = np.cos(ExecutionConfig.tipped_angle)
    return [
        o.category
        for o in scene.objects
        if o.body_id != target_body
        and o.body_id in up_before
        and float(scene.T_world_obj(o.body_id)[:3, 2] @ up_before[o.body_id]) < limit
    ]
