"""The soak: episodes over every kind, a worker killed mid-run, nothing lost or doubled."""

from __future__ import annotations

import json

import pytest

from flowgrasp.eval.soak import SoakConfig, episode_plan, run


def test_the_plan_cycles_the_kinds_by_the_mix_and_the_clutter_sizes():
    cfg = SoakConfig(kinds=("single", "clutter"), mix=(3, 1), clutter_objects=(2, 3, 4))
    plans = [episode_plan(cfg, k) for k in range(12)]
    assert [p[0] for p in plans] == ["single"] * 3 + ["clutter"] + ["single"] * 3 + ["clutter"] + [
        "single"
    ] * 3 + ["clutter"]
    assert [p[1] for p in plans if p[0] == "clutter"] == [2, 3, 4]
    assert all(p[1] == 1 and p[2] is not None for p in plans if p[0] == "single")
    # Packed and pile scenes take their own object counts.
    every = SoakConfig(pile_objects=(5, 7))
    kinds = [episode_plan(every, k) for k in range(12)]
    assert {p[0] for p in kinds} == {"single", "clutter", "packed", "pile"}
    assert [p[1] for p in kinds if p[0] == "pile"] == [5, 7]


def test_bad_options_are_refused(tmp_path):
    with pytest.raises(SystemExit, match="--kinds"):
        run(SoakConfig(kinds=("single", "heap"), mix=(1, 1), json=tmp_path / "s.json"))
    with pytest.raises(SystemExit, match="--mix"):
        run(SoakConfig(mix=(1,), json=tmp_path / "s.json"))
    with pytest.raises(SystemExit, match="--pile-objects"):
        run(SoakConfig(pile_objects=(9,), json=tmp_path / "s.json"))


@pytest.mark.slow
def test_a_soak_with_a_killed_worker_loses_nothing(tmp_path, capfd):
    out = tmp_path / "soak.json"
    cfg = SoakConfig(
        episodes=6,
        kinds=("single", "clutter"),
        mix=(1, 1),
        clutter_objects=(2,),
        workers=2,
        kill_workers=1,
        json=out,
    )
    assert run(cfg) == 0
    summary = json.loads(out.read_text())
    assert summary["crashes"] == 0 and summary["workers_killed"] == 1
    assert summary["worker_deaths"] == 1 and summary["episodes_rerun"] == 1
    assert summary["episodes"] == 6 and summary["missing"] == [] and summary["duplicated"] == []
    assert set(summary["per_kind"]) == {"single", "clutter"}
    records = [
        json.loads(line) for line in out.with_suffix(".records.jsonl").read_text().splitlines()
    ]
    assert sorted(r["seed"] for r in records) == list(range(cfg.seed, cfg.seed + 6))
    assert "killed by SIGKILL" in capfd.readouterr().err
    # Resuming finds everything done: no episode is run again.
    assert run(cfg) == 0
    assert json.loads(out.read_text())["episodes_run"] == 0
