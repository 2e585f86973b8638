"""Category-head evaluation: known objects of a split, rendered known and out-of-category ones.

``python -m flowgrasp.eval.eval_category`` (or ``run(EvalCategoryConfig(...))``) scores the
head stored beside ``checkpoint`` with ``perception.category.evaluation.evaluate_categories`` on

- the split's objects (by default the validation split's report half, never fitted on);
- single-object renders of known categories (``envs.object_views``: one object, random
  viewpoint, depth noise), the in-distribution counterpart of the OOD renders, so that the
  rejection of known and unknown objects is compared under the same rendering;
- single-object renders of every OOD family (``envs.ood_shapes``).

Seeds: ``stream='heldout'`` (the default, for reported figures) renders test-stream instances
from ``envs.heldout.HELDOUT_INSTANCE_OFFSET`` on with scene seeds from
``HELDOUT_FIRST_SEED``; ``'dev'`` renders train-stream instances (what the head's design
was looked at with). The head's thresholds are fitted on in-distribution validation objects
only, so no OOD family, in either stream, was fitted on. Writes ``summary.json`` and
``summary.md`` to ``out``.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal

from envs.categories import CATEGORY_NAMES, instance_seed, make_instance
from envs.heldout import HELDOUT_FIRST_SEED, HELDOUT_INSTANCE_OFFSET
from envs.object_views import render_object_points
from envs.ood_shapes import OOD_FAMILIES, make_ood_instance
from perception.category.evaluation import evaluate_categories
from perception.estimator import PoseEstimator
from perception.shipped import SHIPPED_CHECKPOINT

KNOWN_RENDERS = "known (rendered)"
"""The entry of the OOD table that holds the rendered known-category objects."""


@dataclass(frozen=True)
class EvalCategoryConfig:
    """Options of the category-head evaluation."""

    checkpoint: str = str(SHIPPED_CHECKPOINT)
    """Pose checkpoint with its category head beside it."""
    split_dir: str = "data/val"
    """Split of known-category objects (shard format)."""
    half: Literal["all", "fit", "report"] = "report"
    """Objects of the split scored: the validation report half is never fitted on."""
    families: tuple[str, ...] = OOD_FAMILIES
    """OOD families rendered."""
    per_family: int = 100
    """Renders per OOD family."""
    known_per_category: int = 40
    """Renders per known category (0: none)."""
    stream: Literal["heldout", "dev"] = "heldout"
    """Instance and scene seeds: held-out (reported figures) or development."""
    seed: int = 0
    """Seed of the classifier's subsampling."""
    out: str = "runs/eval_category"
    """Directory of summary.json and summary.md."""
    cache_dir: str | None = None
    """Object mesh cache (default: $FLOWGRASP_CACHE, else ~/.cache/flowgrasp/objects)."""


def _instance_seed(cfg: EvalCategoryConfig, index: int) -> int:
    if cfg.stream == "heldout":
        return instance_seed("test", HELDOUT_INSTANCE_OFFSET + index)
    return instance_seed("train", index)


def _render(cfg: EvalCategoryConfig, instances, salt: int) -> list:
    base = HELDOUT_FIRST_SEED if cfg.stream == "heldout" else 0
    clouds = render_object_points(instances, seed=base + salt, cache_dir=cfg.cache_dir)
    return [c for c in clouds if c is not None]


def run(cfg: EvalCategoryConfig) -> dict:
    """Renders, classifies and writes the summary; returns it."""
    estimator = PoseEstimator.from_checkpoint(cfg.checkpoint)
    ood = {}
    for k, family in enumerate(cfg.families):
        instances = [
            make_ood_instance(family, _instance_seed(cfg, i)) for i in range(cfg.per_family)
        ]
        ood[family] = _render(cfg, instances, 1 + k)
    if cfg.known_per_category > 0:
        known = [
            make_instance(name, _instance_seed(cfg, i))
            for name in CATEGORY_NAMES
            for i in range(cfg.known_per_category)
        ]
        ood[KNOWN_RENDERS] = _render(cfg, known, 0)
    result = evaluate_categories(estimator, cfg.split_dir, ood, half=cfg.half, seed=cfg.seed)
    # Objects are cut out by their true masks: this scores the head alone (eval-perception
    # scores it behind the predicted segmentation).
    summary = {"config": asdict(cfg), "perception": "oracle masks", **result}
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out / "summary.md").write_text(markdown(summary))
    return summary


def markdown(summary: dict) -> str:
    """The summary as markdown tables (percentages)."""
    cfg = summary["config"]
    lines = [
        f"# Category head: {cfg['split_dir']} ({cfg['half']} half), {cfg['stream']} renders",
        "",
        "| objects | accuracy | accuracy (accepted) | top-1 | rejected | ECE | ECE (T = 1) |",
        "|---|---|---|---|---|---|---|",
        "| {} | {:.1f} | {:.1f} | {:.1f} | {:.1f} | {:.2f} | {:.2f} |".format(
            summary["num_objects"],
            *(100 * summary[k] for k in ("accuracy", "accuracy_accepted", "accuracy_top1")),
            100 * summary["rejection_rate"],
            100 * summary["ece"],
            100 * summary["ece_uncalibrated"],
        ),
        "",
        "Confusion (rows: truth, columns: prediction)",
        "",
        "| | " + " | ".join(summary["confusion"]["columns"]) + " |",
        "|---" * (1 + len(summary["confusion"]["columns"])) + "|",
    ]
    for row, counts in zip(summary["confusion"]["rows"], summary["confusion"]["counts"]):
        lines.append(f"| {row} | " + " | ".join(str(c) for c in counts) + " |")
    lines += ["", "| renders | n | rejected | AUROC | accepted as |", "|---|---|---|---|---|"]
    for family, r in summary["ood"].items():
        accepted = ", ".join(f"{c} {n}" for c, n in r["predicted"].items() if c != "unknown")
        lines.append(
            f"| {family} | {r['num']} | {100 * r['rejection_rate']:.1f} | {r['auroc']:.3f} | "
            f"{accepted or '-'} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m flowgrasp.eval.eval_category", description=__doc__
    )
    defaults = EvalCategoryConfig()
    for name in ("checkpoint", "split_dir", "half", "stream", "out"):
        parser.add_argument(f"--{name.replace('_', '-')}", default=getattr(defaults, name))
    parser.add_argument("--per-family", type=int, default=defaults.per_family)
    parser.add_argument("--known-per-category", type=int, default=defaults.known_per_category)
    args = parser.parse_args(argv)
    summary = run(EvalCategoryConfig(**vars(args)))
    print(markdown(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
