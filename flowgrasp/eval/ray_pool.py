"""The Ray backend: ``WorkerPool``'s interface over actors of a Ray cluster.

``RayPool(fn, workers=N)`` keeps N actors (one CPU each), hands each one job at a time and
yields a ``flowgrasp.eval.workers.JobResult`` per job as it finishes (``ray.wait``), so the
caller saves each at once, as with the local pool. An actor is a process that lives for
many jobs, so the job function's module-level caches (``episodes.run_job``'s pipeline and
PyBullet scene) are built once per actor. An exception the job raises is its error result;
an actor that dies mid-job is reported on stderr in one line and its job run again on a
fresh actor, and a job that kills ``max_deaths`` actors comes back as an error result.

Ray is an optional extra, imported only here and only when a pool or session starts.
``session(address)`` connects to a cluster (or starts a local instance) for a whole run
and disconnects at its end; a pool opened outside one uses the connection already made.
The actors import the job function by its module, so every node of a cluster needs the
same flowgrasp installed.
"""

from __future__ import annotations

import contextlib
import sys
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from typing import Any, TextIO

from flowgrasp.eval.workers import JobResult


def _ray():
    try:
        import ray
    except ImportError:
        raise ValueError(
            '--backend ray needs Ray, an optional extra: pip install -e ".[ray]"'
        ) from None
    return ray


@contextlib.contextmanager
def session(address: str | None = None, *, num_cpus: int | None = None):
    """Connected to the Ray cluster at ``address`` ('auto', HOST:PORT) or, for None, to a
    Ray instance started here (``num_cpus`` of this machine's cores; None: all); a
    ValueError in one line when no cluster answers. A connection made before is kept (and
    left open)."""
    ray = _ray()
    if ray.is_initialized():
        yield
        return
    try:
        if address is None:
            ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
    except ConnectionError as err:
        first = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise ValueError(
            f"cannot reach the Ray cluster at --ray-address {address} ({first}); start one "
            "with `ray start --head`"
        ) from None
    try:
        yield
    finally:
        ray.shutdown()


def cluster_cpus() -> int:
    """The CPUs of the Ray cluster connected to (at least 1)."""
    return max(1, int(_ray().cluster_resources().get("CPU", 1)))


def run_all(
    fn: Callable[[Any], Any],
    jobs: list,
    write: Callable[[Any, Any], None],
    *,
    address: str | None,
    workers: int | None,
    describe: Callable[[Any], str],
    unit: str,
) -> None:
    """Every one of ``jobs`` on Ray actors running ``fn`` (``workers``; None: one per CPU of
    the cluster at ``address``), ``write(job, value)`` called as each comes back; the jobs
    that failed are reported once the others are done, in one ValueError (what was written
    stays, and a rerun resumes)."""
    from tqdm import tqdm

    failed = []
    with session(address):
        count = min(workers or cluster_cpus(), len(jobs))
        with (
            RayPool(fn, workers=count, describe=describe) as pool,
            tqdm(total=len(jobs), desc=f"{unit}s (ray)", unit=unit) as bar,
        ):
            for result in pool.imap(jobs):
                bar.update(1)
                if result.ok:
                    write(jobs[result.index], result.value)
                else:
                    failed.append(f"{describe(jobs[result.index])}: {result.error}")
    if failed:
        raise ValueError(
            f"{len(failed)} of {len(jobs)} jobs failed (first: {failed[0]}); the other "
            "records are saved and a rerun runs only what is missing"
        )


class _Runner:
    """An actor's state: the job function (its module's caches live in the actor)."""

    def __init__(self, fn: Callable[[Any], Any]) -> None:
        self.fn = fn

    def run(self, job: Any) -> tuple[str, Any]:
        """('ok', the job's value) or ('error', 'ExceptionType: message')."""
        try:
            return "ok", self.fn(job)
        except Exception as err:  # the job's failure is its result, not the actor's end
            return "error", f"{type(err).__name__}: {err}"


class RayPool:
    """``workers`` Ray actors running ``fn`` (a module-level function) on jobs; the same
    use as ``flowgrasp.eval.workers.WorkerPool``: a context manager whose ``imap(jobs)``
    yields a ``JobResult`` per job as each finishes (any order). ``deaths`` lists the
    indices of the jobs whose actor died, ``reruns`` counts the jobs run again."""

    def __init__(
        self,
        fn: Callable[[Any], Any],
        *,
        workers: int,
        max_deaths: int = 2,
        describe: Callable[[Any], str] = repr,
        log: TextIO | None = None,
    ) -> None:
        if workers < 1:
            raise ValueError(f"workers must be at least 1, got {workers}")
        self.fn = fn
        self.num_workers = workers
        self.max_deaths = max_deaths
        self.describe = describe
        self.log = log
        self.deaths: list[int] = []
        self.reruns = 0
        self._ray = _ray()
        self._actor_class = self._ray.remote(num_cpus=1)(_Runner)
        self._actors: list = []

    def __enter__(self) -> RayPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Stop every actor (a running job is abandoned)."""
        for actor in self._actors:
            with contextlib.suppress(Exception):
                self._ray.kill(actor)
        self._actors = []

    def imap(self, jobs: Iterable[Any]) -> Iterator[JobResult]:
        """Run ``jobs``; yield each one's result as it finishes."""
        ray = self._ray
        pending = deque(enumerate(jobs))
        idle: list = []
        running: dict = {}  # ObjectRef -> (actor, index, job)
        deaths_of: dict[int, int] = {}
        while pending or running:
            while pending and (idle or len(self._actors) < self.num_workers):
                if idle:
                    actor = idle.pop()
                else:
                    actor = self._actor_class.remote(self.fn)
                    self._actors.append(actor)
                index, job = pending.popleft()
                running[actor.run.remote(job)] = (actor, index, job)
            done, _ = ray.wait(list(running), num_returns=1)
            for ref in done:
                actor, index, job = running.pop(ref)
                try:
                    status, payload = ray.get(ref)
                except ray.exceptions.RayActorError as err:
                    deaths_of[index] = deaths_of.get(index, 0) + 1
                    again = deaths_of[index] < self.max_deaths
                    self._bury(actor, index, job, err, again)
                    if again:
                        self.reruns += 1
                        pending.appendleft((index, job))
                    else:
                        yield JobResult(
                            index,
                            job,
                            error=f"WorkerDied: its actor died {deaths_of[index]} times "
                            f"(last: {_first_line(err)})",
                        )
                    continue
                except ray.exceptions.RayError as err:  # the result could not come back
                    idle.append(actor)
                    yield JobResult(index, job, error=f"{type(err).__name__}: {_first_line(err)}")
                    continue
                idle.append(actor)
                if status == "ok":
                    yield JobResult(index, job, value=payload)
                else:
                    yield JobResult(index, job, error=payload)

    def _bury(self, actor, index: int, job: Any, err: Exception, rerun: bool) -> None:
        self.deaths.append(index)
        with contextlib.suppress(Exception):
            self._ray.kill(actor)
        self._actors.remove(actor)
        then = "running it again on a fresh actor" if rerun else "giving it up as an error"
        print(
            f"ray actor died while running job {index} ({self.describe(job)}): "
            f"{_first_line(err)}; {then}",
            file=self.log or sys.stderr,
            flush=True,
        )


def _first_line(err: Exception) -> str:
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__
