"""eval-perception: segmentation, categories and poses of predicted vs oracle perception on
the same rendered frames, saved per frame and resumed only with the same settings."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

from flowgrasp.eval.eval_perception import EvalPerceptionConfig, perception_table, run, summarise

BASE = EvalPerceptionConfig(scene="clutter", frames=2, objects=4, seed=40, num_candidates=20)


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval_perception") / "clutter.json"
    assert run(replace(BASE, json=out)) == 0
    return out, json.loads(out.read_text())


def test_both_perceptions_are_scored_on_the_same_frames(report):
    _, rep = report
    assert rep["perception"] == ["predicted", "oracle"] and rep["frames"] == 2
    assert rep["seeds"] == {"range": "development", "first": 40, "last": 41}
    seg = rep["segmentation"]
    assert seg["recall"] >= 0.8 and seg["precision"] >= 0.8
    assert rep["categories"]["matched"] >= 0.8 * rep["objects_visible"]
    for metric in ("5deg2cm", "10deg5cm"):
        entry = rep["poses"][metric]
        assert set(entry) == {"predicted", "oracle", "predicted_minus_oracle"}
        # The oracle masks and categories of these objects are right: its poses mostly are.
        assert entry["oracle"]["rate"] >= 60.0
        diff = entry["predicted_minus_oracle"]
        assert diff["diff"] == pytest.approx(entry["predicted"]["rate"] - entry["oracle"]["rate"])
    table = perception_table(rep)
    assert "predicted minus oracle" in table and "precision / recall" in table
    # Both segmenters on the same frames; the predicted column's own is the crease one.
    by = rep["segmentation_by"]
    assert set(by) == {"colour", "creases", "boundary", "votes"}
    assert by["creases"]["precision"] == seg["precision"]
    assert by["creases"]["recall"] == seg["recall"]
    assert "segmenter colour" in table and by["colour"]["median_ms"] > 0


def test_on_the_realistic_camera_the_creases_hold_where_colour_links_break(tmp_path):
    out = tmp_path / "realistic.json"
    cfg = replace(BASE, json=out, frames=2, seed=60)  # the realistic camera, the creases
    assert run(cfg) == 0
    rep = json.loads(out.read_text())
    by = rep["segmentation_by"]
    assert by["creases"]["precision"] >= 0.75 and by["creases"]["recall"] >= 0.75, by
    assert by["colour"]["precision"] < 0.6, "the patterns should cut colour links apart"
    assert rep["segmentation"]["precision"] == by["creases"]["precision"]
    # Flat colours: the colour links hold again, and the records say which camera it was.
    flat = tmp_path / "ideal.json"
    assert run(replace(cfg, json=flat, camera="ideal", segmenter="colour")) == 0
    ideal = json.loads(flat.read_text())["segmentation_by"]
    assert ideal["colour"]["precision"] >= 0.9 and ideal["colour"]["recall"] >= 0.9, ideal
    stamp_ideal = json.loads(flat.with_suffix(".records.jsonl").read_text().splitlines()[0])
    assert "camera" not in stamp_ideal["fingerprint"]
    records = out.with_suffix(".records.jsonl").read_text().splitlines()
    stamp = json.loads(records[0])["fingerprint"]
    assert stamp["camera"] == "realistic" and stamp["segmenter"] == "creases"
    from flowgrasp.eval.fingerprint import boundary_sha256, centres_sha256

    assert stamp["boundary_sha256"] == boundary_sha256()  # every frame runs the networks
    assert stamp["centres_sha256"] == centres_sha256()


def test_records_are_saved_per_frame_and_resumed(report):
    out, _ = report
    records = out.with_suffix(".records.jsonl").read_text().splitlines()
    assert len(records) == 2
    # The same settings: nothing reruns, nothing is appended.
    assert run(replace(BASE, json=out)) == 0
    assert out.with_suffix(".records.jsonl").read_text().splitlines() == records


def test_a_rerun_with_other_settings_is_refused_naming_them(report):
    out, _ = report
    with pytest.raises(SystemExit, match="num_candidates: 20 -> 30"):
        run(replace(BASE, json=out, num_candidates=30))


def test_touching_frames_count_the_pairs_each_segmenter_merges(tmp_path):
    out = tmp_path / "touching.json"
    assert run(replace(BASE, json=out, scene="touching", frames=2, seed=100)) == 0
    rep = json.loads(out.read_text())
    pairs = rep["touching_pairs"]
    assert pairs["pairs"] >= 2 and rep["objects_visible"] >= 6
    for key in ("merged", "merged_colour", "merged_creases", "merged_boundary"):
        assert 0 <= pairs[key]["count"] <= pairs["pairs"]
    # The predicted column segments by creases: its merges are theirs, the difference none.
    assert pairs["merged"]["count"] == pairs["merged_creases"]["count"]
    same = pairs["merged_creases"]["minus_predicted"]
    assert same["diff"] == 0.0 and same["ci95"] == [0.0, 0.0]
    other = pairs["merged_colour"]["minus_predicted"]
    rate = pairs["merged_colour"]["rate"] - pairs["merged"]["rate"]
    assert other["diff"] == pytest.approx(rate) and other["ci95"][0] <= rate <= other["ci95"][1]
    assert "segmenter boundary minus predicted (paired 95%)" in perception_table(rep)
    assert "touching pairs merged, segmenter creases" in perception_table(rep)


def test_frames_recorded_before_a_grouping_existed_still_summarise(tmp_path):
    # Records resumed from before the 'boundary' grouping: it is left out of the summary
    # (reported on none of the frames), the others are summarised as before.
    out = tmp_path / "touching.json"
    assert run(replace(BASE, json=out, scene="touching", frames=2, seed=100)) == 0
    path = out.with_suffix(".records.jsonl")
    records = [json.loads(line) for line in path.read_text().splitlines()]
    del records[0]["segmentation_by"]["boundary"], records[0]["pairs"]["merged_boundary"]
    rep = summarise(records)
    assert "boundary" not in rep["segmentation_by"] and "creases" in rep["segmentation_by"]
    assert "merged_boundary" not in rep["touching_pairs"]
    assert rep["touching_pairs"]["merged_creases"]["count"] <= rep["touching_pairs"]["pairs"]


@pytest.mark.parametrize(
    "fields, message",
    [
        ({"frames": 0}, "at least 1"),
        ({"objects": 9}, "objects must be 2 to 8"),
        ({"scene": "heap"}, "unknown scene 'heap'"),
    ],
)
def test_bad_options_are_refused(fields, message):
    with pytest.raises(ValueError, match=message):
        EvalPerceptionConfig(**fields)
