"""A process pool that survives its workers dying: one job at a time per worker, reruns.

``multiprocessing.Pool`` waits forever for the result of a worker that was SIGKILLed (by
the OOM killer, a user, a soak test). Here the parent hands each worker one job at a time,
so it always knows which job a worker runs, and waits on the result pipes and the process
sentinels together (``multiprocessing.connection.wait``). A worker that dies is reported on
stderr in one line (pid, signal or exit code, job) and its job is run again on a fresh
worker; a job that kills its worker ``max_deaths`` times comes back as an error result
instead of being retried forever. Results stream back as they finish, so the caller can
save each at once and nothing finished is lost.

A worker is a spawned process that lives for many jobs, so module-level caches in the job
function's module (a pipeline, an estimator) are built once per worker.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import signal
import sys
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from typing import Any, TextIO


@dataclass(frozen=True)
class JobResult:
    """What became of one job: its return value, or the error that stopped it."""

    index: int
    """Position of the job in the sequence given to ``imap``."""
    job: Any
    value: Any = None
    error: str | None = None
    """None when the job returned; else 'ExceptionType: message', or how its worker died."""

    @property
    def ok(self) -> bool:
        return self.error is None


@dataclass(frozen=True)
class Death:
    """A worker that died while running a job."""

    pid: int
    exitcode: int | None
    """Negative: killed by that signal (multiprocessing's convention)."""
    index: int
    """The job it was running."""

    @property
    def cause(self) -> str:
        if self.exitcode is not None and self.exitcode < 0:
            try:
                return f"killed by {signal.Signals(-self.exitcode).name}"
            except ValueError:
                return f"killed by signal {-self.exitcode}"
        return f"exited with code {self.exitcode}"


def _serve(fn: Callable[[Any], Any], conn: Connection) -> None:
    """A worker's loop: receive (index, job), send ('ok'|'error', index, payload); stop on
    None or when the parent has gone (its end of the pipe closed)."""
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):
            return
        if message is None:
            return
        index, job = message
        try:
            reply = ("ok", index, fn(job))
        except Exception as err:  # the job's failure is its result, not the worker's end
            reply = ("error", index, f"{type(err).__name__}: {err}")
        try:
            conn.send(reply)
        except OSError:  # the parent has gone mid-job (killed): nobody is left to tell
            return


class _Worker:
    def __init__(self, ctx, fn: Callable[[Any], Any]) -> None:
        self.conn, child = ctx.Pipe(duplex=True)
        self.process = ctx.Process(target=_serve, args=(fn, child), daemon=True)
        self.process.start()
        child.close()
        self.running: tuple[int, Any] | None = None

    def stop(self, timeout: float) -> None:
        with contextlib.suppress(BrokenPipeError, OSError):
            self.conn.send(None)
        self.process.join(timeout)
        if self.process.is_alive():
            self.process.kill()
            self.process.join()
        self.conn.close()


class WorkerPool:
    """``workers`` spawned processes running ``fn`` (a module-level function) on jobs.

    Use as a context manager; ``imap(jobs)`` yields a ``JobResult`` per job as each
    finishes (any order). ``busy()`` gives the live workers' pids and the job each runs;
    ``deaths`` lists the workers that died mid-job, ``reruns`` counts the jobs run again."""

    def __init__(
        self,
        fn: Callable[[Any], Any],
        *,
        workers: int,
        max_deaths: int = 2,
        describe: Callable[[Any], str] = repr,
        log: TextIO | None = None,
        on_dispatch: Callable[[int, int], None] | None = None,
    ) -> None:
        """Args:
        fn: the job function, picklable (module level); an exception it raises becomes
            the job's error result and the worker goes on.
        workers: processes, at least 1.
        max_deaths: a job whose worker dies this many times is given up as an error.
        describe: how a job is named in the one-line death report.
        log: where death reports go (default stderr).
        on_dispatch: called as ``on_dispatch(pid, index)`` each time a worker is handed a
            job (a soak uses it to pick a worker to kill).
        """
        if workers < 1:
            raise ValueError(f"workers must be at least 1, got {workers}")
        self.fn = fn
        self.num_workers = workers
        self.max_deaths = max_deaths
        self.describe = describe
        self.log = log
        self.on_dispatch = on_dispatch
        self.deaths: list[Death] = []
        self.reruns = 0
        self._ctx = mp.get_context("spawn")
        self._workers: list[_Worker] = []

    def __enter__(self) -> WorkerPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self, timeout: float = 5.0) -> None:
        """Stop every worker (a running job is abandoned)."""
        for worker in self._workers:
            worker.stop(0.0 if worker.running else timeout)
        self._workers = []

    def busy(self) -> dict[int, int]:
        """pid -> index of the job it runs, for the workers running one now."""
        # Read each worker's job once: another thread (a soak's killer) may ask mid-update.
        jobs = [(w.process.pid, w.running) for w in list(self._workers)]
        return {pid: running[0] for pid, running in jobs if running is not None}

    def imap(self, jobs: Iterable[Any]) -> Iterator[JobResult]:
        """Run ``jobs``; yield each one's result as it finishes."""
        pending = deque(enumerate(jobs))
        deaths_of: dict[int, int] = {}
        while pending or any(w.running for w in self._workers):
            self._hand_out(pending)
            running = [w for w in self._workers if w.running is not None]
            wait([w.conn for w in running] + [w.process.sentinel for w in running])
            for worker in running:
                index, job = worker.running
                reply = self._reply(worker)
                if reply is not None:
                    worker.running = None
                    status, _, payload = reply
                    if status == "ok":
                        yield JobResult(index, job, value=payload)
                    else:
                        yield JobResult(index, job, error=payload)
                elif not worker.process.is_alive():
                    deaths_of[index] = deaths_of.get(index, 0) + 1
                    death = self._bury(worker, index, job, deaths_of[index] < self.max_deaths)
                    if deaths_of[index] >= self.max_deaths:
                        yield JobResult(
                            index,
                            job,
                            error=f"WorkerDied: its worker died {deaths_of[index]} times "
                            f"(last: pid {death.pid} {death.cause})",
                        )
                    else:
                        self.reruns += 1
                        pending.appendleft((index, job))

    def _hand_out(self, pending: deque) -> None:
        """Give the next job to every idle worker, starting workers up to the pool size."""
        while pending:
            idle = next((w for w in self._workers if w.running is None), None)
            if idle is None:
                if len(self._workers) >= self.num_workers:
                    return
                idle = _Worker(self._ctx, self.fn)
                self._workers.append(idle)
            index, job = pending.popleft()
            idle.running = (index, job)
            # A worker that died before taking the job is reported by its sentinel next.
            with contextlib.suppress(BrokenPipeError, OSError):
                idle.conn.send((index, job))
            if self.on_dispatch is not None:
                self.on_dispatch(idle.process.pid, index)

    @staticmethod
    def _reply(worker: _Worker):
        """The worker's reply if one is waiting, else None (also when its pipe broke)."""
        try:
            if worker.conn.poll():
                return worker.conn.recv()
        except (EOFError, OSError):
            pass
        return None

    def _bury(self, worker: _Worker, index: int, job: Any, rerun: bool) -> Death:
        worker.process.join()
        death = Death(worker.process.pid, worker.process.exitcode, index)
        self.deaths.append(death)
        worker.conn.close()
        self._workers.remove(worker)
        then = "running it again on a fresh worker" if rerun else "giving it up as an error"
        print(
            f"worker pid {death.pid} {death.cause} while running job {index} "
            f"({self.describe(job)}); {then}",
            file=self.log or sys.stderr,
            flush=True,
        )
        return death
