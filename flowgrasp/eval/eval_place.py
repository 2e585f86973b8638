"""`flowgrasp eval-place`: pick-and-place success over seeded single-object episodes.

Episode k (seed ``seed + k``) places one object of the categories in turn at the target
`flowgrasp place` draws from its seed (``flowgrasp.place.place_target``: a spot on the
table, the yaw fixed for mugs and boxes). Each column is a planner (the first
``--planner``, then ``--compare``), run on the same seeds; an episode succeeds when the
object ends upright within 2 cm and 10 degrees of the target (``envs.place.judge_place``,
symmetry-aware). Reported per column: the place rate with its Wilson interval, the rate
given a held pick, per category, the outcomes, and each column minus the first, paired
over the episodes. Records are written as they are made (one JSON line each, with the
settings' fingerprint) and a rerun resumes them; other settings are refused.

``--backend ray [--ray-address auto|HOST:PORT] [--workers N]`` runs the episodes on the
actors of a Ray cluster (``flowgrasp.eval.ray_pool``), one task an episode, each actor
keeping its column's pipeline and PyBullet scene between episodes; the driver stamps and
appends each record as it comes, so the records file, its resume and the summary are the
local run's (the same records, their wall times apart).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flowgrasp.eval import fingerprint
from flowgrasp.eval.episodes import pipeline_fingerprint
from flowgrasp.eval.reports import append_records, read_records
from flowgrasp.eval.stats import paired_rate_difference, wilson
from flowgrasp.options import BackendOptions, PipelineOptions, check_output_file, check_seed
from flowgrasp.pipeline import Pipeline, PipelineConfig

__all__ = ["EvalPlaceConfig", "run", "summarise"]

PLACE_SETTINGS_VERSION = 2
"""Bumped when the place planner's or executor's defaults change (records made before are
then refused)."""


@dataclass(frozen=True)
class EvalPlaceConfig(PipelineOptions, BackendOptions):
    """Options of `flowgrasp eval-place`: the pipeline's (``flowgrasp.options.PipelineOptions``;
    its planner is the first column's), where the episodes run (``BackendOptions``: this
    process, or a Ray cluster's actors) and these."""

    episodes: int = 30
    """Episodes per column."""
    seed: int = 0
    """Episode k uses scene seed ``seed + k`` (published figures: 1,000,000+)."""
    categories: tuple[str, ...] = ()
    """The categories the episodes cycle through (default: all)."""
    compare: tuple[str, ...] = ()
    """Further columns, by planner: e.g. mean (the fused pose), oracle (the true pose, an
    explicit oracle)."""
    any_yaw: bool = False
    """Only upright at the position counts, whatever the category."""
    in_hand_look: bool = False
    """Look at each held object once lifted and plan its place from that estimate
    (``flowgrasp.place.look_in_hand``)."""
    json: Path | None = None
    """Summary file; default runs/eval_place/place.json (records and table beside it)."""
    overwrite: bool = False
    """Discard the records already there and start afresh."""
    workers: int | None = None
    """--backend ray: Ray actors (one CPU each, each keeping its pipeline and simulation
    between episodes); default: one per CPU of the cluster. The local backend runs the
    episodes in this process."""

    def __post_init__(self) -> None:
        super().__post_init__()
        self.check_backend()
        if self.workers is not None:
            if self.backend != "ray":
                raise ValueError("--workers counts Ray actors; it needs --backend ray")
            if self.workers < 1:
                raise ValueError(f"--workers must be at least 1, got {self.workers}")
        if self.episodes < 1:
            raise ValueError(f"--episodes must be at least 1, got {self.episodes}")
        check_seed(self.seed, span=self.episodes)
        from envs.categories import get_category
        from grasping.planners import planner_class

        for name in self.categories:
            get_category(name)
        columns = (self.planner, *self.compare)
        if len(set(columns)) != len(columns):
            raise ValueError(f"columns must be distinct planners, got {list(columns)}")
        for name in columns:
            planner_class(name)  # an unknown name fails here
            PipelineConfig.of(self, planner=name)
        if self.json is not None and Path(self.json).is_dir():
            raise ValueError(f"--json {self.json} is a directory; name the summary file")
        check_output_file(self.json, flag="--json")


def _categories(cfg: EvalPlaceConfig) -> tuple[str, ...]:
    from envs.categories import CATEGORY_NAMES

    return tuple(cfg.categories or CATEGORY_NAMES)


def column_fingerprint(cfg: EvalPlaceConfig, planner: str, checkpoint_sha256: str | None) -> dict:
    """What decides a column's records: the seeds, the categories, the target rule, the
    place code's version and the pipeline's settings."""
    return {
        "seed": cfg.seed,
        "categories": list(_categories(cfg)),
        "any_yaw": cfg.any_yaw,
        **({"in_hand_look": True} if cfg.in_hand_look else {}),
        "place_settings": PLACE_SETTINGS_VERSION,
        **pipeline_fingerprint(PipelineConfig.of(cfg, planner=planner), checkpoint_sha256),
    }


def summarise(records: list[dict]) -> dict:
    """One column's rates: placed / episodes with the Wilson interval, placed / held picks,
    per category, and the outcomes."""
    placed = [r["place"]["outcome"] == "PLACED" for r in records]
    picked = [r["place"]["outcome"] != "NOT_PICKED" for r in records]
    n, k, held = len(records), int(sum(placed)), int(sum(picked))
    outcomes: dict[str, int] = {}
    per_category: dict[str, dict] = {}
    for r, ok in zip(records, placed):
        outcomes[r["place"]["outcome"]] = outcomes.get(r["place"]["outcome"], 0) + 1
        c = per_category.setdefault(r["category"], {"episodes": 0, "placed": 0})
        c["episodes"] += 1
        c["placed"] += int(ok)
    for c in per_category.values():
        c["rate"] = 100.0 * c["placed"] / c["episodes"]
    return {
        "episodes": n,
        "placed": k,
        "place_rate": 100.0 * k / n if n else float("nan"),
        "place_ci95": list(wilson(k, n)) if n else [float("nan")] * 2,
        "held_picks": held,
        "place_rate_given_held": 100.0 * k / held if held else float("nan"),
        "per_category": dict(sorted(per_category.items())),
        "outcomes": dict(sorted(outcomes.items())),
    }


def _table(reports: dict[str, dict]) -> str:
    names = list(reports)
    rows = [
        "| " + " | ".join(["place"] + names) + " |",
        "|---" * (len(names) + 1) + "|",
    ]

    def row(label, cell):
        rows.append("| " + " | ".join([label] + [cell(reports[n]) for n in names]) + " |")

    row(
        "placed (%)",
        lambda r: f"{r['place_rate']:.1f} [{r['place_ci95'][0]:.1f}, {r['place_ci95'][1]:.1f}]",
    )
    row("placed of held picks (%)", lambda r: f"{r['place_rate_given_held']:.1f}")
    row(
        "minus first (paired 95%)",
        lambda r: (
            "-"
            if "vs_first" not in r
            else (
                f"{r['vs_first']['diff']:+.1f} [{r['vs_first']['ci95'][0]:+.1f}, "
                f"{r['vs_first']['ci95'][1]:+.1f}]"
            )
        ),
    )
    cats = sorted({c for r in reports.values() for c in r["per_category"]})
    for c in cats:
        row(
            f"{c} (%)",
            lambda r, c=c: (
                f"{r['per_category'][c]['rate']:.1f} ({r['per_category'][c]['placed']}/"
                f"{r['per_category'][c]['episodes']})"
                if c in r["per_category"]
                else "-"
            ),
        )
    outs = sorted({o for r in reports.values() for o in r["outcomes"]})
    for o in outs:
        row(o, lambda r, o=o: str(r["outcomes"].get(o, 0)))
    return "\n".join(rows)


@dataclass(frozen=True)
class PlaceJob:
    """One episode of one column, as a worker runs it."""

    cfg: EvalPlaceConfig
    column: str
    episode: int
    seed: int
    category: str

    def describe(self) -> str:
        return f"{self.column} episode {self.episode} (seed {self.seed}, {self.category})"


def play_episode(pipeline: Pipeline, job: PlaceJob) -> dict:
    """``job``'s episode on ``pipeline`` (its column's): the record without its stamp."""
    from flowgrasp.place import pick_and_place, place_target

    result = pick_and_place(
        pipeline,
        job.seed,
        category=job.category,
        target_of=lambda cat, xy: place_target(job.seed, cat, xy, any_yaw=job.cfg.any_yaw),
        in_hand_look=job.cfg.in_hand_look,
    )
    return {"column": job.column, "episode": job.episode, **result}


_worker: dict = {}
"""Per process (a Ray actor): the settings and column of the pipeline it keeps, and the
pipeline."""


def run_place_job(job: PlaceJob) -> dict:
    """A worker's episode: its column's pipeline built once per process (again when the
    column or the settings change) and kept between episodes."""
    import torch

    torch.set_num_threads(1)
    key = (job.cfg, job.column)
    if _worker.get("key") != key:
        old = _worker.get("pipeline")
        if old is not None and old.scene is not None:
            old.scene.close()
        _worker["key"] = key
        _worker["pipeline"] = Pipeline(PipelineConfig.of(job.cfg, planner=job.column))
    return play_episode(_worker["pipeline"], job)


def run(cfg: EvalPlaceConfig) -> int:
    import torch
    from tqdm import tqdm

    out, records_path = fingerprint.output_paths(
        cfg.json, "runs/eval_place/place.json", overwrite=cfg.overwrite
    )
    records = read_records(records_path)
    learned = cfg.estimator == "rfm"
    digest = fingerprint.checkpoint_sha256(cfg.checkpoint) if learned else None
    columns = (cfg.planner, *cfg.compare)
    prints = {c: column_fingerprint(cfg, c, digest) for c in columns}
    for c in columns:
        fingerprint.check_resume(records, column=c, fingerprint=prints[c], path=records_path)
    torch.set_num_threads(1)
    names = _categories(cfg)
    seeds = [cfg.seed + k for k in range(cfg.episodes)]
    jobs = []
    for c in columns:
        done = {r["seed"] for r in records if r["column"] == c}
        jobs += [
            PlaceJob(cfg, c, s - cfg.seed, s, names[(s - cfg.seed) % len(names)])
            for s in seeds
            if s not in done
        ]
    with append_records(records_path) as sink:

        def write(result: dict) -> None:
            record = fingerprint.stamp(result, prints[result["column"]])
            records.append(record)
            sink.write(json.dumps(record) + "\n")
            sink.flush()

        if cfg.backend == "ray" and jobs:
            from flowgrasp.eval.ray_pool import run_all

            run_all(
                run_place_job,
                jobs,
                lambda job, result: write(result),
                address=cfg.ray_address,
                workers=cfg.workers,
                describe=PlaceJob.describe,
                unit="episode",
            )
        for c in columns if cfg.backend == "local" else ():
            mine = [j for j in jobs if j.column == c]
            if not mine:
                continue
            pipeline = Pipeline(PipelineConfig.of(cfg, planner=c))
            try:
                for job in tqdm(mine, desc=c, unit="ep"):
                    write(play_episode(pipeline, job))
            finally:
                if pipeline.scene is not None:
                    pipeline.scene.close()
    reports, successes = {}, {}
    for c in columns:
        mine = {r["seed"]: r for r in records if r["column"] == c and r["seed"] in set(seeds)}
        ordered = [mine[s] for s in seeds if s in mine]
        reports[c] = summarise(ordered)
        successes[c] = {r["seed"]: int(r["place"]["outcome"] == "PLACED") for r in ordered}
    first = columns[0]
    for c in columns[1:]:
        both = [s for s in seeds if s in successes[c] and s in successes[first]]
        if both:
            ones = np.ones(len(both))
            reports[c]["vs_first"] = paired_rate_difference(
                [successes[c][s] for s in both], ones, [successes[first][s] for s in both], ones
            )
    out.write_text(json.dumps({"columns": reports}, indent=2))
    table = _table(reports)
    out.with_suffix(".md").write_text(table + "\n")
    print(table)
    print(f"wrote {out}, {out.with_suffix('.md')} and {records_path}")
    return 0
