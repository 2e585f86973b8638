"""eval-grasp resumes only records made with every result-deciding setting the same, and an
episode that crashes becomes a recorded outcome."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace

import numpy as np
import pytest
from safetensors.numpy import load_file, save_file

from envs.sensor import sensor_fingerprint
from flowgrasp.eval import eval_grasp, fingerprint
from flowgrasp.eval.episodes import EpisodeJob, error_record, pipeline_fingerprint
from flowgrasp.eval.eval_grasp import EvalGraspConfig, column_fingerprint, run, summarise
from flowgrasp.pipeline import DEFAULT_CHECKPOINT, PipelineConfig


def _write_record(cfg: EvalGraspConfig, path, *, edit=None) -> None:
    """The record episode 0 of ``cfg`` would leave (hand-written: no physics), its
    fingerprint optionally edited (a code-level setting that has since changed)."""
    digest = fingerprint.checkpoint_sha256(cfg.checkpoint) if cfg.estimator == "rfm" else None
    column = (
        cfg.planner,
        cfg.estimator,
        cfg.perception,
        None,
        None,
        False,
    )  # the run's segmenter and pre-grasp, open loop
    fp = column_fingerprint(cfg, column, digest)
    fp.update(edit or {})
    attempt = {"episode_seed": cfg.seed, "attempt": 0, "category": "mug"}
    record = {
        "column": ":".join(column[:3]),
        "episode": 0,
        "seed": cfg.seed,
        "placed": 1,
        "attempts": [{**attempt, "outcome": "SUCCESS", "reason": ""}],
    }
    path.write_text(json.dumps(fingerprint.stamp(record, fp)) + "\n")


def _copy_checkpoint(where):
    where.mkdir()
    shutil.copy(DEFAULT_CHECKPOINT, where / "model.safetensors")
    shutil.copy(DEFAULT_CHECKPOINT.with_suffix(".json"), where / "config.json")
    return where


BASE = EvalGraspConfig(scene="single", episodes=1, workers=1)

# setting -> (the config the records were made with, the rerun's, what the refusal says)
STALE = {
    "scene": (BASE, replace(BASE, scene="clutter"), 'scene: "single" -> "clutter"'),
    "num_candidates": (BASE, replace(BASE, num_candidates=20), "num_candidates: 50 -> 20"),
    "objects": (
        replace(BASE, scene="clutter", objects=5),
        replace(BASE, scene="clutter", objects=3),
        "objects: 5 -> 3",
    ),
    "categories": (
        replace(BASE, categories=("mug",)),
        replace(BASE, categories=("can",)),
        'categories: ["mug"] -> ["can"]',
    ),
    "seed": (BASE, replace(BASE, seed=5), "seed: 0 -> 5"),
}


@pytest.mark.parametrize("setting", sorted(STALE))
def test_resume_with_another_setting_is_refused_naming_it(tmp_path, setting):
    made, rerun, message = STALE[setting]
    out = tmp_path / "out.json"
    _write_record(made, out.with_suffix(".records.jsonl"))
    with pytest.raises(SystemExit) as refused:
        run(replace(rerun, json=out))
    text = str(refused.value)
    assert message in text and "--overwrite" in text and "\n" not in text


@pytest.mark.parametrize(
    "edit, message",
    [
        ({"depth_noise": False}, "depth_noise: false -> true"),
        # Episodes seen through another depth model (the older one, before the stereo one).
        (
            {"sensor": sensor_fingerprint("simple")},
            f'sensor: "{sensor_fingerprint("simple")}" -> "{sensor_fingerprint("d435")}"',
        ),
        ({"max_failures": 3}, "max_failures: 3 -> 2"),
        ({"execution.close_force": 30.0}, "execution.close_force: 30.0 -> 40.0"),
        # Another category head: the predicted masks' categories may differ.
        ({"category_head_sha256": "0" * 64}, "category_head_sha256: 000000000000 -> "),
    ],
)
def test_records_made_with_other_code_level_settings_are_refused(tmp_path, edit, message):
    out = tmp_path / "code.json"
    _write_record(BASE, out.with_suffix(".records.jsonl"), edit=edit)
    with pytest.raises(SystemExit, match=message):
        run(replace(BASE, json=out))


def test_the_sensor_model_is_in_the_fingerprint_only_with_depth_noise():
    noisy = pipeline_fingerprint(PipelineConfig(sensor="d415"), None)
    assert noisy["sensor"] == sensor_fingerprint("d415") != sensor_fingerprint("d435")
    # Exact depth: the sensor decides nothing, and records of such runs keep their print.
    exact = pipeline_fingerprint(PipelineConfig(depth_noise=False, sensor="d415"), None)
    assert "sensor" not in exact and exact["depth_noise"] is False


def test_the_boundary_network_is_in_the_fingerprint_only_where_it_segments():
    from flowgrasp.eval.fingerprint import boundary_sha256

    by_boundary = pipeline_fingerprint(PipelineConfig(segmenter="boundary"), None)
    assert by_boundary["boundary_sha256"] == boundary_sha256()
    assert "boundary_sha256" not in pipeline_fingerprint(PipelineConfig(), None)
    oracle = PipelineConfig(perception="oracle", segmenter="boundary")
    assert "boundary_sha256" not in pipeline_fingerprint(oracle, None)


def test_a_model_retrained_into_the_same_folder_is_refused(tmp_path):
    ckpt = _copy_checkpoint(tmp_path / "model")
    cfg = replace(BASE, checkpoint=ckpt, json=tmp_path / "retrained.json")
    _write_record(cfg, cfg.json.with_suffix(".records.jsonl"))
    tensors = load_file(ckpt / "model.safetensors")
    name = sorted(tensors)[0]
    tensors[name] = tensors[name] + np.float32(1e-3)
    save_file(tensors, ckpt / "model.safetensors", metadata={"format": "flowgrasp"})
    with pytest.raises(SystemExit, match="checkpoint_sha256: "):
        run(cfg)


def test_records_made_before_fingerprints_are_refused(tmp_path):
    out = tmp_path / "old.json"
    records = out.with_suffix(".records.jsonl")
    old = {"column": "robust:rfm:predicted", "episode": 0, "seed": 0, "placed": 1, "attempts": []}
    records.write_text(json.dumps(old) + "\n")
    with pytest.raises(SystemExit, match="made before fingerprints were recorded"):
        run(replace(BASE, json=out))


def test_matching_records_are_resumed_without_running_anything(tmp_path):
    out = tmp_path / "same.json"
    _write_record(BASE, out.with_suffix(".records.jsonl"))
    run(replace(BASE, json=out))
    report = json.loads(out.read_text())
    assert report["episodes"] == 1 and report["successes"] == 1 and report["errors"] == []


def test_overwrite_discards_stale_records(tmp_path):
    cfg = EvalGraspConfig(
        planner="oracle", estimator="oracle", perception="oracle", episodes=1, workers=1
    )
    out = tmp_path / "over.json"
    records = out.with_suffix(".records.jsonl")
    _write_record(replace(cfg, seed=9), records)
    run(replace(cfg, json=out, overwrite=True))
    (rec,) = [json.loads(line) for line in records.read_text().splitlines()]
    assert rec["seed"] == 0 and rec["fingerprint"]["seed"] == 0
    assert json.loads(out.read_text())["episodes"] == 1


def test_an_episode_that_raises_is_recorded_as_an_error_and_the_run_goes_on(tmp_path, monkeypatch):
    # A checkpoint whose weights are garbage: every episode raises inside its worker, when
    # the worker's pipeline loads it. run() refuses such a checkpoint before any worker
    # starts (the bad-input matrix); that check is taken out here to reach the workers.
    broken = tmp_path / "broken.safetensors"
    broken.write_bytes(b"not a safetensors file")
    shutil.copyfile(DEFAULT_CHECKPOINT.with_suffix(".json"), broken.with_suffix(".json"))
    out = tmp_path / "err.json"
    cfg = EvalGraspConfig(scene="single", planner="mean", checkpoint=broken, episodes=2, workers=1)
    with pytest.raises(ValueError, match="broken.safetensors"):
        run(replace(cfg, json=out))
    assert not out.with_suffix(".records.jsonl").exists()
    monkeypatch.setattr(eval_grasp, "_load_models", lambda cfg: None)
    assert run(replace(cfg, json=out)) == 1  # every episode an ERROR: no result
    report = json.loads(out.read_text())
    assert report["episodes"] == 2 and report["failures"] == {"ERROR": 2}
    assert [e["seed"] for e in report["errors"]] == [0, 1]
    assert all(e["error"].startswith("ValueError: ") for e in report["errors"])
    assert all("broken.safetensors" in e["error"] for e in report["errors"])
    assert "failures: ERROR" in out.with_suffix(".md").read_text()


def test_a_worker_that_died_twice_counts_as_a_failed_error_episode():
    job = EpisodeJob("robust:rfm", 3, 3, "single", 1, "can", PipelineConfig())
    rec = error_record(job, "WorkerDied: its worker died 2 times (last: pid 1 killed by SIGKILL)")
    report = summarise(
        [rec], scene="single", planner="robust", estimator="rfm", perception="predicted"
    )
    assert report["attempts"] == 1 and report["failures"] == {"ERROR": 1}
    assert report["per_category"]["can"]["successes"] == 0
    assert report["errors"][0]["error"].startswith("WorkerDied")
