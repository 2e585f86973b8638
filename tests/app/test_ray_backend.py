"""The Ray backend (``flowgrasp.eval.ray_pool``) on a local 2-CPU Ray instance: the same
records as the local process pool for the same seeds, resumption that reruns nothing, and
an actor that dies turned into a rerun, then an error result."""

from __future__ import annotations

import json
import os
import sys
from dataclasses import replace

import pytest

ray = pytest.importorskip("ray")

from flowgrasp.eval.eval_grasp import EvalGraspConfig, run  # noqa: E402
from flowgrasp.eval.ray_pool import RayPool  # noqa: E402


@pytest.fixture(scope="module")
def cluster():
    """A local Ray instance of two CPUs (two actors) for this module's tests."""
    # Ray sends this module's job functions by value: the actors cannot import tests/.
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def _records(path) -> list[dict]:
    """The records file's episodes by seed, wall times left out (they differ run to run)."""
    records = [json.loads(line) for line in path.read_text().splitlines()]
    for record in records:
        for attempt in record["attempts"]:
            attempt.pop("timing_ms")
    return sorted(records, key=lambda r: (r["column"], r["seed"]))


@pytest.mark.slow
def test_ray_and_local_backends_give_identical_records(tmp_path, cluster):
    cfg = EvalGraspConfig(
        scene="single",
        planner="oracle",
        estimator="oracle",
        perception="oracle",
        episodes=3,
    )
    # One local worker against two actors: the records depend on the seeds alone, not on
    # the backend, the worker count or which worker ran which episode.
    assert run(replace(cfg, workers=1, json=tmp_path / "local.json")) == 0
    on_ray = replace(cfg, workers=2, backend="ray", json=tmp_path / "ray.json")
    assert run(on_ray) == 0
    local = _records(tmp_path / "local.records.jsonl")
    assert len(local) == 3 and local == _records(tmp_path / "ray.records.jsonl")
    # A rerun resumes: nothing is run again, nothing added.
    lines = (tmp_path / "ray.records.jsonl").read_text()
    assert run(on_ray) == 0
    assert (tmp_path / "ray.records.jsonl").read_text() == lines


def _job(n: int) -> int:
    """Doubles ``n``; raises for 0 and kills its actor's process for a negative ``n``."""
    if n < 0:
        os._exit(3)
    if n == 0:
        raise ValueError("zero")
    return 2 * n


def test_an_actor_that_dies_is_rerun_then_given_up_as_an_error(cluster, capsys):
    with RayPool(_job, workers=2, describe=lambda n: f"n={n}") as pool:
        results = {r.index: r for r in pool.imap([3, -1, 0, 5])}
    assert {i: r.value for i, r in results.items() if r.ok} == {0: 6, 3: 10}
    assert results[2].error == "ValueError: zero"
    assert results[1].error.startswith("WorkerDied: its actor died 2 times")
    assert pool.deaths == [1, 1] and pool.reruns == 1
    err = capsys.readouterr().err
    assert err.count("ray actor died while running job 1 (n=-1)") == 2, err
    assert "running it again on a fresh actor" in err and "giving it up as an error" in err
