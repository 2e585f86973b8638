"""The pipeline options many commands share are declared once, in ``flowgrasp.options``."""

from __future__ import annotations

import dataclasses
import re
import subprocess
import sys
import typing
from pathlib import Path

import pytest

from flowgrasp.options import (
    CONTACT_FORCE,
    DEFAULT_CANDIDATES,
    MAX_OBJECTS,
    CameraName,
    PerceptionName,
    PipelineOptions,
    SegmenterName,
    check_candidates,
    check_scene_options,
)

ROOT = Path(__file__).resolve().parents[2]
SOURCES = sorted((ROOT / "flowgrasp").rglob("*.py"))


def _lines(pattern: str) -> list[str]:
    regex = re.compile(pattern)
    return [
        f"{path.relative_to(ROOT)}:{n}: {line.strip()}"
        for path in SOURCES
        for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1)
        if regex.search(line)
    ]


def test_the_perception_names_are_declared_once():
    assert SOURCES
    declared = _lines(r"^\s*PerceptionName\s*(:[^=]*)?=\s*(typing\.)?Literal\[")
    assert len(declared) == 1 and declared[0].startswith("flowgrasp/options.py:"), declared
    values = "|".join(re.escape(f'"{v}"') for v in typing.get_args(PerceptionName))
    spelled = _lines(rf"Literal\[\s*({values})\s*,\s*({values})\s*\]")
    assert spelled == [declared[0]], spelled


def test_every_command_draws_the_shared_default_of_candidates():
    assert _lines(r"num_candidates\s*:\s*int\s*=\s*50\b") == []
    for cls in _command_configs():
        fields = {f.name: f for f in dataclasses.fields(cls)}
        assert fields["num_candidates"].default == DEFAULT_CANDIDATES == 50, cls.__name__


def _command_configs():
    from flowgrasp.estimate import EstimateConfig
    from flowgrasp.eval.eval_grasp import EvalGraspConfig
    from flowgrasp.eval.eval_perception import EvalPerceptionConfig
    from flowgrasp.eval.eval_pose import EvalPoseConfig
    from flowgrasp.eval.soak import SoakConfig
    from flowgrasp.pick import PickConfig
    from flowgrasp.pipeline import PipelineConfig
    from flowgrasp.place import PlaceTaskConfig
    from flowgrasp.view.config import ViewConfig

    return (
        EstimateConfig,
        EvalGraspConfig,
        EvalPerceptionConfig,
        EvalPoseConfig,
        PickConfig,
        PipelineConfig,
        PlaceTaskConfig,
        SoakConfig,
        ViewConfig,
    )


def test_no_command_declares_a_shared_option_again():
    shared = {f.name: f for f in dataclasses.fields(PipelineOptions)}
    for cls in _command_configs():
        own = set(cls.__dict__.get("__annotations__", {}))
        again = sorted(own & set(shared))
        assert not again, f"{cls.__name__} declares {again} again"
        for f in dataclasses.fields(cls):
            if f.name in shared:  # inherited: the one declaration's default
                assert f.default == shared[f.name].default, (cls.__name__, f.name)
    # pick, eval-grasp and view take every pipeline option; the others what they use.
    from flowgrasp.pick import PickConfig
    from flowgrasp.view.config import ViewConfig

    assert issubclass(PickConfig, PipelineOptions) and issubclass(ViewConfig, PipelineOptions)


def test_the_pipeline_is_built_from_every_shared_option(tmp_path):
    from flowgrasp.pick import PickConfig
    from flowgrasp.pipeline import PipelineConfig

    changed = {
        "checkpoint": tmp_path / "model.safetensors",
        "num_candidates": 7,
        "segmenter": "boundary",
        "camera": "ideal",
        "cache_dir": tmp_path / "cache",
        "perception": "oracle",
        "estimator": "oracle",
        "planner": "mean",
        "grasp_kinds": ("top",),
        "min_robustness": 0.2,
        "contact_force": 35.0,
        "pre_grasp": "slide",
    }
    assert set(changed) == {f.name for f in dataclasses.fields(PipelineOptions)}
    pipeline = PipelineConfig.of(PickConfig(**changed))
    assert {name: getattr(pipeline, name) for name in changed} == changed
    assert PipelineConfig.of(PickConfig(**changed), planner="robust").planner == "robust"
    with pytest.raises(ValueError, match="needs the true masks"):
        PickConfig(estimator="oracle")  # the pipeline's own rule, checked by the command


def test_the_names_spelled_out_for_light_options_are_the_simulations():
    from envs import appearance
    from envs.execute import ExecutionConfig
    from perception.frames import segmentation

    assert typing.get_args(CameraName) == typing.get_args(appearance.CameraName)
    assert typing.get_args(SegmenterName) == typing.get_args(segmentation.Grouping)
    assert ExecutionConfig().contact_force == CONTACT_FORCE
    assert typing.get_args(PerceptionName) == ("predicted", "oracle")


def test_check_candidates_takes_one_to_the_estimators_most():
    from perception.estimator import MAX_CANDIDATES

    check_candidates(1)
    check_candidates(MAX_CANDIDATES)
    with pytest.raises(ValueError, match="num_candidates must be >= 1, got 0"):
        check_candidates(0)
    with pytest.raises(
        ValueError,
        match=rf"num_candidates must be 1-{MAX_CANDIDATES} \(pose samples per object\), "
        rf"got {MAX_CANDIDATES + 1}",
    ):
        check_candidates(MAX_CANDIDATES + 1)
    with pytest.raises(ValueError, match=f"got {MAX_CANDIDATES + 1}"):
        check_scene_options(1, MAX_CANDIDATES + 1)


def test_the_scene_bound_is_the_simulations():
    from envs.placement import MAX_OBJECTS as PLACED

    assert MAX_OBJECTS == PLACED
    check_scene_options(MAX_OBJECTS, DEFAULT_CANDIDATES)
    with pytest.raises(ValueError, match=f"objects must be 1-{MAX_OBJECTS}, got 9"):
        check_scene_options(MAX_OBJECTS + 1, DEFAULT_CANDIDATES)


def test_the_options_load_no_model_or_simulation_code():
    code = (
        "import sys, flowgrasp.options, flowgrasp.view.config; "
        "heavy = sorted({'torch', 'pybullet', 'envs', 'scipy'} & set(sys.modules)); "
        "assert not heavy, heavy"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert run.returncode == 0, run.stderr


def test_the_device_option_is_declared_once_and_taken_by_its_commands():
    from flowgrasp.bench import BenchConfig
    from flowgrasp.estimate import EstimateConfig
    from flowgrasp.eval.eval_pose import EvalPoseConfig
    from flowgrasp.options import DeviceOptions
    from perception.training.train import TrainConfig

    packages = ("geometry", "perception", "grasping", "envs", "flowgrasp")
    declared = [
        str(path.relative_to(ROOT))
        for package in packages
        for path in sorted((ROOT / package).rglob("*.py"))
        for line in path.read_text(encoding="utf-8").splitlines()
        if re.match(r"^\s*device\s*:\s*(DeviceName|str|typing\.Literal|Literal)\b", line)
    ]
    assert declared == ["perception/device.py"], declared
    for cls in (TrainConfig, EstimateConfig, EvalPoseConfig, BenchConfig):
        assert issubclass(cls, DeviceOptions), cls.__name__
        assert "device" not in cls.__dict__.get("__annotations__", {}), cls.__name__
        assert {f.name: f.default for f in dataclasses.fields(cls)}["device"] == "cpu"


def test_the_tracking_options_are_declared_once_and_taken_by_both_tracking_commands():
    from flowgrasp.eval.eval_track import EvalTrackConfig
    from flowgrasp.options import TrackOptions
    from flowgrasp.track import TrackCaptureConfig

    shared = {f.name: f.default for f in dataclasses.fields(TrackOptions)}
    assert set(shared) == {"start", "steps", "track_candidates", "gate"}
    for cls in (EvalTrackConfig, TrackCaptureConfig):
        assert issubclass(cls, TrackOptions), cls.__name__
        assert not set(cls.__dict__.get("__annotations__", {})) & set(shared), cls.__name__
        assert {f.name: f.default for f in dataclasses.fields(cls)}.items() >= shared.items()
    assert TrackOptions().track_config() == TrackCaptureConfig(capture_seq=Path(".")).track_config()
    # The flags' defaults are the tracker's own (a change of either shows here).
    from perception.tracking import DEFAULT_TRACK

    config = TrackOptions().track_config()
    assert (config.start, config.steps, config.num_candidates) == (
        DEFAULT_TRACK.start,
        DEFAULT_TRACK.steps,
        DEFAULT_TRACK.num_candidates,
    )
    with pytest.raises(ValueError, match="--steps must be an integer >= 1, got 0"):
        TrackCaptureConfig(capture_seq=Path("."), steps=0)


def test_the_backend_options_are_declared_once_and_default_to_the_local_pool():
    from flowgrasp.eval.eval_grasp import EvalGraspConfig
    from flowgrasp.options import BackendOptions

    shared = {f.name for f in dataclasses.fields(BackendOptions)}
    assert shared == {"backend", "ray_address"}
    declared = _lines(r"^\s*(backend|ray_address)\s*:")
    assert len(declared) == 2, declared
    assert all(line.startswith("flowgrasp/options.py:") for line in declared), declared
    assert issubclass(EvalGraspConfig, BackendOptions)
    cfg = EvalGraspConfig()
    assert (cfg.backend, cfg.ray_address) == ("local", None)
