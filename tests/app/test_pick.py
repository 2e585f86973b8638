"""The main job end to end: `python envs/run_pick.py`, on true poses and on the shipped model.

Seeds are fixed development seeds (see ``envs.heldout``); the simulation and the estimator
are seeded, so each run repeats exactly and the bounds below leave a wide margin over what
these seeds reach (shipped model: about 1 deg and 0.1-0.4 cm)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
LINE = re.compile(
    r"pick (\d+): (\w+) ([\d.]+)(?:, truly (\w+))?\s+pose error ([\d.]+) deg, ([\d.]+) cm "
    r"\| grasp (.+?) \| (\w+)"
)
SUMMARY = re.compile(r"picked (\d+) of (\d+) object\(s\) in (\d+) attempt")


def _run_pick(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "2"}
    return subprocess.run(
        [sys.executable, str(ROOT / "envs" / "run_pick.py"), *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )


def _picks(tmp_path: Path, *args: str) -> tuple[list[dict], tuple[int, int, int], dict]:
    """Runs a pick; (printed picks, (picked, placed, attempts), the JSON it wrote). Every
    printed line must agree with the JSON record of the same attempt."""
    out = tmp_path / "pick.json"
    proc = _run_pick(*args, "--json", str(out))
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = [line for line in proc.stdout.splitlines() if line.startswith("pick ")]
    printed = []
    for line in lines:
        match = LINE.match(line)
        assert match, line
        index, category, confidence, truly, rot, trans, grasp, outcome = match.groups()
        printed.append(
            {
                "index": int(index),
                "category": category,
                "confidence": float(confidence),
                "truly": truly,
                "rot_deg": float(rot),
                "trans_cm": float(trans),
                "grasp": grasp,
                "outcome": outcome,
            }
        )
    summary = SUMMARY.search(proc.stdout)
    assert summary, proc.stdout
    counts = tuple(map(int, summary.groups()))
    record = json.loads(out.read_text())
    assert len(record["attempts"]) == len(printed) == counts[2]
    for shown, attempt in zip(printed, record["attempts"]):
        assert shown["index"] == attempt["attempt"] + 1
        assert shown["category"] == attempt["predicted_category"]
        assert shown["confidence"] == pytest.approx(attempt["category_confidence"], abs=0.0051)
        assert shown["truly"] == (
            None if shown["category"] == attempt["category"] else attempt["category"]
        )
        assert shown["outcome"] == attempt["outcome"]
        assert shown["rot_deg"] == pytest.approx(attempt["rot_err_deg"], abs=0.051)
        assert shown["trans_cm"] == pytest.approx(attempt["trans_err_cm"], abs=0.0051)
    assert counts[0] == sum(p["outcome"] == "SUCCESS" for p in printed)
    assert counts[1] == record["placed"]
    return printed, counts, record


def test_oracle_pick_succeeds_with_zero_pose_error(tmp_path):
    printed, counts, record = _picks(
        tmp_path, "--seed", "2", "--estimator", "oracle", "--perception", "oracle"
    )
    assert counts == (1, 1, 1)
    (pick,) = printed
    assert pick["outcome"] == "SUCCESS"
    assert pick["rot_deg"] == 0.0 and pick["trans_cm"] == 0.0
    attempt = record["attempts"][0]
    assert attempt["rot_err_deg"] < 1e-3 and attempt["trans_err_cm"] < 1e-6
    assert attempt["robustness"] == pytest.approx(1.0)


def test_shipped_model_pick_succeeds_with_a_small_pose_error(tmp_path):
    # Seed 29 is a box with three distinct sides: a discrete symmetry, so a wrong symmetry
    # handling shows as ~90 deg.
    printed, counts, _ = _picks(tmp_path, "--seed", "29")
    assert counts == (1, 1, 1)
    (pick,) = printed
    assert pick["category"] == "box" and pick["outcome"] == "SUCCESS"
    assert pick["rot_deg"] < 5.0 and pick["trans_cm"] < 1.0, pick


@pytest.mark.slow
def test_run_pick_clears_a_seeded_clutter(tmp_path):
    printed, counts, _ = _picks(tmp_path, "--seed", "3", "--objects", "3")
    assert counts == (3, 3, 3), printed
    # The printed category is the head's, and a wrong one names the truth beside it: the
    # head is right on about 90% of the objects of the realistic camera's clutter (the
    # README's perception table), so one of the three may carry another category (the mug,
    # seen from where its handle is hidden, a cup; the printed can, a bottle).
    truth = sorted(p["truly"] or p["category"] for p in printed)
    assert truth in (["box", "can", "mug"], ["box", "can", "cup"]), printed
    assert sum(p["truly"] is not None for p in printed) <= 1, printed
    for pick in printed:
        if pick["truly"] is None:
            assert pick["rot_deg"] < 10.0 and pick["trans_cm"] < 2.0, pick


def test_run_pick_rejects_an_unknown_category():
    proc = _run_pick("--category", "teapot")
    assert proc.returncode == 2
    assert "unknown category 'teapot'" in proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.slow
def test_run_pick_task_place_sets_an_object_down(tmp_path):
    # The main job's script runs the place task too: the same seed as flowgrasp place's test.
    out = tmp_path / "place.json"
    proc = _run_pick("--task", "place", "--seed", "9", "--json", str(out))
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(out.read_text())
    assert result["pick"]["outcome"] == "SUCCESS" and result["place"]["outcome"] == "PLACED"
    bad = _run_pick("--task", "stack")
    assert bad.returncode != 0 and "--task must be one of pick, place" in bad.stderr
