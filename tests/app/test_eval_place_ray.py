"""``flowgrasp eval-place --backend ray`` on a local 2-CPU Ray instance: the same records
and summary as the one-process run (wall times apart), an episode at a time on two actors
that keep their pipelines, and a resumed run that plays only the missing episodes."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

ray = pytest.importorskip("ray")

from flowgrasp.eval.eval_place import EvalPlaceConfig, run  # noqa: E402


def _records(path) -> list[dict]:
    """The records by column and seed, the pick's wall times left out."""
    records = [json.loads(line) for line in path.read_text().splitlines()]
    for record in records:
        record["pick"].pop("timing_ms")
    return sorted(records, key=lambda r: (r["column"], r["seed"]))


@pytest.mark.slow
def test_ray_and_local_backends_give_identical_records(tmp_path, ray_cluster):
    cfg = EvalPlaceConfig(
        episodes=3, seed=100, categories=("bowl", "cup"), compare=("mean",), num_candidates=20
    )
    assert run(replace(cfg, json=tmp_path / "local.json")) == 0
    on_ray = replace(cfg, backend="ray", workers=2, json=tmp_path / "ray.json")
    assert run(on_ray) == 0
    local = _records(tmp_path / "local.records.jsonl")
    assert len(local) == 6 and local == _records(tmp_path / "ray.records.jsonl")
    summary = json.loads((tmp_path / "local.json").read_text())
    assert summary == json.loads((tmp_path / "ray.json").read_text())
    # Resume: with two records gone, a rerun plays just those episodes again.
    path = tmp_path / "ray.records.jsonl"
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines[:4]) + "\n")
    assert run(on_ray) == 0
    assert _records(path) == local


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"workers": 2}, "--workers counts Ray actors; it needs --backend ray"),
        ({"backend": "ray", "workers": 0}, "--workers must be at least 1"),
        ({"ray_address": "auto"}, "--ray-address names a Ray cluster; it needs --backend ray"),
    ],
)
def test_backend_options_that_cannot_run_are_one_clear_error(options, message):
    with pytest.raises(ValueError, match=message):
        EvalPlaceConfig(**options)
