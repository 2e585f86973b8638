"""`flowgrasp eval-grasp`: grasp success rate of seeded pick episodes, in worker processes.

``--scene single``: N one-object episodes, spread evenly over the categories.
``--scene clutter|packed|pile``: N rounds of ``--objects`` objects (5 by default, up to 8),
picked until the table is clear, no grasp is found or two grasps in a row fail (the VGN /
GIGA protocol). Clutter is objects well apart; packed, upright and tight; pile, dropped
into a box that is then removed (``envs.placement``). The report gives the grasp success
rate GSR (successes / grasps executed) and the declutter rate DR (objects removed /
objects placed), overall and per category, with Wilson intervals, and the failure table.
Every finished episode is appended to ``OUT.records.jsonl``; a
rerun skips the episodes already there, so an interrupted evaluation resumes and loses
nothing, and the same seeds give the same results.

``--object-set FILE`` takes the objects from the user's object-set YAML
(``envs.object_sets``) instead of the procedural test pool: single episodes cycle through
its objects, clutter rounds draw ``--objects`` of them by the episode's seed; the set's
content hash joins the fingerprint, so records of another set are refused.

Each record carries the fingerprint of its column (``flowgrasp.eval.fingerprint``: scene,
planner, estimator, the checkpoint's content hash, candidates, objects or categories, the
seed base and the pipeline's code-level settings); a rerun whose settings differ from the
records' refuses and names the difference (``--overwrite`` starts afresh). An episode that
raises, or whose worker dies twice, is recorded with an ``ERROR`` outcome and the run goes
on (``flowgrasp.eval.workers``).

``--backend ray [--ray-address auto|HOST:PORT]`` runs the episodes on the actors of a Ray
cluster instead (``flowgrasp.eval.ray_pool``), into the same records: the same seeds give
the same records on either backend.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import sys
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import get_args

import numpy as np
from tqdm import tqdm

from envs.heldout import seed_range_name
from envs.object_sets import draw_indices
from envs.placement import MAX_OBJECTS, SCENE_KINDS, SceneKind
from flowgrasp.eval import fingerprint
from flowgrasp.eval.episodes import (
    EpisodeJob,
    is_error,
    pipeline_fingerprint,
    record_results,
    run_job,
)
from flowgrasp.eval.reports import append_records, read_records
from flowgrasp.eval.stats import paired_rate_difference, wilson
from flowgrasp.eval.workers import WorkerPool
from flowgrasp.options import (
    BackendOptions,
    EstimatorName,
    PipelineOptions,
    PreGraspName,
    SegmenterName,
    check_output_file,
    check_seed,
)
from flowgrasp.pipeline import REFUSALS, Attempt, Pipeline, PipelineConfig

STAGES = ("render", "segment", "classify", "estimate", "plan", "execute")


@dataclass(frozen=True)
class EvalGraspConfig(PipelineOptions, BackendOptions):
    """Options of `flowgrasp eval-grasp`: the pipeline's (``flowgrasp.options.PipelineOptions``;
    its planner, estimator and perception are the first column's), where the episodes run
    (``flowgrasp.options.BackendOptions``) and these."""

    scene: SceneKind = "single"
    """'single' (one object an episode), or rounds of ``objects`` objects: 'clutter' (well
    apart), 'packed' (upright and tight) or 'pile' (dropped in a heap)."""
    compare: tuple[str, ...] = ()
    """Further columns as PLANNER:ESTIMATOR[:PERCEPTION[:SEGMENTER]] (perception 'predicted'
    and the run's --segmenter when left out), e.g. robust:rfm:oracle mean:rfm robust:icp
    antipodal:none (the model-free baseline, no pose estimator) robust:rfm:predicted:boundary
    (another segmenter on the same seeds); +PRE_GRASP gives a column its own pre-grasp
    (robust:rfm+slide: objects refused as they lie are slid, beside a column without)."""
    episodes: int = 50
    """Episodes per column."""
    objects: int = 5
    """Objects per round of a multi-object scene (1 to 8)."""
    categories: tuple[str, ...] = ()
    """'single': the categories the episodes cycle through (default: all)."""
    seed: int = 0
    """Episode k uses scene seed ``seed + k``."""
    workers: int = 2
    """Worker processes, or Ray actors with --backend ray (one PyBullet client and one
    estimator each)."""
    json: Path | None = None
    """Summary file; default runs/eval_grasp/SCENE.json (records, table, plot beside it)."""
    overwrite: bool = False
    """Discard the records, summary, table and plot already at that place and start afresh
    (needed to rerun into it with other settings)."""
    disturb: bool = False
    """Push every episode's target along the table after its first estimate and plan
    (``envs.disturb``, seeded; single scenes), and run each column open loop (the first
    plan) and closed loop (``COLUMN+closed``: look again, track, plan again)."""
    object_set: Path | None = None
    """An object-set YAML (``envs.object_sets``): the episodes place its objects instead of
    the procedural test objects (single: episode k takes object k modulo the set's size;
    clutter: ``objects`` of them drawn by the episode's seed, distinct while the set holds
    that many). The set's content hash is part of every record's fingerprint."""

    def __post_init__(self) -> None:
        # Checked before any worker starts, so bad options fail in a second, not per episode.
        super().__post_init__()
        from envs.categories import get_category
        from grasping.planners import planner_class

        if self.episodes < 1 or self.workers < 1:
            raise ValueError("--episodes and --workers must be at least 1")
        check_seed(self.seed, span=self.episodes)
        self.check_backend()
        if self.scene not in SCENE_KINDS:
            raise ValueError(f"unknown scene {self.scene!r}; expected one of {SCENE_KINDS}")
        if not 1 <= self.objects <= MAX_OBJECTS:
            raise ValueError(
                f"objects must be 1 to {MAX_OBJECTS} (a round's objects), got {self.objects}"
            )
        segmenters = get_args(SegmenterName)
        for spec in self.compare:
            spec, pre = _split_pre_grasp(spec)
            if pre and pre not in get_args(PreGraspName):
                raise ValueError(
                    f"--compare {spec}+{pre}: a column's pre-grasp is one of "
                    f"{'|'.join(get_args(PreGraspName))} (e.g. robust:rfm+slide)"
                )
            parts = spec.split(":")
            if (
                len(parts) not in (2, 3, 4)
                or parts[1] not in get_args(EstimatorName)
                or parts[2:3] not in ([], ["predicted"], ["oracle"])
                or parts[3:] not in ([], *([s] for s in segmenters))
            ):
                raise ValueError(
                    "--compare entries are PLANNER:ESTIMATOR[:PERCEPTION[:SEGMENTER]] (estimator "
                    f"rfm|icp|oracle|none, perception predicted|oracle, segmenter "
                    f"{'|'.join(segmenters)}), got {spec!r}"
                )
            if parts[3:] and parts[2] != "predicted":
                raise ValueError(
                    f"--compare {spec!r}: a segmenter applies to predicted perception only "
                    "(the oracle's masks are the simulator's)"
                )
        for name in [self.planner] + [spec.partition(":")[0] for spec in self.compare]:
            planner_class(name)  # an unknown name fails here
        if self.disturb and self.scene != "single":
            raise ValueError(
                "--disturb pushes a single object between its plan and the grasp; use it with "
                "--scene single"
            )
        for col in _columns(self):
            _pipeline_config(self, col)  # a column the pipeline refuses fails here
        for name in self.categories:
            get_category(name)
        if self.object_set is not None:
            if not Path(self.object_set).is_file():
                raise ValueError(f"object set {self.object_set} is not a file")
            if self.categories:
                raise ValueError(
                    "--categories chooses among the procedural test objects; with --object-set "
                    "the episodes take the set's objects (leave --categories out)"
                )
        if self.json is not None and Path(self.json).is_dir():
            raise ValueError(f"--json {self.json} is a directory; name the summary file")
        check_output_file(self.json, flag="--json")


Column = tuple[str, str, str, str | None, str | None, bool]
"""(planner, estimator, perception, segmenter, pre-grasp, closed loop): the segmenter None
for the run's (``--segmenter``), else a predicted column's own; the pre-grasp None for the
run's (``--pre-grasp``), else the column's own (``SPEC+slide``); closed loop only with
--disturb."""


def _split_pre_grasp(spec: str) -> tuple[str, str | None]:
    """A --compare entry without its +PRE_GRASP suffix, and the suffix (None without one).
    A '+' inside the planner's name (robust+antipodal) is followed by a ':' before the
    entry ends; a suffix is not."""
    base, plus, tail = spec.rpartition("+")
    if not plus or ":" in tail or ":" not in base:
        return spec, None
    return base, tail


def _columns(cfg: EvalGraspConfig) -> list[Column]:
    cols: list = [(cfg.planner, cfg.estimator, cfg.perception, None, None)]
    for spec in cfg.compare:
        spec, pre = _split_pre_grasp(spec)
        planner, estimator, *rest = spec.split(":")
        perception = rest[0] if rest else "predicted"
        segmenter = rest[1] if len(rest) > 1 and rest[1] != cfg.segmenter else None
        cols.append((planner, estimator, perception, segmenter, pre or None))
    loops = (False, True) if cfg.disturb else (False,)
    cols = [(*c, closed) for c in cols for closed in loops if not closed or c[1] in ("rfm", "icp")]
    if len(set(cols)) != len(cols):
        raise ValueError(f"columns must be distinct, got {[_name(c) for c in cols]}")
    return cols


def _name(col: Column) -> str:
    """PLANNER:ESTIMATOR:PERCEPTION, and :SEGMENTER for a column with its own segmenter
    (the run's columns keep the names of the records made before segmenter columns),
    +PRE_GRASP for a column with its own pre-grasp and +closed for a closed-loop column."""
    *parts, pre, closed = col
    name = ":".join(part for part in parts if part is not None)
    return name + (f"+{pre}" if pre else "") + ("+closed" if closed else "")


def _category_of_episode(cfg: EvalGraspConfig, k: int) -> str | None:
    names = _categories(cfg)
    return names[k % len(names)] if cfg.scene == "single" else None


def _categories(cfg: EvalGraspConfig) -> tuple[str, ...]:
    from envs.categories import CATEGORY_NAMES

    return tuple(cfg.categories or CATEGORY_NAMES)


def _pipeline_config(cfg: EvalGraspConfig, col: Column) -> PipelineConfig:
    planner, estimator, perception, segmenter, pre, closed = col
    return PipelineConfig.of(
        cfg,
        planner=planner,
        estimator=estimator,
        perception=perception,
        segmenter=segmenter or cfg.segmenter,
        pre_grasp=pre or cfg.pre_grasp,
        disturb=cfg.disturb,
        closed_loop=closed,
    )


def column_fingerprint(
    cfg: EvalGraspConfig,
    col: Column,
    checkpoint_sha256: str | None,
    object_set_sha256: str | None = None,
) -> dict:
    """Every setting that decides the records of column ``col``: the scene, the seed base
    (episode k is seed+k), the objects (clutter) or the categories (single), the object
    set's content hash (with ``--object-set``, in place of the categories) and the
    pipeline's settings (``flowgrasp.eval.episodes.pipeline_fingerprint``)."""
    pipeline = _pipeline_config(cfg, col)
    scene = {"objects": cfg.objects} if cfg.scene != "single" else {}
    if object_set_sha256 is not None:
        scene["object_set_sha256"] = object_set_sha256
    elif cfg.scene == "single":
        scene["categories"] = list(_categories(cfg))
    return {
        "scene": cfg.scene,
        "seed": cfg.seed,
        **scene,
        **pipeline_fingerprint(pipeline, checkpoint_sha256),
    }


def _jobs(
    cfg: EvalGraspConfig, col: Column, fp: dict, done: set[int], instances: list | None = None
) -> list:
    pipeline = _pipeline_config(cfg, col)
    extra = {"fingerprint": fp, "fingerprint_hash": fingerprint.digest(fp)}
    jobs = [
        EpisodeJob(
            column=_name(col),
            episode=k,
            seed=cfg.seed + k,
            kind=cfg.scene,
            objects=1 if cfg.scene == "single" else cfg.objects,
            category=_category_of_episode(cfg, k),
            pipeline=pipeline,
            extra=extra,
        )
        for k in range(cfg.episodes)
        if cfg.seed + k not in done
    ]
    return jobs if instances is None else [_with_set(cfg, job, instances) for job in jobs]


def _with_set(cfg: EvalGraspConfig, job: EpisodeJob, instances: list) -> EpisodeJob:
    """``job`` placing the object set's objects of its episode (``set_indices``); its
    record names them (``set_objects``)."""
    picks = set_indices(cfg, job.episode, len(instances))
    return dataclasses.replace(
        job,
        category=instances[picks[0]].category if cfg.scene == "single" else None,
        extra={**job.extra, "set_objects": [instances[i].params["name"] for i in picks]},
        object_set=str(Path(cfg.object_set).resolve()),
        set_indices=picks,
    )


def set_indices(cfg: EvalGraspConfig, k: int, size: int) -> tuple[int, ...]:
    """Which of an object set's ``size`` objects episode ``k`` places: a single episode
    the set's object k modulo ``size``; a clutter round ``cfg.objects`` of them drawn by
    the episode's seed (``envs.object_sets.draw_indices``)."""
    if cfg.scene == "single":
        return (k % size,)
    rng = np.random.default_rng([cfg.seed + k, 19])
    return tuple(draw_indices(size, cfg.objects, rng))


def summarise(
    episodes: list[dict], *, scene: str, planner: str, estimator: str, perception: str
) -> dict:
    """The report of one column from its episode records.

    ``success_rate`` is successes over every attempt record (a refusal, where nothing moved,
    counts as a failed pick: the single-object figure); ``grasp_success_rate`` (GSR) is
    successes over the grasps executed (refusals left out, as VGN / GIGA count);
    ``declutter_rate`` (DR) is successes over the objects placed."""
    attempts = [Attempt(**a) for e in episodes for a in e["attempts"]]
    successes = sum(a.success for a in attempts)
    executed = sum(not a.refused for a in attempts)
    placed = sum(e["placed"] for e in episodes)
    placed_by_category = Counter(c for e in episodes for c in e.get("placed_categories", ()))
    per_category = {}
    # An error in a clutter episode has no known target ('' category): it counts in the
    # totals and the failures, not in a category.
    for category in sorted({a.category for a in attempts if a.category} | set(placed_by_category)):
        mine = [a for a in attempts if a.category == category]
        ok = sum(a.success for a in mine)
        tried = sum(not a.refused for a in mine)
        entry = {
            "attempts": len(mine),
            "executed": tried,
            "successes": ok,
            "success_rate": 100 * ok / max(len(mine), 1),
            "success_ci95": wilson(ok, len(mine)),
            "grasp_success_rate": 100 * ok / max(tried, 1),
            "grasp_success_ci95": wilson(ok, tried),
        }
        if placed_by_category.get(category):
            n = placed_by_category[category]
            removed = min(ok, n)  # an object is removed once, whatever its attempts
            entry.update(
                placed=n, declutter_rate=100 * removed / n, declutter_ci95=wilson(removed, n)
            )
        per_category[category] = entry
    timing = {
        s: float(np.median([a.timing_ms[s] for a in attempts if s in a.timing_ms]))
        for s in STAGES
        if any(s in a.timing_ms for a in attempts)
    }
    single_object = [a for a in attempts if "estimate" in a.timing_ms and "plan" in a.timing_ms]
    if single_object and scene == "single":
        timing["estimate_plus_plan"] = float(
            np.median([a.timing_ms["estimate"] + a.timing_ms["plan"] for a in single_object])
        )
    return {
        "scene": scene,
        "planner": planner,
        "estimator": estimator,
        "perception": perception,
        "seeds": _seed_span(episodes),
        "episodes": len(episodes),
        "attempts": len(attempts),
        "successes": successes,
        "success_rate": 100 * successes / max(len(attempts), 1),
        "success_ci95": wilson(successes, len(attempts)),
        "executed": executed,
        "refusals": len(attempts) - executed,
        "grasp_success_rate": 100 * successes / max(executed, 1),
        "grasp_success_ci95": wilson(successes, executed),
        "declutter_rate": 100 * successes / max(placed, 1),
        "declutter_ci95": wilson(successes, placed),
        "objects_placed": placed,
        "objects_not_placed": sum(len(e.get("not_placed", ())) for e in episodes),
        "per_category": per_category,
        "failures": dict(Counter(_failure(a) for a in attempts if not a.success)),
        "outcomes": dict(Counter(a.outcome for a in attempts)),
        "knocked_off": sum(len(a.knocked_off) for a in attempts),
        "tipped": sum(len(a.tipped) for a in attempts),
        **_loop_counts(attempts),
        "errors": [{"seed": e["seed"], "error": e["error"]} for e in episodes if is_error(e)],
        "timing_ms": timing,
    }


def _failure(attempt: Attempt) -> str:
    """The failure-table row of a failed pick: its outcome, and for a pick that slid its
    object first, 'after a slide' (a refusal then is a pick that moved the object: tried,
    not refused as it lay)."""
    return f"{attempt.outcome} after a slide" if attempt.slides else attempt.outcome


def _loop_counts(attempts: list[Attempt]) -> dict:
    """With --disturb: picks whose target was pushed (and the median push), and the closed
    loop's second looks and new plans; nothing for runs without."""
    pushed = [a.pushed_cm for a in attempts if a.pushed_cm is not None]
    if not pushed and not any(a.relooked for a in attempts):
        return {}
    return {
        "pushed": len(pushed),
        "pushed_median_cm": float(np.median(pushed)) if pushed else None,
        "relooked": sum(a.relooked for a in attempts),
        "replanned": sum(a.replanned for a in attempts),
    }


def _seed_span(episodes: list[dict]) -> dict:
    """Which episode seeds a report covers and whether they are held out (envs.heldout)."""
    seeds = [e["seed"] for e in episodes]
    if not seeds:
        return {"range": "none", "first": None, "last": None}
    return {"range": seed_range_name(seeds), "first": min(seeds), "last": max(seeds)}


def paired_vs_first(mine: list[dict], first: list[dict]) -> dict:
    """Success (and declutter) rate of one column minus the first's over the episodes both
    ran, with a paired bootstrap 95% interval (``flowgrasp.eval.stats``)."""
    by_seed = {e["seed"]: e for e in first}
    both = [(e, by_seed[e["seed"]]) for e in mine if e["seed"] in by_seed]
    if not both:
        return {}

    def counts(e: dict) -> tuple[int, int, int, int]:
        ok = sum(a["outcome"] == "SUCCESS" for a in e["attempts"])
        executed = sum(a["outcome"] not in REFUSALS for a in e["attempts"])
        return ok, len(e["attempts"]), e["placed"], executed

    a = np.array([counts(x) for x, _ in both])
    b = np.array([counts(y) for _, y in both])
    return {
        "success_rate": paired_rate_difference(a[:, 0], a[:, 1], b[:, 0], b[:, 1]),
        "grasp_success_rate": paired_rate_difference(a[:, 0], a[:, 3], b[:, 0], b[:, 3]),
        "declutter_rate": paired_rate_difference(a[:, 0], a[:, 2], b[:, 0], b[:, 2]),
    }


def _load_models(cfg: EvalGraspConfig) -> None:
    """Every column's estimator and perception loaded here, once per kind, before a record
    is read or discarded or a worker starts: a truncated checkpoint, or one without its
    category head, stops the run with one line (in the workers it made every episode an
    ERROR record and the table a 0%)."""
    loaded = set()
    for col in _columns(cfg):
        if col[1:] not in loaded:
            pipeline = Pipeline(_pipeline_config(cfg, col))
            _ = pipeline.estimator, pipeline.perception
            loaded.add(col[1:])


def _error_check(reports: dict[str, dict]) -> int:
    """0, or 1 with a line on stderr when a column has no episode that ran (every one an
    ERROR record): such a table is not a result. Some errors among results: a warning."""
    status = 0
    for name, report in reports.items():
        errors = report["errors"]
        if not errors:
            continue
        first = f"seed {errors[0]['seed']}: {errors[0]['error']}"
        if len(errors) == report["episodes"]:
            print(
                f"error: every episode of column {name} ended in ERROR ({first}); its table "
                "is no result",
                file=sys.stderr,
            )
            status = 1
        else:
            print(
                f"warning: {len(errors)} of {report['episodes']} episodes of column {name} "
                f"ended in ERROR ({first}); they count as failed picks",
                file=sys.stderr,
            )
    return status


def _pool(cfg: EvalGraspConfig, jobs: int):
    """The pool of ``cfg``'s backend for ``jobs`` episodes (no more workers than those)."""
    workers = min(cfg.workers, max(jobs, 1))
    if cfg.backend == "ray":
        from flowgrasp.eval.ray_pool import RayPool

        return RayPool(run_job, workers=workers, describe=EpisodeJob.describe)
    return WorkerPool(run_job, workers=workers, describe=EpisodeJob.describe)


def run(cfg: EvalGraspConfig) -> int:
    from flowgrasp.eval.reports import write_grasp_plot, write_plots_or_warn

    instances, set_sha256 = None, None
    if cfg.object_set is not None:
        # Read (and decomposed into the cache) before any worker starts: a bad entry is
        # one error line, and the workers only read the cache.
        from envs.object_sets import load_object_set, object_set_sha256

        instances = load_object_set(cfg.object_set, cache_dir=cfg.cache_dir)
        set_sha256 = object_set_sha256(instances)
    stem = cfg.scene if cfg.object_set is None else f"{Path(cfg.object_set).stem}_{cfg.scene}"
    out_json = cfg.json or Path("runs/eval_grasp") / f"{stem}.json"
    out_json.parent.mkdir(parents=True, exist_ok=True)
    records_path = out_json.with_suffix(".records.jsonl")
    outputs = (records_path, out_json, out_json.with_suffix(".md"), out_json.with_suffix(".png"))
    records = [] if cfg.overwrite else read_records(records_path)
    columns = _columns(cfg)
    # The checkpoint is hashed once (it is the same file for every learned column).
    learned = any(col[1] == "rfm" for col in columns)
    digest = fingerprint.checkpoint_sha256(cfg.checkpoint) if learned else None
    prints = {col: column_fingerprint(cfg, col, digest, set_sha256) for col in columns}
    for col in columns:  # every column is checked before any episode runs
        fingerprint.check_resume(
            records, column=_name(col), fingerprint=prints[col], path=records_path
        )
    # After the resume check (a changed model is named as that), before anything is
    # discarded: a model that cannot load costs the user no records.
    _load_models(cfg)
    with contextlib.ExitStack() as stack:
        if cfg.backend == "ray":  # connected before anything is discarded
            from flowgrasp.eval import ray_pool

            stack.enter_context(ray_pool.session(cfg.ray_address))
        if cfg.overwrite:
            fingerprint.discard(*outputs)
        sink = stack.enter_context(append_records(records_path))
        for col in columns:
            done = {r["seed"] for r in records if r["column"] == _name(col)}
            jobs = _jobs(cfg, col, prints[col], done, instances)
            bar = tqdm(
                total=cfg.episodes, initial=cfg.episodes - len(jobs), desc=_name(col), unit="ep"
            )
            with _pool(cfg, len(jobs)) as pool:
                record_results(pool, jobs, records, sink, bar)
            bar.close()
    reports, per_column = {}, {}
    seeds = range(cfg.seed, cfg.seed + cfg.episodes)
    for col in columns:
        mine = {r["seed"]: r for r in records if r["column"] == _name(col) and r["seed"] in seeds}
        per_column[col] = [mine[s] for s in sorted(mine)]
        reports[_name(col)] = summarise(
            per_column[col], scene=cfg.scene, planner=col[0], estimator=col[1], perception=col[2]
        )
        reports[_name(col)]["segmenter"] = col[3] or cfg.segmenter
        reports[_name(col)]["pre_grasp"] = col[4] or cfg.pre_grasp
        if instances is not None:
            reports[_name(col)]["object_set"] = {
                "file": str(cfg.object_set),
                "sha256": set_sha256,
                "objects": len(instances),
            }
        if col != columns[0]:
            reports[_name(col)]["vs_first"] = paired_vs_first(
                per_column[col], per_column[columns[0]]
            )
    payload = reports[_name(columns[0])] if len(columns) == 1 else {"columns": reports}
    out_json.write_text(json.dumps(payload, indent=2))
    table = grasp_table(reports, scene=cfg.scene)
    out_json.with_suffix(".md").write_text(table + "\n")
    plot = out_json.with_suffix(".png")
    drawn = write_plots_or_warn(lambda: write_grasp_plot(reports, plot), f"plot {plot}")
    print(table)
    print(f"wrote {out_json}, {out_json.with_suffix('.md')}" + (f", {plot}" if drawn else ""))
    return _error_check(reports)


def grasp_table(reports: dict[str, dict], *, scene: str) -> str:
    """Markdown: rows are overall and per-category rates, failure counts and timings."""
    names = list(reports)
    rounds = scene != "single"
    if rounds:
        metrics = {"grasp_success_rate": "GSR", "declutter_rate": "DR"}
    else:
        metrics = {"success_rate": "success rate"}
    rows = [
        [f"{label} (%)"]
        + [_rate(r[metric], r[metric.replace("rate", "ci95")]) for r in reports.values()]
        for metric, label in metrics.items()
    ]
    if len(reports) > 1:
        for metric, label in metrics.items():
            rows.append(
                [f"{label} minus first (paired 95%)"]
                + [_paired(r.get("vs_first", {}).get(metric)) for r in reports.values()]
            )
    rows.append(["attempts"] + [str(r["attempts"]) for r in reports.values()])
    if rounds:
        rows.append(["grasps executed"] + [str(r.get("executed", "-")) for r in reports.values()])
        rows.append(["objects placed"] + [str(r["objects_placed"]) for r in reports.values()])
    if any(r.get("objects_not_placed") for r in reports.values()):
        rows.append(
            ["objects with no place on the table"]
            + [str(r.get("objects_not_placed", 0)) for r in reports.values()]
        )
    rows.append(["episode seeds"] + [_seeds(r.get("seeds")) for r in reports.values()])
    categories = sorted({c for r in reports.values() for c in r["per_category"]})
    for c in categories:
        cells = []
        for r in reports.values():
            s = r["per_category"].get(c)
            if s is None:
                cells.append("-")
            elif rounds:
                dr = ""
                if "placed" in s:
                    dr = f", DR {s['declutter_rate']:.0f} ({s['placed']} placed)"
                gsr = s.get("grasp_success_rate", s["success_rate"])
                cells.append(f"GSR {gsr:.1f} ({s['successes']}/{s.get('executed', '-')}){dr}")
            else:
                cells.append(f"{s['success_rate']:.1f} ({s['successes']}/{s['attempts']})")
        rows.append([f"{c} (%)"] + cells)
    outcomes = sorted({o for r in reports.values() for o in r["failures"]})
    for o in outcomes:
        rows.append([f"failures: {o}"] + [str(r["failures"].get(o, 0)) for r in reports.values()])
    if any(r.get("knocked_off") for r in reports.values()):
        rows.append(
            ["objects knocked off the table"]
            + [str(r.get("knocked_off", 0)) for r in reports.values()]
        )
    if any(r.get("tipped") for r in reports.values()):
        rows.append(
            ["other objects knocked over"] + [str(r.get("tipped", 0)) for r in reports.values()]
        )
    if any("pushed" in r for r in reports.values()):

        def pushes(r):
            if not r.get("pushed"):
                return "-"
            return f"{r['pushed']} (median {r['pushed_median_cm']:.1f} cm)"

        rows.append(["targets pushed before the grasp"] + [pushes(r) for r in reports.values()])
        rows.append(
            ["looked again / planned again"]
            + [f"{r.get('relooked', 0)} / {r.get('replanned', 0)}" for r in reports.values()]
        )
    stages = [
        s
        for s in (*STAGES, "estimate_plus_plan")
        if any(s in r["timing_ms"] for r in reports.values())
    ]
    for s in stages:
        rows.append(
            [f"median {s} (ms)"]
            + [f"{r['timing_ms'].get(s, float('nan')):.0f}" for r in reports.values()]
        )
    header = f"| {scene} | " + " | ".join(names) + " |"
    sep = "|---|" + "---|" * len(names)
    return "\n".join([header, sep] + ["| " + " | ".join(row) + " |" for row in rows])


def _paired(d: dict | None) -> str:
    return "-" if not d else f"{d['diff']:+.1f} [{d['ci95'][0]:+.1f}, {d['ci95'][1]:+.1f}]"


def _seeds(span: dict | None) -> str:
    if not span or span["first"] is None:
        return "-"
    return f"{span['range']} {span['first']}-{span['last']}"


def _rate(rate: float, ci: tuple[float, float]) -> str:
    return f"{rate:.1f} [{ci[0]:.1f}, {ci[1]:.1f}]"
