"""The pose evaluation front end: schema, resumption, tables and plots."""

from __future__ import annotations

import json
import math

import pytest

from flowgrasp.eval.eval_pose import EvalPoseConfig, run


def test_icp_column_writes_the_documented_schema(tiny_split, tmp_path):
    out = tmp_path / "icp.json"
    run(EvalPoseConfig(set=str(tiny_split), method="icp", json=out))
    report = json.loads(out.read_text())
    assert report["method"] == "icp"
    assert report["num_objects"] == 6
    for key in ("iou25", "iou50", "iou75", "5deg2cm", "5deg5cm", "10deg2cm", "10deg5cm"):
        assert 0.0 <= report["mean"][key] <= 100.0
    # the thresholds nest: a looser one never counts fewer objects
    mean = report["mean"]
    assert mean["5deg2cm"] <= mean["5deg5cm"] <= mean["10deg5cm"]
    assert mean["iou75"] <= mean["iou50"] <= mean["iou25"]
    assert sum(c["num_objects"] for c in report["per_category"].values()) == 6
    assert report["fps"] > 0 and report["model"] == "icp"
    # the symmetric categories' mean leaves the mug (no symmetry) out
    symmetric = [c for c in report["per_category"] if c != "mug"]
    assert symmetric
    for key in ("5deg2cm", "iou50", "rot_err_deg"):
        expected = sum(report["per_category"][c][key] for c in symmetric) / len(symmetric)
        assert report["mean_symmetric"][key] == pytest.approx(expected)
    md = out.with_suffix(".md").read_text()
    assert md.count("|") > 20 and "Mean over the symmetric categories" in md
    assert (tmp_path / "icp_rotation_cdf.png").is_file()


def test_rerun_reuses_saved_records(tiny_split, tmp_path):
    out = tmp_path / "again.json"
    cfg = EvalPoseConfig(set=str(tiny_split), method="icp", json=out)
    run(cfg)
    records = out.with_suffix(".records.jsonl")
    before = records.read_text()
    first = json.loads(out.read_text())
    run(cfg)  # everything is recorded: nothing is estimated again
    assert records.read_text() == before
    again = json.loads(out.read_text())
    assert again["mean"] == first["mean"]


def test_unknown_set_is_reported(tmp_path):
    with pytest.raises(SystemExit, match="unknown test set"):
        run(EvalPoseConfig(set=str(tmp_path / "nowhere"), json=tmp_path / "x.json"))


def test_resume_with_other_sampler_settings_is_refused(tiny_split, tmp_path):
    out = tmp_path / "steps.json"
    run(EvalPoseConfig(set=str(tiny_split), max_objects=2, steps=4, json=out))
    report = json.loads(out.read_text())
    assert report["steps"] == 4 and report["model"] == "rfm" and report["num_objects"] == 2
    with pytest.raises(SystemExit, match="steps: 4 -> 10"):
        run(EvalPoseConfig(set=str(tiny_split), max_objects=2, steps=10, json=out))


def test_candidates_sweep_gets_its_columns_and_curve(tiny_split, tmp_path):
    out = tmp_path / "sweep.json"
    run(
        EvalPoseConfig(
            set=str(tiny_split),
            max_objects=3,
            num_candidates=4,
            candidates=(2, 4),
            steps=2,
            json=out,
        )
    )
    columns = json.loads(out.read_text())["columns"]
    # the first column already is the M=4 point, so the sweep adds only M=2
    assert [c["num_candidates"] for c in columns.values()] == [4, 2]
    assert all(c["num_objects"] == 3 for c in columns.values())
    first, second = columns.values()
    assert "vs_first" not in first
    for metric, d in second["vs_first"].items():
        assert d["diff"] == pytest.approx(second["mean"][metric] - first["mean"][metric])
        assert d["ci95"][0] <= d["diff"] <= d["ci95"][1]
    assert "stratified paired bootstrap" in out.with_suffix(".md").read_text()
    assert (tmp_path / "sweep_candidates.png").stat().st_size > 10_000


def test_fusion_ablation_adds_the_unranked_and_the_plain_mean_columns(tiny_split, tmp_path):
    out = tmp_path / "fusion.json"
    cfg = EvalPoseConfig(
        set=str(tiny_split),
        max_objects=2,
        num_candidates=6,
        steps=2,
        fusion_ablation=True,
        json=out,
    )
    run(cfg)
    columns = json.loads(out.read_text())["columns"]
    assert [c["fusion"] for c in columns.values()] == ["likelihood", "cluster", "mean"]
    with pytest.raises(SystemExit, match="learned first column"):
        run(EvalPoseConfig(set=str(tiny_split), method="icp", fusion_ablation=True, json=out))


def test_shipped_model_column_scores_unseen_objects_and_matches_its_records(tiny_split, tmp_path):
    out = tmp_path / "rfm.json"
    run(EvalPoseConfig(set=str(tiny_split), json=out))
    report = json.loads(out.read_text())
    records = [
        json.loads(line) for line in out.with_suffix(".records.jsonl").read_text().splitlines()
    ]
    assert report["num_objects"] == len(records) == 6
    # The shipped model on unseen instances: centimetre-accurate everywhere, and the mean is
    # the unweighted mean of the per-category means computed from the records themselves.
    assert max(r["translation_error_m"] for r in records) < 0.01
    assert report["mean"]["10deg5cm"] >= 80.0 and report["mean"]["iou50"] >= 80.0
    categories = sorted({r["category"] for r in records})

    def hit(r: dict) -> bool:
        return math.degrees(r["rotation_error_rad"]) <= 10 and r["translation_error_m"] <= 0.05

    per_category = [
        100.0
        * sum(hit(r) for r in records if r["category"] == c)
        / sum(r["category"] == c for r in records)
        for c in categories
    ]
    assert report["mean"]["10deg5cm"] == pytest.approx(sum(per_category) / len(categories))


def test_a_named_set_rendered_with_another_depth_model_is_stale():
    # The manifest fields only: no set is rendered (``_stale_because`` decides the re-render).
    from envs import datagen
    from envs.sensor import DEFAULT_SENSOR
    from flowgrasp.cli import load_config
    from flowgrasp.eval.eval_pose import _stale_because
    from flowgrasp.eval.object_set_renders import CONFIG_DIR

    noisy = load_config(datagen.DatagenConfig, CONFIG_DIR / "test_noisy.yaml")
    clean = load_config(datagen.DatagenConfig, CONFIG_DIR / "test_clean.yaml")
    assert noisy.depth_noise and noisy.sensor == DEFAULT_SENSOR
    families = datagen.families_fingerprint()
    # Written before manifests named their model: 'noisy' had the simple one, so it is
    # stale; a clean set had none, so it is not.
    old_noisy = {"families": families, "options": {"depth_noise": True}}
    old_clean = {"families": families, "options": {"depth_noise": False}}
    assert _stale_because(old_noisy, noisy) == "its depth sensor model is not the config's"
    assert _stale_because(old_clean, clean) is None
    current = json.loads(json.dumps(datagen.recorded_depth_model(noisy)))
    assert current["model"] == "stereo" and current["name"] == DEFAULT_SENSOR
    assert _stale_because({"families": families, "depth_model": current}, noisy) is None
    d415 = json.loads(json.dumps(datagen.recorded_depth_model(noisy.__class__(sensor="d415"))))
    assert _stale_because({"families": families, "depth_model": d415}, noisy) is not None
    assert _stale_because({"families": "other", "depth_model": current}, noisy) == (
        "the object families changed"
    )
