"""`flowgrasp export-capture`: the pipeline's first view of an episode, written as a capture."""

from __future__ import annotations

import json

import numpy as np
import pytest

from envs.sensor import sensor_fingerprint
from flowgrasp.export_capture import ExportCaptureConfig, run
from flowgrasp.pipeline import Pipeline, PipelineConfig
from perception.frames.capture import read_capture


def test_run_writes_the_pipelines_first_view(tmp_path):
    cfg = ExportCaptureConfig(out=tmp_path / "c", seed=7, kind="clutter", num_objects=3)
    assert run(cfg) == 0
    capture = read_capture(tmp_path / "c")
    pipeline = Pipeline(PipelineConfig(camera="realistic"))  # export-capture's default
    scene = pipeline.new_scene(7, kind="clutter", num_objects=3)
    try:
        rng = np.random.default_rng([7, 13, 0])  # the first attempt's, as run_episode draws
        rgbd = pipeline.observe(scene, pipeline.camera_pose(7, 0), rng)
        seen = [o.category for o in scene.objects if (rgbd.seg == o.body_id).any()]
    finally:
        scene.close()
    np.testing.assert_array_equal(capture.color, rgbd.rgb)
    assert np.abs(capture.depth.astype(float) - rgbd.depth).max() <= 5e-4 + 1e-6
    gt = json.loads((tmp_path / "c" / "gt.json").read_text())
    assert [o["category"] for o in gt["objects"]] == seen and seen
    meta = json.loads((tmp_path / "c" / "meta.json").read_text())
    assert meta["provenance"]["seed"] == 7 and meta["provenance"]["depth_noise"] is True
    assert meta["provenance"]["sensor"] == sensor_fingerprint("d435")
    assert meta["provenance"]["camera"] == "realistic"
    with pytest.raises(FileExistsError, match="is not empty; pass --overwrite"):
        run(cfg)
    (tmp_path / "c" / "notes.txt").write_text("kept")
    assert run(ExportCaptureConfig(out=tmp_path / "c", seed=8, overwrite=True)) == 0
    assert (tmp_path / "c" / "notes.txt").read_text() == "kept"
    assert json.loads((tmp_path / "c" / "meta.json").read_text())["provenance"]["seed"] == 8


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"num_objects": 0}, "num_objects must be 1 to 6"),
        ({"seed": -1}, "--seed must be an integer in 0-9223372036854775807, got -1"),
        ({"depth_format": "tiff"}, "unknown depth_format 'tiff'"),
        ({"kind": "pile"}, "unknown kind 'pile'"),
        ({"sensor": "kinect"}, "unknown sensor 'kinect'"),
    ],
)
def test_config_refuses(fields, message):
    with pytest.raises(ValueError, match=message):
        ExportCaptureConfig(**fields)
