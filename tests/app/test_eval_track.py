"""`flowgrasp eval-track`: both columns on the same instances, records that resume, settings
that are refused, and a summary that counts what the records hold."""

from __future__ import annotations

import json

import pytest

from flowgrasp.eval.eval_track import EvalTrackConfig, paired, run, summarise


def _frame(f, errors, ms=5.0):
    objects = [
        {"body": 1, "category": c, "rot_deg": r, "trans_cm": t, "restarted": False}
        for c, r, t in errors
    ]
    return {"frame": f, "ms": ms, "objects": objects, "missed": 0}


def test_the_summary_leaves_out_the_first_frame_and_counts_the_rest():
    record = {
        "seed": 0,
        "frames": [
            _frame(0, [("mug", 90.0, 9.0)], ms=50.0),
            _frame(1, [("mug", 4.0, 1.0), ("can", 6.0, 1.0)], ms=4.0),
            _frame(2, [("mug", 3.0, 3.0)], ms=6.0),
        ],
        "restarts": 1,
        "tracks_started": 2,
    }
    report = summarise([record])
    assert report["mean"]["count"] == 3
    assert report["mean"]["5deg2cm"] == pytest.approx(1 / 3)
    assert report["mean"]["10deg5cm"] == 1.0
    assert report["per_category"]["mug"]["count"] == 2
    assert report["median_frame_ms"] == 5.0 and report["fps"] == 200.0
    assert report["restarts"] == 1 and report["tracks_started"] == 2


@pytest.mark.slow
def test_sequences_are_recorded_resumed_and_other_settings_refused(tmp_path):
    out = tmp_path / "track.json"
    cfg = EvalTrackConfig(sequences=1, frames=5, scene="single", seed=3, json=out)
    assert run(cfg) == 0
    records_path = out.with_suffix(".records.jsonl")
    records = [json.loads(line) for line in records_path.read_text().splitlines()]
    assert [r["column"] for r in records] == ["per_frame", "per_frame_full", "track", "icp_track"]
    report = json.loads(out.read_text())["columns"]
    for name in ("per_frame", "per_frame_full", "track", "icp_track"):
        column = report[name]
        assert column["sequences"] == 1 and column["fps"] > 0
        # One object, scored where perception found it in frames 1-4 (frame 0 starts both
        # columns from noise and is left out).
        assert 1 <= column["mean"]["count"] <= 4
        assert column["mean"]["5deg2cm"] is not None
    assert report["track"]["tracks_started"] >= 1 and report["icp_track"]["tracks_started"] >= 1
    assert report["track"]["mean"]["count"] == report["per_frame"]["mean"]["count"]
    # The same instances are scored in both columns, frame by frame.
    bodies = [[o["body"] for o in fr["objects"]] for fr in records[0]["frames"]]
    for other in records[1:]:
        assert bodies == [[o["body"] for o in fr["objects"]] for fr in other["frames"]]
    # A column missing from a sequence's records is made again, and only it.
    records_path.write_text("\n".join(records_path.read_text().splitlines()[:3]) + "\n")
    assert run(cfg) == 0
    lines = records_path.read_text().splitlines()
    assert [json.loads(line)["column"] for line in lines] == [
        "per_frame",
        "per_frame_full",
        "track",
        "icp_track",
    ]
    # A rerun resumes (nothing added); other settings are refused.
    assert run(cfg) == 0
    assert len(records_path.read_text().splitlines()) == 4
    with pytest.raises(SystemExit, match="start"):
        run(EvalTrackConfig(sequences=1, frames=5, scene="single", seed=3, json=out, start=0.5))


def test_bad_options_raise():
    with pytest.raises(ValueError, match="--frames"):
        EvalTrackConfig(frames=0)
    with pytest.raises(ValueError, match="start must be in"):
        EvalTrackConfig(start=1.5)
    with pytest.raises(ValueError, match="learned estimator"):
        EvalTrackConfig(estimator="icp")
    with pytest.raises(ValueError, match="--rate"):
        EvalTrackConfig(rate=-1.0)


def test_the_paired_difference_is_over_the_same_sequences():
    def record(seed, rots):
        return {
            "seed": seed,
            "frames": [_frame(0, [])] + [_frame(1, [("can", r, 1.0) for r in rots])],
        }

    track = [record(0, [1.0, 2.0]), record(1, [1.0, 9.0])]
    per_frame = [record(0, [1.0, 8.0]), record(1, [7.0, 9.0])]
    out = paired(track, per_frame)
    # 3 of 4 within 5 deg against 1 of 4: +50 points.
    assert out["5deg2cm"]["diff"] == 50.0
    assert out["10deg5cm"]["diff"] == 0.0
    assert paired(track, per_frame[:1]) == {}


@pytest.mark.slow
def test_an_occluder_sequence_hides_objects_and_leaves_nothing_behind(tmp_path):
    from flowgrasp.eval import eval_track
    from flowgrasp.pipeline import Pipeline, PipelineConfig

    cfg = EvalTrackConfig(
        sequences=1, frames=8, kind="occluder", objects=3, seed=1, json=tmp_path / "o.json"
    )
    pipeline = Pipeline(PipelineConfig.of(cfg))
    made = eval_track.run_sequence(pipeline, cfg, 1)
    import pybullet as p

    client = pipeline.scene.client
    bodies = {
        p.getBodyUniqueId(k, physicsClientId=client)
        for k in range(p.getNumBodies(physicsClientId=client))
    }
    # The board is gone; the scene's objects and the robot and table stay.
    assert {o.body_id for o in pipeline.scene.objects} <= bodies
    scored = [len(fr["objects"]) for fr in made["per_frame"]["frames"]]
    # While the board passes (frames 2-6) it hides something in some frame.
    assert min(scored[2:7]) < max(scored[0], scored[-1]), scored
    pipeline.scene.close()
