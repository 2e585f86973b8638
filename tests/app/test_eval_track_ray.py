"""``flowgrasp eval-track --backend ray`` on a local 2-CPU Ray instance: a sequence a task
on two actors that keep their pipelines, the same records and summary as the one-process
run (frame times apart)."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

ray = pytest.importorskip("ray")

from flowgrasp.eval.eval_track import EvalTrackConfig, run  # noqa: E402


def _records(path) -> list[dict]:
    """The records by column and seed, the frames' times left out."""
    records = [json.loads(line) for line in path.read_text().splitlines()]
    for record in records:
        for frame in record["frames"]:
            frame.pop("ms")
    return sorted(records, key=lambda r: (r["column"], r["seed"]))


def _summary(path) -> dict:
    columns = json.loads(path.read_text())["columns"]
    drop = ("fps", "median_frame_ms")
    return {n: {k: v for k, v in c.items() if k not in drop} for n, c in columns.items()}


@pytest.mark.slow
def test_ray_and_local_backends_give_identical_records(tmp_path, ray_cluster):
    cfg = EvalTrackConfig(sequences=2, frames=3, scene="single", seed=3)
    assert run(replace(cfg, json=tmp_path / "local.json")) == 0
    assert run(replace(cfg, backend="ray", workers=2, json=tmp_path / "ray.json")) == 0
    local = _records(tmp_path / "local.records.jsonl")
    assert len(local) == 8 and local == _records(tmp_path / "ray.records.jsonl")
    assert _summary(tmp_path / "local.json") == _summary(tmp_path / "ray.json")


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"workers": 2}, "--workers counts Ray actors; it needs --backend ray"),
        ({"backend": "ray", "workers": 0}, "--workers must be at least 1"),
    ],
)
def test_backend_options_that_cannot_run_are_one_clear_error(options, message):
    with pytest.raises(ValueError, match=message):
        EvalTrackConfig(**options)
