"""Association of a frame's instances with tracks: by category and nearest centre in the
world frame, one instance a track, tracks that wait and are dropped."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from perception.estimator import PoseEstimator
from perception.multi_track import MultiTracker

CATEGORIES = ("can", "box", "mug")
SHIPPED = Path(__file__).resolve().parents[2] / "perception" / "assets" / "default.safetensors"


@pytest.fixture(scope="module")
def shipped():
    return PoseEstimator.from_checkpoint(SHIPPED)


def _instances(objs, shift=(0.0, 0.0, 0.0)):
    return [
        (p.astype(np.float64) + np.asarray(shift), CATEGORIES[c])
        for p, c in zip(objs["points_cam"], objs["category"])
    ]


def test_tracks_follow_their_objects_through_a_moving_camera_and_wait_when_unseen(
    shipped, synthetic_objects
):
    objs = synthetic_objects(3, 11)
    g = torch.Generator().manual_seed(0)
    tracker = MultiTracker.learned(shipped, max_missed=2)
    first = tracker.step(_instances(objs), generator=g)
    assert [t.track_id for t in first] == [0, 1, 2] and all(t.started for t in first)
    # The camera moved 5 cm along its x axis: the points move the other way in its frame,
    # the objects stay where they were in the world; given in another order.
    T_world_cam = np.eye(4)
    T_world_cam[0, 3] = 0.05
    moved = _instances(objs, shift=np.array([-0.05, 0.0, 0.0]))
    second = tracker.step(moved[::-1], T_world_cam, generator=g)
    assert [t.track_id for t in second] == [2, 1, 0]
    assert not any(t.started or t.restarted for t in second)
    for t, (points, _) in zip(second, moved[::-1], strict=True):
        # In the camera frame the estimate sits on this frame's points.
        assert np.linalg.norm(t.estimate.T_cam_obj[:3, 3] - points.mean(0)) < 0.05
    # Object 0 unseen for two frames: its track waits, then is dropped and a new one begins.
    for _ in range(2):
        tracker.step(moved[1:], T_world_cam, generator=g)
    assert tracker.started == 3
    tracker.step(moved[1:], T_world_cam, generator=g)
    (back,) = tracker.step(moved[:1], T_world_cam, generator=g)
    assert back.started and back.track_id == 3 and tracker.started == 4


def test_an_instance_of_another_category_or_beyond_the_gate_starts_a_track(
    shipped, synthetic_objects
):
    objs = synthetic_objects(1, 11)
    g = torch.Generator().manual_seed(0)
    tracker = MultiTracker.learned(shipped, gate=0.05)
    ((points, category),) = _instances(objs)
    tracker.step([(points, category)], generator=g)
    other = next(c for c in CATEGORIES if c != category)
    (renamed,) = tracker.step([(points, other)], generator=g)
    assert renamed.started
    (far,) = tracker.step([(points + np.array([0.0, 0.2, 0.0]), category)], generator=g)
    assert far.started and tracker.started == 3
    with pytest.raises(ValueError, match="gate"):
        MultiTracker.learned(shipped, gate=0.0)
    with pytest.raises(ValueError, match="T_world_cam"):
        tracker.step([(points, category)], np.eye(3), generator=g)
