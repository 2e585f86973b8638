"""Plots of the evaluation reports (matplotlib, written next to the JSON summaries)."""

from __future__ import annotations

import json
import sys
from collections.abc import Callable
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen first)
import numpy as np  # noqa: E402


def read_records(path: Path) -> list[dict]:
    """The JSON lines of an evaluation's record file; a last line cut short by a killed run
    is dropped (its item is simply run again)."""
    if not path.is_file():
        return []
    records = []
    lines = [line for line in path.read_text().splitlines() if line.strip()]
    for k, line in enumerate(lines):
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            if k != len(lines) - 1:
                raise ValueError(f"{path}: line {k + 1} is not valid JSON") from None
    return records


def append_records(path: Path):
    """``path`` opened for appending records, first cutting off a last line that a killed
    run left unfinished (so new records never merge into it)."""
    if path.is_file():
        data = path.read_bytes()
        if data and not data.endswith(b"\n"):
            path.write_bytes(data[: data.rfind(b"\n") + 1])
    return path.open("a")


def write_plots_or_warn(write: Callable[[], object], what: str) -> bool:
    """Run ``write`` (a plot of finished results) and report a failure as a warning line
    on stderr instead of raising: the records, JSON and table are already written, so a
    plot must not turn finished work into a failed command. True if it was written."""
    try:
        write()
    except Exception as err:  # noqa: BLE001  (any plotting error: the results stand)
        print(
            f"warning: the {what} could not be drawn ({type(err).__name__}: {err}); "
            "the records, JSON and table are complete",
            file=sys.stderr,
        )
        plt.close("all")
        return False
    return True


def _cdf(ax, values: np.ndarray, label: str) -> None:
    values = np.sort(values)
    ax.plot(values, np.arange(1, len(values) + 1) / len(values), label=label)


def write_pose_plots(records: list[dict], summaries: dict, stem: Path) -> list[Path]:
    """Rotation- and translation-error CDFs per category (a line per column) and, when the
    columns sweep the number of candidates, the candidates curve. Returns the files."""
    written = []
    categories = sorted({r["category"] for r in records})
    for key, scale, unit, limit in (
        ("rotation_error_rad", 180 / np.pi, "deg", 30.0),
        ("translation_error_m", 100.0, "cm", 5.0),
    ):
        fig, axes = plt.subplots(
            1, len(categories), figsize=(3.2 * len(categories), 3), squeeze=False
        )
        for ax, category in zip(axes[0], categories):
            for column in summaries:
                vals = [
                    r[key] * scale
                    for r in records
                    if r["column"] == column and r["category"] == category
                ]
                if vals:
                    _cdf(ax, np.asarray(vals), column)
            ax.set_title(category)
            ax.set_xlim(0, limit)
            ax.set_ylim(0, 1)
            ax.set_xlabel(f"error ({unit})")
            ax.grid(alpha=0.3)
        axes[0][0].set_ylabel("fraction of objects")
        axes[0][-1].legend(fontsize=7, loc="lower right")
        fig.tight_layout()
        path = stem.parent / f"{stem.name}_{key.split('_')[0]}_cdf.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    first = next(iter(summaries.values()))
    sweep = {
        s["num_candidates"]: s
        for s in summaries.values()
        if s["checkpoint"] == first["checkpoint"]
        and s["fusion"] == first["fusion"]
        and s.get("refine_boxes") == first.get("refine_boxes")
    }
    if len(sweep) >= 2:
        counts = sorted(sweep)
        fig, (ax, ax_cat) = plt.subplots(1, 2, figsize=(9, 3.2))
        for metric in ("5deg2cm", "10deg2cm", "10deg5cm", "iou50"):
            ax.plot(counts, [sweep[c]["mean"][metric] for c in counts], marker="o", label=metric)
        ax.set_ylabel("percent (mean over categories)")
        # The mean hides a category whose modes need many candidates (the box's four).
        for category in sweep[counts[0]]["per_category"]:
            ax_cat.plot(
                counts,
                [sweep[c]["per_category"][category]["5deg2cm"] for c in counts],
                marker="o",
                label=category,
            )
        ax_cat.set_ylabel("5deg2cm per category (%)")
        for a in (ax, ax_cat):
            a.set_xscale("log")
            a.set_xticks(counts, [str(c) for c in counts])
            a.set_xlabel("pose candidates per object")
            a.grid(alpha=0.3)
            a.legend(fontsize=8)
        fig.tight_layout()
        path = stem.parent / f"{stem.name}_candidates.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


def write_grasp_plot(per_column: dict[str, dict], path: Path) -> Path:
    """Bar plot of the success rate per category (GSR, over the grasps executed, for rounds
    of several objects), a bar group per category and a bar per column, with the 95% Wilson
    intervals as error bars."""
    columns = list(per_column)
    categories = sorted({c for s in per_column.values() for c in s["per_category"]})
    rounds = any(s.get("scene", "single") != "single" for s in per_column.values())
    metric = "grasp_success_rate" if rounds else "success_rate"
    interval = metric.replace("rate", "ci95")
    width = 0.8 / max(len(columns), 1)
    fig, ax = plt.subplots(figsize=(1.4 * len(categories) + 2, 3.4))
    for k, column in enumerate(columns):
        stats = [per_column[column]["per_category"].get(c) for c in categories]
        stats = [s if s and metric in s else None for s in stats]
        rates = [s[metric] if s else 0.0 for s in stats]
        lo = [s[metric] - s[interval][0] if s else 0.0 for s in stats]
        hi = [s[interval][1] - s[metric] if s else 0.0 for s in stats]
        x = np.arange(len(categories)) + (k - (len(columns) - 1) / 2) * width
        ax.bar(x, rates, width, yerr=[lo, hi], capsize=2, label=column)
    ax.set_xticks(np.arange(len(categories)), categories)
    ax.set_ylabel("grasp success, GSR (%)" if rounds else "grasp success (%)")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=8, loc="lower right")
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
