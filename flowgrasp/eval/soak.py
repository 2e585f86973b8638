"""`flowgrasp soak`: many seeded episodes of the real pipeline, with workers killed on purpose.

Runs ``episodes`` pick episodes (the learned estimator, the robust planner, the shipped
model by default) over every scene kind in a fixed cycle, in the crash-safe worker pool
(``flowgrasp.eval.workers``). Each finished episode is appended to ``OUT.records.jsonl`` at
once, with the run's fingerprint, so an interrupted soak resumes like eval-grasp. With
``--kill-workers K`` it SIGKILLs K workers at seeded random moments: each killed episode
must be reported and run again, and none lost. The summary ``OUT.json`` counts episodes,
outcomes per kind, crashes (episodes that raised: the ``ERROR`` outcome), kills and reruns;
the command exits 1 if any episode crashed.

The seeds start at 500000: development seeds (below the held-out range of the published
grasp tables) that no published evaluation uses.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time
import typing
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from envs.categories import CATEGORY_NAMES
from envs.execute import Outcome
from envs.placement import MAX_OBJECTS
from flowgrasp.eval import fingerprint
from flowgrasp.eval.episodes import (
    EpisodeJob,
    is_error,
    pipeline_fingerprint,
    record_results,
    run_job,
)
from flowgrasp.eval.reports import append_records, read_records
from flowgrasp.eval.workers import WorkerPool
from flowgrasp.options import (
    ModelOptions,
    check_candidates,
    check_output_file,
    check_seed,
)
from flowgrasp.pipeline import PipelineConfig, SceneKind

COLUMN = "soak"


@dataclass(frozen=True)
class SoakConfig(ModelOptions):
    """Options of `flowgrasp soak`: the learned estimator's (``flowgrasp.options.ModelOptions``)
    and these.

    The default mix (3 single-object episodes, then 1 clutter of 2, 3 or 4 objects in
    turn) keeps 1000 episodes well under an hour: measured on a two-core machine busy with
    other jobs, one episode took ~1.6 s single, ~5 s clutter of 3, ~15 s clutter of 5 (one
    process), and the mix ran at ~34 episodes/min on 2 workers (1000 in ~30 min)."""

    episodes: int = 1000
    """Episodes in all; episode k has seed ``seed + k``."""
    kinds: tuple[str, ...] = ("single", "clutter", "packed", "pile")
    """Scene kinds cycled through (any the pipeline offers)."""
    mix: tuple[int, ...] = (3, 1, 1, 1)
    """Episodes of each kind per cycle, in the order of ``kinds``."""
    clutter_objects: tuple[int, ...] = (2, 3, 4)
    """Objects of the successive clutter episodes, in turn (1 to 8 each)."""
    pile_objects: tuple[int, ...] = (5, 6)
    """Objects of the successive packed and pile episodes, in turn (1 to 8 each)."""
    workers: int = 2
    """Worker processes."""
    kill_workers: int = 0
    """Workers to SIGKILL at seeded random moments (each while it runs an episode)."""
    seed: int = 500_000
    """First episode seed (clear of every published evaluation's seeds)."""
    json: Path = Path("runs/soak/soak.json")
    """Summary file (the records beside it)."""
    overwrite: bool = False
    """Discard the records and summary already there and start afresh."""


def episode_plan(cfg: SoakConfig, k: int) -> tuple[str, int, str | None]:
    """(kind, objects, category) of episode ``k``: kinds cycle by ``mix``; single-object
    episodes cycle through the categories, clutter through ``clutter_objects``, packed and
    pile through ``pile_objects``."""
    cycle = [kind for kind, n in zip(cfg.kinds, cfg.mix) for _ in range(n)]
    kind = cycle[k % len(cycle)]
    if kind == "single":
        return kind, 1, CATEGORY_NAMES[k % len(CATEGORY_NAMES)]
    counts = cfg.clutter_objects if kind == "clutter" else cfg.pile_objects
    return kind, counts[(k // len(cycle)) % len(counts)], None


def _check(cfg: SoakConfig) -> None:
    known = typing.get_args(SceneKind)
    if cfg.episodes < 1 or cfg.workers < 1 or cfg.kill_workers < 0:
        raise SystemExit("--episodes and --workers must be at least 1, --kill-workers >= 0")
    check_seed(cfg.seed, span=cfg.episodes)
    check_candidates(cfg.num_candidates)
    check_output_file(cfg.json, flag="--json")
    if not cfg.kinds or any(k not in known for k in cfg.kinds):
        raise SystemExit(f"--kinds must be among {known}, got {cfg.kinds}")
    if len(cfg.mix) != len(cfg.kinds) or any(n < 1 for n in cfg.mix):
        raise SystemExit(f"--mix needs a count >= 1 per kind {cfg.kinds}, got {cfg.mix}")
    for name in ("clutter_objects", "pile_objects"):
        counts = getattr(cfg, name)
        if not counts or any(not 1 <= n <= MAX_OBJECTS for n in counts):
            flag = "--" + name.replace("_", "-")
            raise SystemExit(f"{flag} must be 1 to {MAX_OBJECTS} each, got {counts}")


class _Killer:
    """SIGKILLs ``count`` workers: at seeded dispatches (among the early ones, so a job is
    still running later), the worker just handed a job is killed after a seeded delay, if
    it still runs that job (else the kill passes to the next dispatch). A job is never
    killed twice, so a kill never turns into a give-up error."""

    def __init__(self, count: int, num_jobs: int, workers: int, rng: np.random.Generator):
        early = max(1, num_jobs - 2 * workers)
        self.points = set(rng.choice(early, size=min(count, early), replace=False).tolist())
        self.rng = rng
        self.pool: WorkerPool | None = None
        self.killed: list[tuple[int, int]] = []
        self._owed = 0
        self._dispatches = 0
        self._done_jobs: set[int] = set()
        self._lock = threading.Lock()
        self._timers: list[threading.Timer] = []

    def on_dispatch(self, pid: int, index: int) -> None:
        with self._lock:
            if self._dispatches in self.points:
                self._owed += 1
            self._dispatches += 1
            if not self._owed or index in self._done_jobs:
                return
            self._owed -= 1
            self._done_jobs.add(index)
        timer = threading.Timer(float(self.rng.uniform(0.2, 2.0)), self._kill, (pid, index))
        timer.daemon = True
        self._timers.append(timer)
        timer.start()

    def _kill(self, pid: int, index: int) -> None:
        with self._lock:
            if self.pool is None or self.pool.busy().get(pid) != index:
                self._owed += 1  # it finished first: kill the next one handed out
                return
            os.kill(pid, signal.SIGKILL)
            self.killed.append((pid, index))
        print(f"soak: killed worker pid {pid} running job {index}", file=sys.stderr, flush=True)

    def stop(self) -> None:
        for timer in self._timers:
            timer.cancel()


def run(cfg: SoakConfig) -> int:
    _check(cfg)
    out, records_path = fingerprint.output_paths(cfg.json, "", overwrite=cfg.overwrite, beside=())
    pipeline = PipelineConfig(
        estimator="rfm",
        planner="robust",
        checkpoint=cfg.checkpoint,
        num_candidates=cfg.num_candidates,
    )
    fp = {
        "seed": cfg.seed,
        "kinds": list(cfg.kinds),
        "mix": list(cfg.mix),
        "clutter_objects": list(cfg.clutter_objects),
        **pipeline_fingerprint(pipeline, fingerprint.checkpoint_sha256(cfg.checkpoint)),
    }
    records = read_records(records_path)
    fingerprint.check_resume(records, column=COLUMN, fingerprint=fp, path=records_path)
    done = {r["seed"] for r in records}
    extra = {"fingerprint": fp, "fingerprint_hash": fingerprint.digest(fp)}
    jobs = []
    for k in range(cfg.episodes):
        if cfg.seed + k in done:
            continue
        kind, objects, category = episode_plan(cfg, k)
        jobs.append(EpisodeJob(COLUMN, k, cfg.seed + k, kind, objects, category, pipeline, extra))
    killer = _Killer(cfg.kill_workers, len(jobs), cfg.workers, np.random.default_rng(cfg.seed))
    tick = time.perf_counter()
    bar = tqdm(total=cfg.episodes, initial=cfg.episodes - len(jobs), desc="soak", unit="ep")
    pool = WorkerPool(
        run_job,
        workers=min(cfg.workers, max(len(jobs), 1)),
        describe=EpisodeJob.describe,
        on_dispatch=killer.on_dispatch if cfg.kill_workers else None,
    )
    killer.pool = pool
    with pool, append_records(records_path) as sink:
        record_results(pool, jobs, records, sink, bar)
    killer.stop()
    bar.close()
    wall = time.perf_counter() - tick
    summary = summarise(records, cfg)
    summary.update(
        episodes_run=len(jobs),
        workers_killed=len(killer.killed),
        worker_deaths=len(pool.deaths),
        episodes_rerun=pool.reruns,
        wall_s=round(wall, 1),
        episodes_per_min=round(60 * len(jobs) / max(wall, 1e-9), 2),
    )
    out.write_text(json.dumps(summary, indent=2))
    print(json.dumps({k: v for k, v in summary.items() if k != "crash_reasons"}, indent=2))
    print(f"wrote {out} and {records_path}")
    return 1 if summary["crashes"] else 0


def summarise(records: list[dict], cfg: SoakConfig) -> dict:
    """Counts over the soak's episodes (seeds ``seed`` .. ``seed + episodes - 1``)."""
    seeds = range(cfg.seed, cfg.seed + cfg.episodes)
    mine = [r for r in records if r["seed"] in seeds]
    times = Counter(r["seed"] for r in mine)
    valid = {o.name for o in Outcome} - {Outcome.ERROR.name}
    crashes = [r for r in mine if is_error(r)]
    with_outcome = [
        r
        for r in mine
        if not is_error(r) and r["attempts"] and all(a["outcome"] in valid for a in r["attempts"])
    ]
    per_kind: dict[str, dict] = {}
    for r in mine:
        entry = per_kind.setdefault(r["kind"], {"episodes": 0, "outcomes": Counter()})
        entry["episodes"] += 1
        entry["outcomes"].update(a["outcome"] for a in r["attempts"])
    return {
        "perception": "predicted",
        "seeds": [cfg.seed, cfg.seed + cfg.episodes - 1],
        "episodes": len(times),
        "missing": [s for s in seeds if s not in times][:20],
        "duplicated": sorted(s for s, n in times.items() if n > 1)[:20],
        "episodes_with_outcome": len(with_outcome),
        "episodes_without_attempts": sum(not r["attempts"] for r in mine),
        "crashes": len(crashes),
        "crash_reasons": [{"seed": r["seed"], "error": r["error"]} for r in crashes],
        "knocked_off": sum(len(a.get("knocked_off", [])) for r in mine for a in r["attempts"]),
        "per_kind": {
            k: {"episodes": v["episodes"], "outcomes": dict(v["outcomes"])}
            for k, v in sorted(per_kind.items())
        },
    }
