"""The worker pool: a worker that dies is reported, its job rerun, and nothing is lost."""

from __future__ import annotations

import io
import os
import signal
from pathlib import Path

import pytest

from flowgrasp.eval.workers import WorkerPool


def _square_dying_once(job: tuple[int, str]) -> int:
    """x**2, but the first try of an odd x SIGKILLs its own worker (a marker file says
    whether this is the first try, across processes)."""
    x, marker_dir = job
    marker = Path(marker_dir) / f"tried_{x}"
    if x % 2 == 1 and not marker.exists():
        marker.touch()
        os.kill(os.getpid(), signal.SIGKILL)
    return x * x


def _always_dying(job: int) -> int:
    if job == 3:
        os.kill(os.getpid(), signal.SIGKILL)
    return job


def _raising(job: int) -> int:
    if job == 1:
        raise ValueError("no ones")
    return job


@pytest.mark.parametrize("workers", [1, 2])
def test_a_killed_worker_is_reported_and_its_job_rerun(tmp_path, workers):
    log = io.StringIO()
    jobs = [(x, str(tmp_path)) for x in range(5)]
    with WorkerPool(_square_dying_once, workers=workers, log=log) as pool:
        results = list(pool.imap(jobs))
    assert sorted(r.index for r in results) == list(range(5))
    assert all(r.ok for r in results)
    assert {r.index: r.value for r in results} == {x: x * x for x in range(5)}
    assert sorted(d.index for d in pool.deaths) == [1, 3] and pool.reruns == 2
    assert all(d.cause == "killed by SIGKILL" for d in pool.deaths)
    lines = log.getvalue().splitlines()
    assert len(lines) == 2 and all("killed by SIGKILL" in line for line in lines)
    assert all("running it again" in line for line in lines)


@pytest.mark.parametrize("workers", [1, 2])
def test_a_job_that_always_kills_its_worker_ends_as_an_error(workers):
    log = io.StringIO()
    with WorkerPool(_always_dying, workers=workers, max_deaths=2, log=log) as pool:
        results = {r.index: r for r in pool.imap(range(5))}
    assert set(results) == set(range(5))
    assert results[3].error is not None and "died 2 times" in results[3].error
    assert all(results[k].ok and results[k].value == k for k in (0, 1, 2, 4))
    assert [d.index for d in pool.deaths] == [3, 3] and pool.reruns == 1
    assert "giving it up" in log.getvalue().splitlines()[-1]


def test_an_exception_is_the_jobs_result_and_the_worker_goes_on():
    with WorkerPool(_raising, workers=1) as pool:
        results = {r.index: r for r in pool.imap(range(3))}
        assert pool.deaths == []
    assert results[1].error == "ValueError: no ones"
    assert results[0].value == 0 and results[2].value == 2


PARENT = """
import sys, time
from flowgrasp.eval.workers import WorkerPool

def slow(job):
    time.sleep(1.5)
    return job

if __name__ == "__main__":
    with WorkerPool(slow, workers=1) as pool:
        print("started", flush=True)
        for result in pool.imap([1, 2]):
            pass
"""


def test_a_worker_whose_parent_is_killed_mid_job_exits_without_a_traceback(tmp_path):
    import subprocess
    import sys
    import time

    script = tmp_path / "parent.py"
    script.write_text(PARENT)
    parent = subprocess.Popen(
        [sys.executable, str(script)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=Path(__file__).resolve().parents[2],
    )
    assert parent.stdout.readline().strip() == "started"
    time.sleep(0.5)  # the worker is inside its first job
    parent.kill()
    # stderr reaches its end once the orphaned worker has finished its job and exited.
    err = parent.stderr.read()
    parent.wait()
    assert "Traceback" not in err and "BrokenPipeError" not in err, err
