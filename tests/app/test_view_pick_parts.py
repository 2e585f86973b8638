"""What the pick controller hands the UI from a perceived frame: every instance found, in
its mask colour, with the truth where it is known, and the pose distributions of matched
and unmatched instances alike. A hand-made frame, no simulation."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from envs.camera import RGBD, CameraIntrinsics
from envs.categories import CATEGORIES
from flowgrasp import pick_controller
from flowgrasp.perceivers import Found, FoundInstance
from flowgrasp.pipeline import Perceived, PerceivedObject
from flowgrasp.view import glyphs
from flowgrasp.view.snapshot import ObjectView, Snapshot
from grasping.planners import oracle_estimate

INTRINSICS = CameraIntrinsics()
T_WORLD_CAM = np.eye(4)
T_WORLD_CAM[:3, 3] = [0.5, 0.0, 1.0]
# Instance id -> (predicted category, its pixel block, the scene body it truly is).
FOUND = {
    1: ("mug", (slice(20, 60), slice(20, 60)), 10),
    2: ("box", (slice(100, 130), slice(100, 150)), 11),
    3: ("bowl", (slice(180, 200), slice(200, 260)), None),
}
BODIES = {10: "mug", 11: "can"}


def _pose(depth: float) -> np.ndarray:
    T = np.eye(4)
    T[2, 3] = depth
    return T


def _perceived() -> tuple[SimpleNamespace, Perceived]:
    shape = (INTRINSICS.height, INTRINSICS.width)
    depth = np.zeros(shape, np.float32)
    labels = np.zeros(shape, np.int32)
    seg = np.full(shape, -1, np.int32)
    for i, (_, block, body) in FOUND.items():
        depth[block], labels[block] = 0.8, i
        seg[block] = -1 if body is None else body
    depth[200:, :40] = 1.2  # the table: in the cloud, no instance's
    rgbd = RGBD(np.full((*shape, 3), 90, np.uint8), depth, seg, T_WORLD_CAM, INTRINSICS)
    objects = []
    for i, (category, _, body) in FOUND.items():
        points = rgbd.points_cam(labels == i)
        instance = FoundInstance(
            id=i, mask=labels == i, points_cam=points, category=category, confidence=0.5 + i / 10
        )
        estimate = oracle_estimate(
            category=category,
            symmetry=CATEGORIES[category].symmetry,
            T_frame_obj=_pose(0.8),
            frame="cam",
            size=np.full(3, 0.08),
        )
        truth = None if body is None else _pose(0.82)
        objects.append(PerceivedObject(instance, points, estimate, body, truth))
    found = Found(labels, [o.instance for o in objects], None, "", np.zeros(shape, bool))
    scene_objects = [
        SimpleNamespace(body_id=b, category=c, symmetry=CATEGORIES[c].symmetry)
        for b, c in BODIES.items()
    ]
    scene = SimpleNamespace(
        objects=scene_objects, object=lambda b: next(o for o in scene_objects if o.body_id == b)
    )
    return scene, Perceived(rgbd, found, objects, "predicted", {})


def _snapshot(scene, parts: dict) -> Snapshot:
    objects = tuple(
        ObjectView(f"{o.category}_{k}", o.category, np.zeros((3, 3)), [[0, 1, 2]], np.eye(4))
        for k, o in enumerate(scene.objects)
    )
    return Snapshot(objects=objects, **{k: v for k, v in parts.items() if k != "errors"})


def test_every_instance_comes_with_its_colour_points_and_truth():
    scene, perceived = _perceived()
    parts = pick_controller.perception_parts(
        SimpleNamespace(intrinsics=INTRINSICS), scene, perceived
    )
    mug, box, bowl = parts["instances"]
    assert [v.name for v in parts["instances"]] == ["mug_0", "can_1", "instance_3"]
    assert [v.color for v in parts["instances"]] == [glyphs.instance_color(i) for i in FOUND]
    assert (mug.true_category, box.true_category, bowl.true_category) == ("mug", "can", None)
    assert box.wrong and not mug.wrong and not bowl.wrong
    assert box.confidence == pytest.approx(0.7)
    for view in parts["instances"]:
        expected = perceived.rgbd.points_world(perceived.found.labels == view.id)
        assert np.allclose(view.points_world, expected)
    assert len(parts["point_cloud"].points_world) > sum(
        len(v.points_world) for v in (mug, box, bowl)
    )
    snapshot = _snapshot(scene, parts)
    # The unmatched instance's distribution is shown under its own name, without a truth.
    assert [p.object_name for p in snapshot.poses] == ["mug_0", "can_1", "instance_3"]
    assert snapshot.pose_of("instance_3").T_world_true is None
    assert snapshot.pose_of("mug_0").T_world_true[2, 3] == pytest.approx(1.82)
    assert set(parts["errors"]) == {"mug_0", "can_1"}
    assert pick_controller._target_name(parts, 3) == "instance_3"
    assert pick_controller._target_name(parts, 2) == "can_1"


def test_instance_points_are_thinned_like_the_cloud(monkeypatch):
    monkeypatch.setattr(pick_controller, "MAX_CLOUD_POINTS", 500)
    scene, perceived = _perceived()
    parts = pick_controller.perception_parts(
        SimpleNamespace(intrinsics=INTRINSICS), scene, perceived
    )
    assert len(parts["point_cloud"].points_world) == 500
    assert sum(len(v.points_world) for v in parts["instances"]) == 500
    for view in parts["instances"]:
        mask = perceived.found.labels == view.id
        assert 0 < len(view.points_world) < np.count_nonzero(mask)
        own = {tuple(p) for p in np.round(perceived.rgbd.points_world(mask), 6)}
        assert {tuple(p) for p in np.round(view.points_world, 6)} <= own


def test_the_view_builds_the_pipeline_with_its_perception(monkeypatch):
    built = []
    monkeypatch.setattr(pick_controller, "Pipeline", lambda config: built.append(config))
    from flowgrasp.view import ViewConfig

    pick_controller.make_controller(ViewConfig(perception="oracle", num_candidates=7))
    assert (built[0].perception, built[0].num_candidates) == ("oracle", 7)
