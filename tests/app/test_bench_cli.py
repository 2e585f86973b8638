"""`flowgrasp bench` end to end: every row is reported, in the JSON and in the table, with
what its timed call produced (timings themselves are never asserted: the machine is shared)."""

from __future__ import annotations

import json

import pytest

from flowgrasp.bench import BenchConfig, run


@pytest.mark.slow
def test_bench_reports_every_row_with_what_it_timed(tmp_path):
    out = tmp_path / "bench.json"
    assert run(BenchConfig(repeats=1, scenes=3, json=out)) == 0
    result = json.loads(out.read_text())
    single = result["estimator"]["single_output"]
    assert list(single) == ["10", "30", "50", "100"]
    assert all(single[m]["samples"] == [int(m)] for m in single)
    assert result["estimator"]["batch_output"]["samples"] == [50] * 5
    assert list(result["likelihood_50_ms"]) == ["none", "hutchinson", "exact"]
    finite = {m: o["finite_likelihoods"] for m, o in result["likelihood_50_output"].items()}
    assert finite == {"none": False, "hutchinson": True, "exact": True}
    # The first scene only warms up; each timed plan found a grasp on these seeds, so the
    # plan time is that of a full plan (a failure returns early).
    assert result["pipeline"]["scenes"] == 2 and result["pipeline"]["planned"] == 2
    # The frame rows time the predicted perception of 5-object scenes: it found them.
    frame = result["frame_perception"]
    assert frame["frames"] == 2 and frame["instances_found_median"] >= 4
    stages = ("segment", "classify", "estimate")
    assert frame["perceive_ms"] >= max(frame[f"{s}_ms"] for s in stages)
    from perception.frames.segmentation import GROUPINGS

    assert list(frame["segment_by_grouping_ms"]) == list(GROUPINGS)
    assert all(ms > 0.0 for ms in frame["segment_by_grouping_ms"].values())
    # The planner's stages: one median per stage, over the plans that found a grasp.
    from flowgrasp.bench import PLAN_STAGES

    assert list(result["pipeline"]["plan_stages_ms"]) == list(PLAN_STAGES)
    assert sum(result["pipeline"]["plan_stages_ms"].values()) > 0.0
    # Side by side on the same scenes: the planner and its iterative-IK predecessor, one
    # object and a 5-object scene, each planning what the other plans.
    previous = result["pipeline_iterative"]
    assert previous["planner"] == "robust@iterative" and previous["scenes"] == 2
    assert previous["planned"] == result["pipeline"]["planned"]
    for scene in (result["scene"], result["scene_iterative"]):
        assert scene["scenes"] == 2 and scene["objects_plannable_median"] >= 3
        assert 1 <= scene["objects_planned_median"] <= scene["objects_plannable_median"]
        assert scene["perceive_plus_plan_ms"] > scene["plan_per_object_ms"] > 0.0
    iterative = result["scene_iterative"]  # plans every object
    assert iterative["objects_planned_median"] == iterative["objects_plannable_median"]
    rows = [line for line in out.with_suffix(".md").read_text().splitlines() if line[:2] == "| "]
    # Tracking one and five objects, each call carrying its objects' tracks.
    tracking = result["tracking"]
    for count in ("1", "5"):
        row = tracking[count]
        assert len(row["track_samples"]) == int(count)
        assert row["track_ms"] > 0.0 and row["per_frame_ms"] > 0.0 and row["default_ms"] > 0.0
    assert len(rows) == 1 + 4 + 1 + 3 + 2 + 4 + len(GROUPINGS) + 2 + len(PLAN_STAGES) + 4
    assert sum("@iterative" in row for row in rows) == 4
