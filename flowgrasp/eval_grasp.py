"""`flowgrasp eval-grasp`: grasp success rate of seeded pick episodes, in worker processes.

``--scene single``: N one-object episodes, spread evenly over the categories.
``--scene clutter``: N rounds of 5 objects, picked until the table is clear or two picks in a
row fail (as in VGN / GIGA). Every finished episode is appended to ``OUT.records.jsonl``; a
rerun skips the episodes already there, so an interrupted evaluation resumes and loses
nothing, and the same seeds give the same results.

Each record carries the fingerprint of its column (``flowgrasp.fingerprint``: scene,
planner, estimator, the checkpoint's content hash, candidates, objects or categories, the
seed base and the pipeline's code-level settings); a rerun whose settings differ from the
records' refuses and names the difference (``--overwrite`` starts afresh). An episode that
raises, or whose worker dies twice, is recorded with an ``ERROR`` outcome and the run goes
on (``flowgrasp.workers``).
"""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from tqdm import tqdm

from envs.heldout import seed_range_name
from flowgrasp import fingerprint
from flowgrasp.episodes import (
    EpisodeJob,
    is_error,
    pipeline_fingerprint,
    record_results,
    run_job,
)
from flowgrasp.pipeline import DEFAULT_CHECKPOINT, Attempt, PipelineConfig
from flowgrasp.reports import append_records, read_records
from flowgrasp.stats import paired_rate_difference, wilson
from flowgrasp.workers import WorkerPool

STAGES = ("render", "segment", "classify", "estimate", "plan", "execute")


@dataclass(frozen=True)
class EvalGraspConfig:
    """Options of `flowgrasp eval-grasp`."""

    scene: Literal["single", "clutter"] = "single"
    """'single' (one object an episode) or 'clutter' (rounds of ``objects`` objects)."""
    planner: str = "robust"
    """Grasp planner of the first column: 'robust', 'mean', 'oracle' or 'random'."""
    estimator: Literal["rfm", "icp", "oracle"] = "rfm"
    """Pose estimator of the first column."""
    perception: Literal["predicted", "oracle"] = "predicted"
    """Masks and categories of the first column: 'predicted' (from the frame) or 'oracle'
    (the simulator's)."""
    compare: tuple[str, ...] = ()
    """Further columns as PLANNER:ESTIMATOR[:PERCEPTION] (perception 'predicted' when left
    out), e.g. robust:rfm:oracle mean:rfm robust:icp."""
    episodes: int = 50
    """Episodes per column."""
    objects: int = 5
    """Objects per clutter round."""
    categories: tuple[str, ...] = ()
    """'single': the categories the episodes cycle through (default: all)."""
    seed: int = 0
    """Episode k uses scene seed ``seed + k``."""
    checkpoint: Path = DEFAULT_CHECKPOINT
    """Checkpoint of the learned ('rfm') estimator: RFMPose or a trained baseline."""
    num_candidates: int = 50
    """Pose candidates per object."""
    workers: int = 2
    """Worker processes (one PyBullet client and one estimator each)."""
    json: Path | None = None
    """Summary file; default runs/eval_grasp/SCENE.json (records, table, plot beside it)."""
    overwrite: bool = False
    """Discard the records, summary, table and plot already at that place and start afresh
    (needed to rerun into it with other settings)."""

    def __post_init__(self) -> None:
        # Checked before any worker starts, so bad options fail in a second, not per episode.
        from envs.categories import get_category
        from grasping.planners import PLANNERS

        if self.episodes < 1 or self.workers < 1:
            raise ValueError("--episodes and --workers must be at least 1")
        if not 1 <= self.objects <= 6:
            raise ValueError(f"objects must be 1 to 6 (a clutter round), got {self.objects}")
        if self.num_candidates < 1:
            raise ValueError(f"num_candidates must be >= 1, got {self.num_candidates}")
        for spec in self.compare:
            parts = spec.split(":")
            if (
                len(parts) not in (2, 3)
                or parts[1] not in ("rfm", "icp", "oracle")
                or parts[2:] not in ([], ["predicted"], ["oracle"])
            ):
                raise ValueError(
                    "--compare entries are PLANNER:ESTIMATOR[:PERCEPTION] (estimator "
                    f"rfm|icp|oracle, perception predicted|oracle), got {spec!r}"
                )
        for name in [self.planner] + [spec.partition(":")[0] for spec in self.compare]:
            if name not in PLANNERS:
                raise ValueError(f"unknown planner {name!r}; expected one of {sorted(PLANNERS)}")
        for planner, estimator, perception in _columns(self):
            PipelineConfig(estimator=estimator, perception=perception, planner=planner)
        for name in self.categories:
            get_category(name)
        if self.json is not None and Path(self.json).is_dir():
            raise ValueError(f"--json {self.json} is a directory; name the summary file")


Column = tuple[str, str, str]
"""(planner, estimator, perception)."""


def _columns(cfg: EvalGraspConfig) -> list[Column]:
    cols = [(cfg.planner, cfg.estimator, cfg.perception)]
    for spec in cfg.compare:
        planner, estimator, *perception = spec.split(":")
        cols.append((planner, estimator, perception[0] if perception else "predicted"))
    if len(set(cols)) != len(cols):
        raise ValueError(f"columns must be distinct, got {[_name(c) for c in cols]}")
    return cols


def _name(col: Column) -> str:
    return ":".join(col)


def _category_of_episode(cfg: EvalGraspConfig, k: int) -> str | None:
    names = _categories(cfg)
    return names[k % len(names)] if cfg.scene == "single" else None


def _categories(cfg: EvalGraspConfig) -> tuple[str, ...]:
    from envs.categories import CATEGORY_NAMES

    return tuple(cfg.categories or CATEGORY_NAMES)


def _pipeline_config(cfg: EvalGraspConfig, col: Column) -> PipelineConfig:
    return PipelineConfig(
        perception=col[2],
        estimator=col[1],
        checkpoint=cfg.checkpoint,
        planner=col[0],
        num_candidates=cfg.num_candidates,
    )


def column_fingerprint(cfg: EvalGraspConfig, col: Column, checkpoint_sha256: str | None) -> dict:
    """Every setting that decides the records of column ``col``: the scene, the seed base
    (episode k is seed+k), the objects (clutter) or the categories (single) and the
    pipeline's settings (``flowgrasp.episodes.pipeline_fingerprint``)."""
    pipeline = _pipeline_config(cfg, col)
    scene = {"objects": cfg.objects} if cfg.scene == "clutter" else {}
    if cfg.scene == "single":
        scene["categories"] = list(_categories(cfg))
    return {
        "scene": cfg.scene,
        "seed": cfg.seed,
        **scene,
        **pipeline_fingerprint(pipeline, checkpoint_sha256),
    }


def _jobs(cfg: EvalGraspConfig, col: Column, fp: dict, done: set[int]) -> list:
    pipeline = _pipeline_config(cfg, col)
    extra = {"fingerprint": fp, "fingerprint_hash": fingerprint.digest(fp)}
    return [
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


def summarise(
    episodes: list[dict], *, scene: str, planner: str, estimator: str, perception: str
) -> dict:
    """The report of one column from its episode records."""
    attempts = [Attempt(**a) for e in episodes for a in e["attempts"]]
    successes = sum(a.success for a in attempts)
    placed = sum(e["placed"] for e in episodes)
    per_category = {}
    # An error in a clutter episode has no known target ('' category): it counts in the
    # totals and the failures, not in a category.
    for category in sorted({a.category for a in attempts if a.category}):
        mine = [a for a in attempts if a.category == category]
        ok = sum(a.success for a in mine)
        per_category[category] = {
            "attempts": len(mine),
            "successes": ok,
            "success_rate": 100 * ok / len(mine),
            "success_ci95": wilson(ok, len(mine)),
        }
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
        "declutter_rate": 100 * successes / max(placed, 1),
        "declutter_ci95": wilson(successes, placed),
        "objects_placed": placed,
        "per_category": per_category,
        "failures": dict(Counter(a.outcome for a in attempts if not a.success)),
        "outcomes": dict(Counter(a.outcome for a in attempts)),
        "knocked_off": sum(len(a.knocked_off) for a in attempts),
        "errors": [{"seed": e["seed"], "error": e["error"]} for e in episodes if is_error(e)],
        "timing_ms": timing,
    }


def _seed_span(episodes: list[dict]) -> dict:
    """Which episode seeds a report covers and whether they are held out (envs.heldout)."""
    seeds = [e["seed"] for e in episodes]
    if not seeds:
        return {"range": "none", "first": None, "last": None}
    return {"range": seed_range_name(seeds), "first": min(seeds), "last": max(seeds)}


def paired_vs_first(mine: list[dict], first: list[dict]) -> dict:
    """Success (and declutter) rate of one column minus the first's over the episodes both
    ran, with a paired bootstrap 95% interval (``flowgrasp.stats``)."""
    by_seed = {e["seed"]: e for e in first}
    both = [(e, by_seed[e["seed"]]) for e in mine if e["seed"] in by_seed]
    if not both:
        return {}

    def counts(e: dict) -> tuple[int, int, int]:
        ok = sum(a["outcome"] == "SUCCESS" for a in e["attempts"])
        return ok, len(e["attempts"]), e["placed"]

    a = np.array([counts(x) for x, _ in both])
    b = np.array([counts(y) for _, y in both])
    return {
        "success_rate": paired_rate_difference(a[:, 0], a[:, 1], b[:, 0], b[:, 1]),
        "declutter_rate": paired_rate_difference(a[:, 0], a[:, 2], b[:, 0], b[:, 2]),
    }


def run(cfg: EvalGraspConfig) -> int:
    from flowgrasp.reports import write_grasp_plot

    out_json = cfg.json or Path("runs/eval_grasp") / f"{cfg.scene}.json"
    out_json.parent.mkdir(parents=True, exist_ok=True)
    records_path = out_json.with_suffix(".records.jsonl")
    outputs = (records_path, out_json, out_json.with_suffix(".md"), out_json.with_suffix(".png"))
    if cfg.overwrite:
        fingerprint.discard(*outputs)
    records = read_records(records_path)
    columns = _columns(cfg)
    # The checkpoint is hashed once (it is the same file for every learned column).
    learned = any(col[1] == "rfm" for col in columns)
    digest = fingerprint.checkpoint_sha256(cfg.checkpoint) if learned else None
    prints = {col: column_fingerprint(cfg, col, digest) for col in columns}
    for col in columns:  # every column is checked before any episode runs
        fingerprint.check_resume(
            records, column=_name(col), fingerprint=prints[col], path=records_path
        )
    with append_records(records_path) as sink:
        for col in columns:
            done = {r["seed"] for r in records if r["column"] == _name(col)}
            jobs = _jobs(cfg, col, prints[col], done)
            bar = tqdm(
                total=cfg.episodes, initial=cfg.episodes - len(jobs), desc=_name(col), unit="ep"
            )
            with WorkerPool(
                run_job, workers=min(cfg.workers, max(len(jobs), 1)), describe=EpisodeJob.describe
            ) as pool:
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
        if col != columns[0]:
            reports[_name(col)]["vs_first"] = paired_vs_first(
                per_column[col], per_column[columns[0]]
            )
    payload = reports[_name(columns[0])] if len(columns) == 1 else {"columns": reports}
    out_json.write_text(json.dumps(payload, indent=2))
    table = grasp_table(reports, scene=cfg.scene)
    out_json.with_suffix(".md").write_text(table + "\n")
    write_grasp_plot(reports, out_json.with_suffix(".png"))
    print(table)
    print(f"wrote {out_json}, {out_json.with_suffix('.md')}, {out_json.with_suffix('.png')}")
    return 0


def grasp_table(reports: dict[str, dict], *, scene: str) -> str:
    """Markdown: rows are overall and per-category rates, failure counts and timings."""
    names = list(reports)
    rows = [
        ["success rate (%)"]
        + [_rate(r["success_rate"], r["success_ci95"]) for r in reports.values()]
    ]
    if scene == "clutter":
        rows.append(
            ["declutter rate (%)"]
            + [_rate(r["declutter_rate"], r["declutter_ci95"]) for r in reports.values()]
        )
    if len(reports) > 1:
        metrics = ["success_rate"] + (["declutter_rate"] if scene == "clutter" else [])
        for metric in metrics:
            rows.append(
                [f"{metric.split('_')[0]} minus first (paired 95%)"]
                + [_paired(r.get("vs_first", {}).get(metric)) for r in reports.values()]
            )
    rows.append(["attempts"] + [str(r["attempts"]) for r in reports.values()])
    rows.append(["episode seeds"] + [_seeds(r.get("seeds")) for r in reports.values()])
    categories = sorted({c for r in reports.values() for c in r["per_category"]})
    for c in categories:
        cells = []
        for r in reports.values():
            s = r["per_category"].get(c)
            cells.append(
                "-" if s is None else f"{s['success_rate']:.1f} ({s['successes']}/{s['attempts']})"
            )
        rows.append([f"{c} (%)"] + cells)
    outcomes = sorted({o for r in reports.values() for o in r["failures"]})
    for o in outcomes:
        rows.append([f"failures: {o}"] + [str(r["failures"].get(o, 0)) for r in reports.values()])
    if any(r.get("knocked_off") for r in reports.values()):
        rows.append(
            ["objects knocked off the table"]
            + [str(r.get("knocked_off", 0)) for r in reports.values()]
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
