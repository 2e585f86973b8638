"""The Ray backend (``flowgrasp.eval.ray_pool``) on a local 2-CPU Ray instance: an actor
that dies turned into a rerun, then an error result."""

from __future__ import annotations

import os
import sys

import pytest

ray = pytest.importorskip("ray")

from flowgrasp.eval.ray_pool import RayPool  # noqa: E402


@pytest.fixture(scope="module")
def cluster():
    """A local Ray instance of two CPUs (two actors) for this module's tests."""
    # Ray sends this module's job functions by value: the actors cannot import tests/.
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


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
