"""`flowgrasp export-capture --sequence`: eval-track's frames of a seed written as a capture
sequence, with every frame's truth, that reads back as what was rendered."""

from __future__ import annotations

import json

import numpy as np
import pytest

from envs.sequences import Motion, set_frame
from flowgrasp.export_capture import ExportCaptureConfig
from flowgrasp.pipeline import Pipeline, PipelineConfig
from geometry.rigid import invert
from perception.frames.capture_sequence import read_capture_sequence


def test_an_exported_sequence_reads_back_as_eval_tracks_frames(capture_sequence):
    meta = json.loads((capture_sequence / "meta.json").read_text())["provenance"]
    assert meta["generator"] == "flowgrasp export-capture" and meta["kind"] == "clutter"
    seed, objects, rate = meta["seed"], meta["num_objects"], meta["rate"]
    back = read_capture_sequence(capture_sequence)
    frames = len(back)
    gt = json.loads((capture_sequence / "gt.json").read_text())
    assert back.numbers == list(range(frames)) and len(gt["frames"]) == frames
    pipeline = Pipeline(PipelineConfig(camera="realistic"))  # export-capture's default
    scene = pipeline.new_scene(seed, kind="clutter", num_objects=objects)
    try:
        bodies = [o.body_id for o in scene.objects]
        motion = Motion.start(  # eval-track's sequence of this seed
            "turntable",
            rate,
            pipeline.camera_pose(seed, 0),
            {b: scene.T_world_obj(b) for b in bodies},
            np.random.default_rng([seed, 18]),
        )
        for f, (frame, truth) in enumerate(zip(back, gt["frames"], strict=True)):
            T_world_cam = set_frame(motion, scene, f, frames)
            rgbd = pipeline.observe(scene, T_world_cam, np.random.default_rng([seed, 18, f]))
            np.testing.assert_array_equal(frame.color, rgbd.rgb)
            assert np.abs(frame.depth.astype(float) - rgbd.depth).max() <= 5e-4 + 1e-6
            np.testing.assert_allclose(frame.T_world_cam, T_world_cam, atol=1e-12)
            # One id per object in every frame: the truth's, the mask's and the categories'.
            assert [o["id"] for o in truth["objects"]] == [1, 2, 3]
            assert sorted(frame.categories) == [1, 2, 3]
            for o in truth["objects"]:
                assert o["body_id"] == bodies[o["id"] - 1]
                assert frame.categories[o["id"]] == o["category"]
                assert (frame.mask == o["id"]).sum() >= o["num_points"] > 0
                T_cam_obj = invert(T_world_cam) @ scene.T_world_obj(o["body_id"])
                np.testing.assert_allclose(o["T_cam_obj"], T_cam_obj, atol=1e-9)
    finally:
        scene.close()
    assert meta["sequence_kind"] == "turntable" and frames == 4


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"sequence": 0}, "--sequence must be 1 to 1000 frames, got 0"),
        ({"sequence": 4, "rate": 0.0}, r"--rate must be a number in \(0, 45\]"),
        ({"sequence": 4, "sequence_kind": "spin"}, "unknown sequence_kind 'spin'"),
    ],
)
def test_export_refuses(fields, message):
    with pytest.raises(ValueError, match=message):
        ExportCaptureConfig(**fields)
