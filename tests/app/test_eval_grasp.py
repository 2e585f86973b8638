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

from flowgrasp.eval_grasp import EvalGraspConfig, run, summarise
from flowgrasp.stats import wilson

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
