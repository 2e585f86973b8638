"""The grasp evaluation: oracle picks that hold, counts that add up, paired columns,
resumption that loses nothing."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from flowgrasp.eval.eval_grasp import EvalGraspConfig, _error_check, grasp_table, run, summarise
from flowgrasp.eval.reports import write_grasp_plot, write_plots_or_warn
from flowgrasp.eval.stats import wilson

ROOT = Path(__file__).resolve().parents[2]


def test_wilson_interval_brackets_the_rate():
    lo, hi = wilson(9, 10)
    assert lo < 90.0 < hi <= 100.0
    assert wilson(0, 10)[0] == 0.0
    assert wilson(10, 10)[1] == pytest.approx(100.0)
    # the known value for 8/10: [49.0, 94.3]
    assert wilson(8, 10) == pytest.approx((49.0, 94.3), abs=0.1)


def test_summary_counts_add_up():
    attempts = [
        {"episode_seed": 0, "attempt": 0, "category": "mug", "outcome": "SUCCESS", "reason": ""},
        {"episode_seed": 0, "attempt": 1, "category": "can", "outcome": "SLIPPED", "reason": "x"},
        {"episode_seed": 1, "attempt": 0, "category": "can", "outcome": "SUCCESS", "reason": ""},
    ]
    episodes = [
        {"episode": 0, "seed": 0, "placed": 3, "attempts": attempts[:2]},
        {"episode": 1, "seed": 1, "placed": 2, "attempts": attempts[2:]},
    ]
    report = summarise(
        episodes, scene="clutter", planner="robust", estimator="rfm", perception="predicted"
    )
    assert report["attempts"] == 3 == sum(report["outcomes"].values())
    assert report["success_rate"] == pytest.approx(200 / 3)
    assert report["declutter_rate"] == pytest.approx(40.0)
    assert report["failures"] == {"SLIPPED": 1}
    assert report["per_category"]["can"]["attempts"] == 2
    assert report["seeds"] == {"range": "development", "first": 0, "last": 1}


def test_gsr_leaves_refusals_out_and_dr_counts_per_category():
    def attempt(seed, k, category, outcome):
        return {
            "episode_seed": seed,
            "attempt": k,
            "category": category,
            "outcome": outcome,
            "reason": "",
        }

    rounds = [
        {
            "episode": 0,
            "seed": 0,
            "placed": 5,
            "placed_categories": ["mug", "mug", "can", "box", "bowl"],
            "attempts": [
                attempt(0, 0, "mug", "SUCCESS"),
                attempt(0, 1, "can", "SLIPPED"),
                attempt(0, 2, "mug", "SUCCESS"),
                attempt(0, 3, "box", "NOT_GRASPABLE_AS_PLACED"),
            ],
        },
        {
            "episode": 1,
            "seed": 1,
            "placed": 5,
            "placed_categories": ["can"] * 5,
            "attempts": [attempt(1, k, "can", "SUCCESS") for k in range(5)],
        },
    ]
    report = summarise(
        rounds, scene="pile", planner="robust", estimator="rfm", perception="predicted"
    )
    assert report["attempts"] == 9 and report["executed"] == 8 and report["refusals"] == 1
    assert report["grasp_success_rate"] == pytest.approx(100 * 7 / 8)
    assert report["success_rate"] == pytest.approx(100 * 7 / 9)
    assert report["declutter_rate"] == pytest.approx(70.0)
    can, box, bowl = (report["per_category"][c] for c in ("can", "box", "bowl"))
    assert can["placed"] == 6 and can["declutter_rate"] == pytest.approx(100 * 5 / 6)
    assert can["grasp_success_rate"] == pytest.approx(100 * 5 / 6)
    # Refused before anything moved: no grasp attempt, but the box stays on the table.
    assert box["executed"] == 0 and box["declutter_rate"] == 0.0
    assert bowl["attempts"] == 0 and bowl["placed"] == 1  # never tried, still counted
    assert report["failures"] == {"SLIPPED": 1, "NOT_GRASPABLE_AS_PLACED": 1}


def test_the_plot_draws_categories_at_every_rate(tmp_path):
    # The clutter evaluation of seeds 0-19 crashed on its plot after its work was done: a
    # category at 6 of 6 (and another at 0 of 11) sat outside its own rounded interval.
    def attempt(k, category, outcome):
        return {
            "episode_seed": 0,
            "attempt": k,
            "category": category,
            "outcome": outcome,
            "reason": "",
        }

    attempts = [attempt(k, "mug", "SUCCESS") for k in range(6)]
    attempts += [attempt(6 + k, "box", "SLIPPED") for k in range(11)]
    rounds = [
        {
            "episode": 0,
            "seed": 0,
            "placed": 17,
            "attempts": attempts,
            "placed_categories": ["mug"] * 6 + ["box"] * 11,
        }
    ]
    report = summarise(
        rounds, scene="clutter", planner="robust", estimator="rfm", perception="predicted"
    )
    path = write_grasp_plot({"robust:rfm:predicted": report}, tmp_path / "g.png")
    assert path.stat().st_size > 0


def test_a_plot_that_fails_is_a_warning_not_a_failure(capsys):
    def broken() -> None:
        raise ValueError("'yerr' must not contain negative values")

    assert not write_plots_or_warn(broken, "plot g.png")
    err = capsys.readouterr().err
    assert "warning: the plot g.png could not be drawn" in err and "yerr" in err
    assert write_plots_or_warn(lambda: None, "plot g.png")


def test_a_column_of_error_records_is_no_result(capsys):
    def report(errors: int, episodes: int = 3) -> dict:
        return {
            "episodes": episodes,
            "errors": [{"seed": s, "error": "boom"} for s in range(errors)],
        }

    assert _error_check({"a": report(0), "b": report(1)}) == 0
    assert "warning: 1 of 3 episodes of column b ended in ERROR (seed 0: boom)" in (
        capsys.readouterr().err
    )
    assert _error_check({"a": report(0), "b": report(3)}) == 1
    assert "every episode of column b ended in ERROR" in capsys.readouterr().err


@pytest.mark.slow
def test_a_clutter_evaluation_runs_to_its_end(tmp_path):
    out = tmp_path / "clutter.json"
    rc = run(EvalGraspConfig(scene="clutter", objects=2, episodes=1, workers=1, json=out))
    assert rc == 0
    assert out.with_suffix(".png").stat().st_size > 0
    assert json.loads(out.read_text())["scene"] == "clutter"


@pytest.mark.slow
def test_a_pile_round_follows_the_protocol(tmp_path):
    out = tmp_path / "pile.json"
    run(
        EvalGraspConfig(
            scene="pile",
            planner="oracle",
            estimator="oracle",
            perception="oracle",
            objects=5,
            episodes=2,
            workers=1,
            json=out,
        )
    )
    report = json.loads(out.read_text())
    records = [
        json.loads(line) for line in out.with_suffix(".records.jsonl").read_text().splitlines()
    ]
    assert report["scene"] == "pile" and report["episodes"] == 2
    for r in records:
        assert 1 <= r["placed"] <= 5 and len(r["placed_categories"]) == r["placed"]
        outcomes = [a["outcome"] for a in r["attempts"]]
        successes = outcomes.count("SUCCESS")
        assert successes <= r["placed"]
        # A round ends only at a clear table, a refusal or two failed grasps in a row.
        refusals = {
            "NO_GRASP_FOUND",
            "IK_FAILED",
            "PATH_IN_COLLISION",
            "EMPTY_ESTIMATE",
            "OBJECT_UNREACHABLE",
            "UNKNOWN_OBJECT",
            "NOT_GRASPABLE_AS_PLACED",
        }
        for o in outcomes[:-1]:
            assert o not in refusals
        knocked = sum(len(a["knocked_off"]) for a in r["attempts"])
        last = outcomes[-1]
        ended_clear = successes + knocked >= r["placed"]
        two_failed = len(outcomes) >= 2 and "SUCCESS" not in outcomes[-2:]
        assert ended_clear or last in refusals or two_failed, outcomes
    table = out.with_suffix(".md").read_text()
    assert "| GSR (%) |" in table and "| DR (%) |" in table


@pytest.mark.slow
def test_oracle_episodes_succeed_and_columns_are_paired(tmp_path):
    out = tmp_path / "single.json"
    run(
        EvalGraspConfig(
            scene="single",
            planner="oracle",
            estimator="oracle",
            perception="oracle",
            compare=("random:oracle:oracle",),
            episodes=5,
            workers=2,
            json=out,
        )
    )
    reports = json.loads(out.read_text())["columns"]
    oracle, random_ = reports["oracle:oracle:oracle"], reports["random:oracle:oracle"]
    # True poses and the oracle planner on these fixed seeds: every pick holds.
    assert oracle["successes"] == oracle["attempts"] == 5, oracle["outcomes"]
    assert set(oracle["per_category"]) == {"mug", "bowl", "bottle", "can", "box"}
    assert oracle["seeds"] == {"range": "development", "first": 0, "last": 4}
    for report in (oracle, random_):
        assert report["attempts"] == sum(report["outcomes"].values()) == 5
        assert report["successes"] == report["outcomes"].get("SUCCESS", 0)
        assert sum(c["successes"] for c in report["per_category"].values()) == report["successes"]
        lo, hi = report["success_ci95"]
        assert lo <= report["success_rate"] <= hi
    # The paired difference is over the same five seeds and matches the two rates.
    paired = random_["vs_first"]["success_rate"]
    assert paired["episodes"] == 5
    assert paired["diff"] == pytest.approx(random_["success_rate"] - oracle["success_rate"])
    assert paired["ci95"][0] <= paired["diff"] <= paired["ci95"][1] <= 0.0
    table = out.with_suffix(".md").read_text()
    assert "development 0-4" in table and "minus first (paired 95%)" in table
    assert out.with_suffix(".png").is_file()


@pytest.mark.slow
def test_killed_evaluation_resumes_to_the_same_result(tmp_path):
    args = [
        "-m",
        "flowgrasp.cli",
        "eval-grasp",
        "--scene",
        "single",
        "--planner",
        "oracle",
        "--estimator",
        "oracle",
        "--perception",
        "oracle",
        "--episodes",
        "4",
        "--workers",
        "1",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    full = tmp_path / "full.json"
    subprocess.run(
        [sys.executable, *args, "--json", str(full)],
        cwd=ROOT,
        env=env,
        check=True,
        capture_output=True,
        timeout=900,
    )
    part = tmp_path / "part.json"
    records = part.with_suffix(".records.jsonl")
    proc = subprocess.Popen(
        [sys.executable, *args, "--json", str(part)],
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    deadline = time.time() + 600
    while time.time() < deadline and proc.poll() is None:
        if records.is_file() and len(records.read_text().splitlines()) >= 1:
            break
        time.sleep(0.5)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done_before = len(records.read_text().splitlines())
    assert 1 <= done_before < 4, "the run should have been killed midway"
    subprocess.run(
        [sys.executable, *args, "--json", str(part)],
        cwd=ROOT,
        env=env,
        check=True,
        capture_output=True,
        timeout=900,
    )
    a, b = json.loads(full.read_text()), json.loads(part.read_text())
    for report in (a, b):  # wall times differ between runs; everything else must not
        report.pop("timing_ms")
    assert a == b


def test_a_column_may_segment_with_its_own_segmenter():
    from flowgrasp.eval.eval_grasp import _columns, _name, _pipeline_config

    cfg = EvalGraspConfig(
        compare=(
            "robust:rfm:predicted:boundary",
            "robust:rfm:oracle",
            "mean:rfm:predicted:creases",  # the run's own segmenter: the plain column
        )
    )
    cols = _columns(cfg)
    assert [_name(c) for c in cols] == [
        "robust:rfm:predicted",
        "robust:rfm:predicted:boundary",
        "robust:rfm:oracle",
        "mean:rfm:predicted",
    ]
    assert [_pipeline_config(cfg, c).segmenter for c in cols] == [
        "creases",
        "boundary",
        "creases",
        "creases",
    ]
    # Same pipeline twice is refused, however it is spelled.
    with pytest.raises(ValueError, match="columns must be distinct"):
        EvalGraspConfig(compare=("robust:rfm:predicted:creases",))


def test_a_column_may_take_its_own_pre_grasp():
    from flowgrasp.eval.eval_grasp import _columns, _name, _pipeline_config, column_fingerprint

    cfg = EvalGraspConfig(
        categories=("box",),
        compare=("robust:rfm+slide", "mean:rfm", "robust+antipodal:rfm+slide"),
    )
    cols = _columns(cfg)
    assert [_name(c) for c in cols] == [
        "robust:rfm:predicted",
        "robust:rfm:predicted+slide",
        "mean:rfm:predicted",
        "robust+antipodal:rfm:predicted+slide",
    ]
    pre = [_pipeline_config(cfg, c).pre_grasp for c in cols]
    assert pre == ["none", "slide", "none", "slide"]
    prints = [column_fingerprint(cfg, c, "sha") for c in cols[:2]]
    assert prints[0] != prints[1], "the pre-grasp decides the records"
    with pytest.raises(ValueError, match="a column's pre-grasp is one of none|slide"):
        EvalGraspConfig(compare=("robust:rfm+tip",))


def test_a_refusal_after_a_slide_has_its_own_failure_row():
    # A box slid to the edge and then found no grasp moved before it was refused: it was
    # tried (counted in GSR) and its row says so, apart from boxes refused as they lay.
    def attempt(k, outcome, slides=0):
        return {
            "episode_seed": k,
            "attempt": 0,
            "category": "box",
            "outcome": outcome,
            "reason": "",
            "slides": slides,
        }

    episodes = [
        {"episode": k, "seed": k, "placed": 1, "attempts": [a]}
        for k, a in enumerate(
            [
                attempt(0, "NOT_GRASPABLE_AS_PLACED"),
                attempt(1, "NO_GRASP_FOUND", slides=2),
                attempt(2, "SUCCESS", slides=1),
            ]
        )
    ]
    report = summarise(
        episodes, scene="single", planner="robust", estimator="rfm", perception="predicted"
    )
    assert report["failures"] == {
        "NOT_GRASPABLE_AS_PLACED": 1,
        "NO_GRASP_FOUND after a slide": 1,
    }
    assert report["executed"] == 2 and report["refusals"] == 1
    table = grasp_table({"robust:rfm:predicted": report}, scene="single")
    assert "| failures: NO_GRASP_FOUND after a slide | 1 |" in table
