"""The markdown report of `flowgrasp eval-pose`: the tables of its JSON summary."""

from __future__ import annotations

from pathlib import Path

from perception.evaluation.metrics import markdown_table

PAIRED_METRICS = ("5deg2cm", "10deg5cm", "iou75", "rot_err_deg")
"""Metrics whose column-minus-first differences the report gives with intervals."""
TABLE_METRICS = (
    "iou25",
    "iou50",
    "iou75",
    "5deg2cm",
    "5deg5cm",
    "10deg2cm",
    "10deg5cm",
    "rot_err_deg",
    "trans_err_cm",
    "size_err_cm",
    "size_err_pct",
)


def write_pose_markdown(
    summaries: dict[str, dict], set_name: str, symmetric: list[str], path: Path
) -> str:
    """Write the report of the per-column ``summaries`` (the JSON entries; the first column
    is the reference of the paired differences) to ``path``; ``symmetric`` names the
    categories with a symmetry. -> the main table (mean over categories)."""
    first = next(iter(summaries))
    table = markdown_table(
        {name: s["mean"] | {"fps": s["fps"]} for name, s in summaries.items()},
        metrics=(*TABLE_METRICS, "fps"),
    )
    md = [
        f"# Pose benchmark, set `{set_name}` ({summaries[first]['num_objects']} objects)",
        "",
        "Mean over categories.",
        "",
        table,
    ]
    shown = [c for c in summaries[first]["per_category"] if c in symmetric]
    if shown:
        md += [
            "",
            f"Mean over the symmetric categories ({', '.join(shown)}).",
            "",
            markdown_table(
                {name: s["mean_symmetric"] for name, s in summaries.items()},
                metrics=TABLE_METRICS,
            ),
        ]
    if len(summaries) > 1:
        md += [
            "",
            f"Each column minus `{first}` on the same objects (a stratified paired bootstrap, "
            "95% interval; an interval over 0 is a tie at this sample size).",
            "",
            _paired_table(summaries),
        ]
    for name, s in summaries.items():
        md += [
            "",
            f"## {name}: per category",
            "",
            markdown_table(s["per_category"] | {"mean": s["mean"]}, metrics=TABLE_METRICS),
        ]
    path.write_text("\n".join(md) + "\n")
    return table


def _paired_table(summaries: dict[str, dict]) -> str:
    names = [n for n, s in summaries.items() if "vs_first" in s]
    lines = ["| difference | " + " | ".join(names) + " |", "|---|" + "---:|" * len(names)]
    for metric in PAIRED_METRICS:
        cells = []
        for n in names:
            d = summaries[n]["vs_first"][metric]
            cells.append(f"{d['diff']:+.1f} [{d['ci95'][0]:+.1f}, {d['ci95'][1]:+.1f}]")
        lines.append(f"| {metric} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
