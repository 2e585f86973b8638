"""One seeded pick episode as a job for a worker process, and the record it leaves.

``eval-grasp`` and ``soak`` hand ``EpisodeJob``s to a ``flowgrasp.eval.workers.WorkerPool``;
``run_job`` runs one in the worker (its ``Pipeline`` built once per worker and setting) and
returns the episode's record. An exception inside the episode does not end the run: the
record then ends with an ``ERROR`` attempt whose reason is the exception, and keeps the
attempts finished before it. ``error_record`` makes the same record in the parent for an
episode whose worker died too often.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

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
    """'single', 'clutter', 'packed' or 'pile'."""
    objects: int
    """Objects of a multi-object scene (1 for 'single')."""
    category: str | None
    """The single object's category (None: drawn from the seed; always None in clutter)."""
    pipeline: PipelineConfig
    extra: dict = field(default_factory=dict)
    """Fields copied into the record as they are (the fingerprint, ...)."""
    object_set: str | None = None
    """An object-set YAML (``envs.object_sets``): the episode places its objects
    ``set_indices`` (by the seed) instead of drawing test objects from the seed."""
    set_indices: tuple[int, ...] = ()
    """Which of the set's objects, by their index in the file."""

    def describe(self) -> str:
        """A short name for log lines."""
        if self.kind != "single":
            what = f"{self.kind} of {self.objects}"
        else:
            what = f"single {self.category or 'any'}"
        return f"{self.column} episode {self.episode}, seed {self.seed}, {what}"


LATER_OPTIONS = {
    "grasp_kinds": (),
    "min_robustness": 0.05,
    "colour_noise": "none",
    "camera": "ideal",
    "segmenter": "colour",
    "pre_grasp": "none",
    "disturb": False,
    "closed_loop": False,
}
"""Pipeline options newer than the first records, with the value they had before."""


def pipeline_fingerprint(pipeline: PipelineConfig, checkpoint_sha256: str | None) -> dict:
    """The settings of a pipeline that decide an episode's outcome, by name: its options
    (planner, estimator, depth noise, stopping rule, ...) with the checkpoint's content hash
    in place of its path (learned estimator only), the sensor model's name and settings
    digest (with depth noise only), the candidates (not for the oracle) and the execution's
    thresholds (code-level settings a change of which changes outcomes)."""
    from envs.sensor import sensor_fingerprint

    options = asdict(pipeline)
    options.pop("contact_force")  # in the execution's settings below
    options.pop("checkpoint")
    options.pop("cache_dir")  # where meshes are kept changes no outcome
    # Options added after records were first made appear only when set away from their
    # defaults, so those records keep their fingerprints.
    for name, default in LATER_OPTIONS.items():
        if options[name] == default:
            options.pop(name)
    if "grasp_kinds" in options:
        options["grasp_kinds"] = list(pipeline.grasp_kinds)
    # The planner's IK decides outcomes (a closed-form solution is not the iterative one's),
    # so it is named; records made before the closed-form IK carry no name and are refused.
    from grasping.planners import ITERATIVE

    options["ik_solver"] = "numeric" if pipeline.planner.endswith("@" + ITERATIVE) else "analytic"
    # The depth model by name and settings digest; without depth noise it decides nothing,
    # so records of exact-depth runs keep their fingerprint.
    if pipeline.depth_noise:
        options["sensor"] = sensor_fingerprint(pipeline.sensor)
    else:
        options.pop("sensor")
    learned = pipeline.estimator == "rfm"
    # The predicted perception's categories come from the shipped model's head unless the
    # learned estimator's own checkpoint has one (flowgrasp.pipeline: _classifier).
    from flowgrasp.eval import fingerprint
    from flowgrasp.pipeline import DEFAULT_CHECKPOINT

    head = None
    if pipeline.perception == "predicted":
        head = fingerprint.category_head_sha256(
            pipeline.checkpoint if learned else DEFAULT_CHECKPOINT
        )
    if pipeline.perception == "predicted" and pipeline.segmenter == "boundary":
        options["boundary_sha256"] = fingerprint.boundary_sha256()
    if pipeline.perception == "predicted" and pipeline.segmenter == "votes":
        options["centres_sha256"] = fingerprint.centres_sha256()
    return {
        **options,
        "checkpoint_sha256": checkpoint_sha256 if learned else None,
        "category_head_sha256": head,
        "num_candidates": (
            pipeline.num_candidates if pipeline.estimator not in ("oracle", "none") else None
        ),
        **{f"execution.{k}": float(v) for k, v in asdict(pipeline.execution_config()).items()},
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
    placed_categories: list[str] = []
    left_out: list[str] = []
    try:
        _, placed = pipeline.run_episode(
            job.seed,
            kind=job.kind,
            num_objects=job.objects,
            category=job.category,
            on_attempt=attempts.append,
            on_placed=placed_categories.extend,
            on_left_out=left_out.extend,
            instances=_set_objects(job),
        )
    except Exception as err:  # an episode's crash is its outcome, not the evaluation's end
        # The scene may be stopped half-way through a pick: the next episode starts afresh.
        _drop_pipeline()
        return error_record(job, f"{type(err).__name__}: {err}", attempts)
    record = {**_record(job, placed, attempts), "placed_categories": placed_categories}
    return {**record, "not_placed": left_out} if left_out else record


def _set_objects(job: EpisodeJob) -> list | None:
    """The object-set objects ``job`` places (None: it draws test objects); the set is read
    once per worker (its meshes' decompositions are in the cache by then)."""
    if job.object_set is None:
        return None
    key = (job.object_set, Path(job.object_set).read_bytes(), str(job.pipeline.cache_dir))
    if _WORKER.get("set_key") != key:
        from envs.object_sets import load_object_set

        _WORKER["set"] = load_object_set(job.object_set, cache_dir=job.pipeline.cache_dir)
        _WORKER["set_key"] = key
    return [_WORKER["set"][i] for i in job.set_indices]


def error_record(job: EpisodeJob, message: str, attempts: list[Attempt] = ()) -> dict:
    """The record of an episode stopped by an error: the attempts finished before it, then
    one ``ERROR`` attempt with ``message`` as its reason; all its objects count as placed."""
    error = Attempt(job.seed, len(attempts), job.category or "", Outcome.ERROR.name, message)
    return {**_record(job, job.objects, [*attempts, error]), "error": message}


def record_results(pool, jobs: list[EpisodeJob], records: list[dict], sink, bar) -> None:
    """Run ``jobs`` in ``pool`` (a ``flowgrasp.eval.workers.WorkerPool``), appending each episode's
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
