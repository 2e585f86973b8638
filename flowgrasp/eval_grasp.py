"""`flowgrasp eval-grasp`: grasp success rate of seeded pick episodes, in worker processes.

``--scene single``: N one-object episodes, spread evenly over the categories.
``--scene clutter``: N rounds of 5 objects, picked until the table is clear or two picks in a
row fail (as in VGN / GIGA). Every finished episode is appended to ``OUT.records.jsonl``; a
rerun skips the episodes already there, so an interrupted evaluation resumes and loses
nothing, and the same seeds give the same results.
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from tqdm import tqdm

from flowgrasp.pipeline import DEFAULT_CHECKPOINT, Attempt, Pipeline, PipelineConfig
from flowgrasp.reports import append_records, read_records

STAGES = ("render", "estimate", "plan", "execute")


@dataclass(frozen=True)
class EvalGraspConfig:
    """Options of `flowgrasp eval-grasp`."""

    scene: Literal["single", "clutter"] = "single"
    """'single' (one object an episode) or 'clutter' (rounds of ``objects`` objects)."""
    planner: str = "robust"
    """Grasp planner of the first column: 'robust', 'mean', 'oracle' or 'random'."""
    estimator: Literal["rfm", "icp", "oracle"] = "rfm"
    """Pose estimator of the first column."""
    compare: tuple[str, ...] = ()
    """Further columns as PLANNER:ESTIMATOR, e.g. mean:rfm oracle:rfm robust:icp."""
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


def _columns(cfg: EvalGraspConfig) -> list[tuple[str, str]]:
    cols = [(cfg.planner, cfg.estimator)]
    for spec in cfg.compare:
        planner, sep, estimator = spec.partition(":")
        if not sep or estimator not in ("rfm", "icp", "oracle"):
            raise SystemExit(
                f"--compare entries are PLANNER:ESTIMATOR (rfm|icp|oracle), got {spec!r}"
            )
        cols.append((planner, estimator))
    if len(set(cols)) != len(cols):
        raise SystemExit(f"columns must be distinct, got {cols}")
    return cols


def _name(col: tuple[str, str]) -> str:
    return f"{col[0]}:{col[1]}"


def wilson(successes: int, trials: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a rate, in percent."""
    if trials == 0:
        return (0.0, 100.0)
    phat = successes / trials
    denom = 1 + z * z / trials
    centre = (phat + z * z / (2 * trials)) / denom
    half = z * math.sqrt(phat * (1 - phat) / trials + z * z / (4 * trials * trials)) / denom
    return (100 * max(0.0, centre - half), 100 * min(1.0, centre + half))


def _category_of_episode(cfg: EvalGraspConfig, k: int) -> str | None:
    from envs.categories import CATEGORY_NAMES

    names = cfg.categories or CATEGORY_NAMES
    return names[k % len(names)] if cfg.scene == "single" else None


_WORKER: dict = {}


def _episode(job: tuple[EvalGraspConfig, tuple[str, str], int]) -> dict:
    """Run one episode in a worker; the pipeline (estimator, kinematics) is built once."""
    import torch

    cfg, col, k = job
    torch.set_num_threads(1)
    if _WORKER.get("col") != col:
        _WORKER["col"] = col
        _WORKER["pipeline"] = Pipeline(
            PipelineConfig(
                estimator=col[1],
                checkpoint=cfg.checkpoint,
                planner=col[0],
                num_candidates=cfg.num_candidates,
            )
        )
    pipeline: Pipeline = _WORKER["pipeline"]
    seed = cfg.seed + k
    attempts, placed = pipeline.run_episode(
        seed,
        kind=cfg.scene,
        num_objects=cfg.objects,
        category=_category_of_episode(cfg, k),
    )
    return {
        "column": _name(col),
        "episode": k,
        "seed": seed,
        "placed": placed,
        "attempts": [a.to_dict() for a in attempts],
    }


def summarise(episodes: list[dict], *, scene: str, planner: str, estimator: str) -> dict:
    """The report of one column from its episode records."""
    attempts = [Attempt(**a) for e in episodes for a in e["attempts"]]
    successes = sum(a.success for a in attempts)
    placed = sum(e["placed"] for e in episodes)
    per_category = {}
    for category in sorted({a.category for a in attempts}):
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
        "timing_ms": timing,
    }


def _read(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    return read_records(path)


def run(cfg: EvalGraspConfig) -> int:
    from envs.categories import get_category
    from flowgrasp.reports import write_grasp_plot

    if cfg.episodes < 1 or cfg.workers < 1:
        raise SystemExit("--episodes and --workers must be at least 1")
    for name in cfg.categories:
        get_category(name)
    out_json = cfg.json or Path("runs/eval_grasp") / f"{cfg.scene}.json"
    out_json.parent.mkdir(parents=True, exist_ok=True)
    records_path = out_json.with_suffix(".records.jsonl")
    records = _read(records_path)
    columns = _columns(cfg)
    with append_records(records_path) as sink:
        for col in columns:
            done = {r["episode"] for r in records if r["column"] == _name(col)}
            jobs = [(cfg, col, k) for k in range(cfg.episodes) if k not in done]
            bar = tqdm(total=cfg.episodes, initial=len(done), desc=_name(col), unit="ep")
            ctx = mp.get_context("spawn")
            with ctx.Pool(min(cfg.workers, max(len(jobs), 1))) as pool:
                for rec in pool.imap_unordered(_episode, jobs):
                    records.append(rec)
                    sink.write(json.dumps(rec) + "\n")
                    sink.flush()
                    bar.update(1)
            bar.close()
    reports = {}
    for col in columns:
        mine = sorted(
            (r for r in records if r["column"] == _name(col) and r["episode"] < cfg.episodes),
            key=lambda r: r["episode"],
        )
        reports[_name(col)] = summarise(mine, scene=cfg.scene, planner=col[0], estimator=col[1])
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
    rows.append(["attempts"] + [str(r["attempts"]) for r in reports.values()])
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


def _rate(rate: float, ci: tuple[float, float]) -> str:
    return f"{rate:.1f} [{ci[0]:.1f}, {ci[1]:.1f}]"
