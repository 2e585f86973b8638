"""`flowgrasp eval-place`: counts that add up, records that resume, settings that are refused."""

from __future__ import annotations

import json

import pytest

from flowgrasp.eval.eval_place import EvalPlaceConfig, run, summarise


def _record(seed, category, outcome):
    return {"seed": seed, "category": category, "place": {"outcome": outcome}}


def test_the_summary_counts_placed_of_episodes_and_of_held_picks():
    report = summarise(
        [
            _record(0, "can", "PLACED"),
            _record(1, "mug", "MISPLACED"),
            _record(2, "can", "NOT_PICKED"),
            _record(3, "bowl", "PLACED"),
        ]
    )
    assert report["placed"] == 2 and report["episodes"] == 4 and report["held_picks"] == 3
    assert report["place_rate"] == 50.0
    assert report["place_rate_given_held"] == pytest.approx(200 / 3)
    lo, hi = report["place_ci95"]
    assert lo < 50.0 < hi
    assert report["per_category"]["can"] == {"episodes": 2, "placed": 1, "rate": 50.0}
    assert report["outcomes"] == {"MISPLACED": 1, "NOT_PICKED": 1, "PLACED": 2}


@pytest.mark.slow
def test_episodes_are_recorded_resumed_and_other_settings_refused(tmp_path):
    out = tmp_path / "place.json"
    cfg = EvalPlaceConfig(episodes=2, seed=4, categories=("bowl", "bottle"), json=out)
    assert run(cfg) == 0
    records = out.with_suffix(".records.jsonl").read_text().splitlines()
    assert len(records) == 2
    first = [json.loads(line) for line in records]
    assert [r["category"] for r in first] == ["bowl", "bottle"]
    report = json.loads(out.read_text())["columns"]["robust"]
    assert report["episodes"] == 2
    assert report["placed"] == sum(r["place"]["outcome"] == "PLACED" for r in first)
    # A rerun resumes: nothing runs again, the same records summarise the same.
    assert run(cfg) == 0
    assert out.with_suffix(".records.jsonl").read_text().splitlines() == records
    with pytest.raises(SystemExit, match="other settings"):
        run(
            EvalPlaceConfig(
                episodes=2, seed=4, categories=("bowl", "bottle"), any_yaw=True, json=out
            )
        )


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"episodes": 0}, "at least 1"),
        ({"compare": ("robust",)}, "distinct planners"),
        ({"compare": ("teleport",)}, "teleport"),
        ({"categories": ("teapot",)}, "teapot"),
    ],
)
def test_bad_options_are_one_clear_error(options, message):
    with pytest.raises(ValueError, match=message):
        EvalPlaceConfig(**options)
