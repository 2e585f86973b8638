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
from flowgrasp.options import PipelineOptions, check_output_file, check_seed
from flowgrasp.pipeline import Pipeline, PipelineConfig

__all__ = ["EvalPlaceConfig", "run", "summarise"]

PLACE_SETTINGS_VERSION = 2
"""Bumped when the place planner's or executor's defaults change (records made before are
then refused)."""


@dataclass(frozen=True)
class EvalPlaceConfig(PipelineOptions):
    """Options of `flowgrasp eval-place`: the pipeline's (``flowgrasp.options.PipelineOptions``;
    its planner is the first column's) and these."""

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

    def __post_init__(self) -> None:
        super().__post_init__()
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


def run(cfg: EvalPlaceConfig) -> int:
    import torch
    from tqdm import tqdm

    from flowgrasp.place import pick_and_place, place_target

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
    with append_records(records_path) as sink:
        for c in columns:
            done = {r["seed"] for r in records if r["column"] == c}
            todo = [s for s in seeds if s not in done]
            if not todo:
                continue
            pipeline = Pipeline(PipelineConfig.of(cfg, planner=c))
            try:
                for k, seed in tqdm([(s - cfg.seed, s) for s in todo], desc=c, unit="ep"):
                    result = pick_and_place(
                        pipeline,
                        seed,
                        category=names[k % len(names)],
                        target_of=lambda cat, xy, seed=seed: place_target(
                            seed, cat, xy, any_yaw=cfg.any_yaw
                        ),
                        in_hand_look=cfg.in_hand_look,
                    )
                    record = fingerprint.stamp({"column": c, "episode": k, **result}, prints[c])
                    records.append(record)
                    sink.write(json.dumps(record) + "\n")
                    sink.flush()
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
