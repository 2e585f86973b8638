"""One seeded pick episode as a job for a worker process, and the record it leaves.

``eval-grasp`` and ``soak`` hand ``EpisodeJob``s to a ``flowgrasp.workers.WorkerPool``;
``run_job`` runs one in the worker (its ``Pipeline`` built once per worker and setting) and
returns the episode's record. An exception inside the episode does not end the run: the
record then ends with an ``ERROR`` attempt whose reason is the exception, and keeps the
attempts finished before it. ``error_record`` makes the same record in the parent for an
episode whose worker died too often.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field

from envs.execute import Outcome
from flowgrasp.pipeline import Attempt, Pipeline, PipelineConfig

_WORKER: dict = {}
"""Per worker process: the pipeline of the last setting (estimator, kinematics, scene)."""


@dataclass(frozen=True)
class EpisodeJob:
    """What one episode is: its column, seed and scene, and the pipeline's settings."""

    column: str
    """The evaluation column it belongs to (e.g. 'robust:rfm')."""
    episode: int
    """Its position in the column (0-based)."""
    seed: int
    """Scene seed of the episode."""
    kind: str
    """'single' or 'clutter'."""
    objects: int
    """Objects of a clutter scene (1 for 'single')."""
    category: str | None
    """The single object's category (None: drawn from the seed; always None in clutter)."""
    pipeline: PipelineConfig
    extra: dict = field(default_factory=dict)
    """Fields copied into the record as they are (the fingerprint, ...)."""

    def describe(self) -> str:
        """A short name for log lines."""
        if self.kind == "clutter":
            what = f"clutter of {self.objects}"
        else:
            what = f"single {self.category or 'any'}"
        return f"{self.column} episode {self.episode}, seed {self.seed}, {what}"


def pipeline_fingerprint(pipeline: PipelineConfig, checkpoint_sha256: str | None) -> dict:
    """The settings of a pipeline that decide an episode's outcome, by name: its options
    (planner, estimator, depth noise, stopping rule, ...) with the checkpoint's content hash
    in place of its path (learned estimator only), the candidates (not for the oracle) and
    the execution's thresholds (code-level settings a change of which changes outcomes)."""
    from envs.execute import ExecutionConfig

    options = asdict(pipeline)
    options.pop("checkpoint")
    learned = pipeline.estimator == "rfm"
    # The predicted perception's categories come from the shipped model's head unless the
    # learned estimator's own checkpoint has one (flowgrasp.pipeline: _classifier).
    from flowgrasp import fingerprint
    from flowgrasp.pipeline import DEFAULT_CHECKPOINT

    head = None
    if pipeline.perception == "predicted":
        head = fingerprint.category_head_sha256(
            pipeline.checkpoint if learned else DEFAULT_CHECKPOINT
        )
    return {
        **options,
        "checkpoint_sha256": checkpoint_sha256 if learned else None,
        "category_head_sha256": head,
        "num_candidates": pipeline.num_candidates if pipeline.estimator != "oracle" else None,
        **{f"execution.{k}": float(v) for k, v in asdict(ExecutionConfig()).items()},
    }


def run_job(job: EpisodeJob) -> dict:
    """Run ``job`` in this process; its record (never raises for the episode's own errors)."""
    import torch

    torch.set_num_threads(1)
    if _WORKER.get("config") != job.pipeline:
        _drop_pipeline()
        _WORKER["pipeline"] = Pipeline(job.pipeline)
        _WORKER["config"] = job.pipeline
    pipeline: Pipeline = _WORKER["pipeline"]
    attempts: list[Attempt] = []
    try:
        _, placed = pipeline.run_episode(
            job.seed,
            kind=job.kind,
            num_objects=job.objects,
            category=job.category,
            on_attempt=attempts.append,
        )
    except Exception as err:  # an episode's crash is its outcome, not the evaluation's end
        # The scene may be stopped half-way through a pick: the next episode starts afresh.
        _drop_pipeline()
        return error_record(job, f"{type(err).__name__}: {err}", attempts)
    return _record(job, placed, attempts)


def error_record(job: EpisodeJob, message: str, attempts: list[Attempt] = ()) -> dict:
    """The record of an episode stopped by an error: the attempts finished before it, then
    one ``ERROR`` attempt with ``message`` as its reason; all its objects count as placed."""
    error = Attempt(job.seed, len(attempts), job.category or "", Outcome.ERROR.name, message)
    return {**_record(job, job.objects, [*attempts, error]), "error": message}


def record_results(pool, jobs: list[EpisodeJob], records: list[dict], sink, bar) -> None:
    """Run ``jobs`` in ``pool`` (a ``flowgrasp.workers.WorkerPool``), appending each episode's
    record to ``records`` and to the open records file ``sink`` the moment it finishes, so a
    killed run loses nothing; a job that failed becomes its ``ERROR`` record."""
    for result in pool.imap(jobs):
        rec = result.value if result.ok else error_record(result.job, result.error)
        records.append(rec)
        sink.write(json.dumps(rec) + "\n")
        sink.flush()
        bar.update(1)


def is_error(record: dict) -> bool:
    """Whether an episode record ended in an error (a crash of the episode)."""
    return "error" in record


def _record(job: EpisodeJob, placed: int, attempts: list[Attempt]) -> dict:
    return {
        "column": job.column,
        "episode": job.episode,
        "seed": job.seed,
        "kind": job.kind,
        "objects": job.objects,
        "category": job.category,
        "placed": placed,
        "attempts": [a.to_dict() for a in attempts],
        **job.extra,
    }


def _drop_pipeline() -> None:
    pipeline = _WORKER.pop("pipeline", None)
    _WORKER.pop("config", None)
    if pipeline is not None and pipeline.scene is not None:
        pipeline.scene.close()
