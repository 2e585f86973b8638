"""The main job end to end: `python envs/run_pick.py` on the shipped model."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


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


@pytest.mark.slow
def test_run_pick_clutter_prints_an_outcome_per_attempt(tmp_path):
    out = tmp_path / "pick.json"
    proc = _run_pick("--seed", "3", "--objects", "3", "--json", str(out))
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = [line for line in proc.stdout.splitlines() if line.startswith("pick ")]
    summary = re.search(r"picked (\d+) of (\d+) object\(s\) in (\d+) attempt", proc.stdout)
    assert summary, proc.stdout
    picked, placed, attempts = map(int, summary.groups())
    assert placed == 3
    assert len(lines) == attempts >= 1
    outcomes = {
        "SUCCESS",
        "NO_GRASP_FOUND",
        "IK_FAILED",
        "PATH_IN_COLLISION",
        "SLIPPED",
        "MISSED",
        "KNOCKED_OVER",
        "EMPTY_ESTIMATE",
        "OBJECT_UNREACHABLE",
    }
    for line in lines:
        assert any(f"| {o}" in line for o in outcomes), line
        assert "pose error" in line and "estimate" in line and "plan" in line
    assert picked == sum("| SUCCESS" in line for line in lines)
    assert out.is_file()


def test_run_pick_rejects_an_unknown_category():
    proc = _run_pick("--category", "teapot")
    assert proc.returncode == 2
    assert "unknown category 'teapot'" in proc.stderr
    assert "Traceback" not in proc.stderr
