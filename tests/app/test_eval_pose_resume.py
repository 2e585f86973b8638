"""eval-pose resumes only records made with every result-deciding setting the same."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from safetensors.numpy import load_file, save_file

from flowgrasp.eval.eval_pose import EvalPoseConfig, run
from flowgrasp.pipeline import DEFAULT_CHECKPOINT

FAST = dict(max_objects=2, num_candidates=4, steps=2)
"""A learned column that costs well under a second on the tiny split."""


def _copy_checkpoint(where):
    """The shipped model as a checkpoint directory of its own (to be 'retrained')."""
    where.mkdir()
    shutil.copy(DEFAULT_CHECKPOINT, where / "model.safetensors")
    shutil.copy(DEFAULT_CHECKPOINT.with_suffix(".json"), where / "config.json")
    return where


def _retrain(checkpoint):
    """Change the weights in place, as training into the same folder would."""
    path = checkpoint / "model.safetensors"
    tensors = load_file(path)
    name = sorted(tensors)[0]
    tensors[name] = tensors[name] + np.float32(1e-3)
    save_file(tensors, path, metadata={"format": "flowgrasp"})


def _rewrite_set(split):
    """Re-render the set into the same folder with another option (its manifest changes)."""
    manifest = json.loads((split / "manifest.json").read_text())
    manifest["options"]["depth_noise"] = True
    (split / "manifest.json").write_text(json.dumps(manifest, indent=2))


# setting -> (first run's options, second run's options, what the refusal says)
STALE = {
    "num_candidates": ({}, {"num_candidates": 6}, "num_candidates: 4 -> 6"),
    "steps": ({}, {"steps": 3}, "steps: 2 -> 3"),
    "nocs_mug_convention": (
        {},
        {"nocs_mug_convention": True},
        "nocs_mug_convention: false -> true",
    ),
    "seed": ({}, {"seed": 7}, "seed: 0 -> 7"),
    "batch_size": ({}, {"batch_size": 1}, "batch_size: 16 -> 1"),
}


@pytest.mark.parametrize("setting", sorted(STALE))
def test_resume_with_another_setting_is_refused_naming_it(tiny_split, tmp_path, setting):
    first, second, message = STALE[setting]
    out = tmp_path / "out.json"
    run(EvalPoseConfig(set=str(tiny_split), json=out, **{**FAST, **first}))
    with pytest.raises(SystemExit) as refused:
        run(EvalPoseConfig(set=str(tiny_split), json=out, **{**FAST, **second}))
    text = str(refused.value)
    assert message in text and "--overwrite" in text and "\n" not in text


def test_a_column_made_with_another_fusion_is_refused(tiny_split, tmp_path):
    out = tmp_path / "fusion.json"
    # The ablation's plain-mean column, then the same name asked of a learned column fused
    # by the likelihood: another fusion rule under that name.
    run(EvalPoseConfig(set=str(tiny_split), json=out, fusion_ablation=True, **FAST))
    name = f"{DEFAULT_CHECKPOINT.name} mean"
    with pytest.raises(SystemExit, match='fusion: "mean" -> "likelihood"'):
        run(
            EvalPoseConfig(
                set=str(tiny_split), json=out, compare=(f"{name}={DEFAULT_CHECKPOINT}",), **FAST
            )
        )


def test_a_column_made_by_another_kind_of_estimator_is_refused(tiny_split, tmp_path):
    out = tmp_path / "kind.json"
    run(EvalPoseConfig(set=str(tiny_split), method="icp", max_objects=1, json=out))
    ckpt = str(DEFAULT_CHECKPOINT)
    with pytest.raises(SystemExit, match='kind: "icp" -> "rfm"'):
        run(EvalPoseConfig(set=str(tiny_split), json=out, compare=(f"icp={ckpt}",), **FAST))


def test_a_model_retrained_into_the_same_folder_is_refused(tiny_split, tmp_path):
    ckpt = _copy_checkpoint(tmp_path / "model")
    out = tmp_path / "retrained.json"
    cfg = EvalPoseConfig(set=str(tiny_split), checkpoint=ckpt, json=out, **FAST)
    run(cfg)
    _retrain(ckpt)
    with pytest.raises(SystemExit, match="checkpoint_sha256: "):
        run(cfg)


def test_a_test_set_rendered_again_into_the_same_folder_is_refused(tiny_split, tmp_path):
    split = tmp_path / "split"
    shutil.copytree(tiny_split, split)
    out = tmp_path / "set.json"
    cfg = EvalPoseConfig(set=str(split), method="icp", max_objects=1, json=out)
    run(cfg)
    _rewrite_set(split)
    with pytest.raises(SystemExit, match="set_sha256: "):
        run(cfg)


def test_records_made_before_fingerprints_are_refused_until_overwrite(tiny_split, tmp_path):
    out = tmp_path / "old.json"
    cfg = EvalPoseConfig(set=str(tiny_split), json=out, **FAST)
    run(cfg)
    records = out.with_suffix(".records.jsonl")
    old = [json.loads(line) for line in records.read_text().splitlines()]
    for rec in old:
        del rec["fingerprint"], rec["fingerprint_hash"]
    records.write_text("".join(json.dumps(r) + "\n" for r in old))
    with pytest.raises(SystemExit, match="made before fingerprints were recorded"):
        run(cfg)
    run(EvalPoseConfig(set=str(tiny_split), json=out, overwrite=True, **{**FAST, "seed": 3}))
    fresh = [json.loads(line) for line in records.read_text().splitlines()]
    assert len(fresh) == len(old)
    assert all(r["fingerprint"]["seed"] == 3 for r in fresh)


def test_an_extended_or_cut_run_gives_the_results_of_one_run(tiny_split, tmp_path):
    # The sampler draws for a batch jointly: results must not depend on where earlier runs
    # stopped (a smaller --max-objects, or a kill that cut the last record short).
    def predictions(path):
        recs = [
            json.loads(line) for line in path.with_suffix(".records.jsonl").read_text().splitlines()
        ]
        return {r["index"]: r["T_cam_obj_pred"] for r in recs}

    options = dict(set=str(tiny_split), num_candidates=4, steps=2, batch_size=2)
    whole = tmp_path / "whole.json"
    run(EvalPoseConfig(json=whole, **options))
    expected = predictions(whole)
    assert len(expected) == 6
    extended = tmp_path / "extended.json"
    run(EvalPoseConfig(json=extended, max_objects=3, **options))
    run(EvalPoseConfig(json=extended, **options))
    assert predictions(extended) == expected
    cut = tmp_path / "cut.json"
    run(EvalPoseConfig(json=cut, **options))
    records = cut.with_suffix(".records.jsonl")
    lines = records.read_text().splitlines(keepends=True)
    records.write_text("".join(lines[:-1]) + lines[-1][:20])  # killed mid-line
    run(EvalPoseConfig(json=cut, **options))
    assert predictions(cut) == expected
