"""The text panel beside the scene: pose errors, scores, timings and the outcome, as markdown."""

from __future__ import annotations

import numpy as np

from flowgrasp.view.snapshot import Panel, Snapshot

LEGEND = (
    "Colours: candidates and grasps by log-likelihood / robustness, dark purple (low) to "
    "yellow (high); fused pose red, ground truth black, chosen grasp magenta."
)


def outcome_text(panel: Panel) -> str | None:
    """The outcome marked as a success or a failure (where the pipeline says which)."""
    if panel.outcome is None:
        return None
    return {True: "\u2714 ", False: "\u2718 ", None: ""}[panel.success] + panel.outcome


def render_panel(
    snapshot: Snapshot, *, selected: str | None, url: str, port: int, status: str, num_clients: int
) -> str:
    """Markdown for the panel: where the page is served, then one block per pipeline stage."""
    panel = snapshot.panel
    plural = "s" if num_clients != 1 else ""
    blocks = [
        [f"Serving on **{url}** (port {port}) to {num_clients} browser{plural}."],
        [f"**Status:** {status}" + (f" · stage: {panel.stage}" if panel.stage else "")],
        _scene_lines(snapshot),
        _pose_lines(snapshot, selected),
        _grasp_lines(snapshot),
    ]
    if panel.timings_ms:
        blocks.append(
            ["**Timings:** " + ", ".join(f"{k} {v:.0f} ms" for k, v in panel.timings_ms.items())]
        )
    if panel.notes:
        blocks.append([f"{k}: {v}" for k, v in panel.notes.items()])
    if panel.outcome is not None:
        blocks.append([f"**Outcome:** {outcome_text(panel)}"])
    blocks.append([f"_{LEGEND}_"])
    # Two trailing spaces end a markdown line inside a block; a blank line ends a block.
    return "\n\n".join("  \n".join(lines) for lines in blocks)


def _scene_lines(snapshot: Snapshot) -> list[str]:
    n = len(snapshot.objects)
    target = f", target {snapshot.target}" if snapshot.target else ""
    return [f"**Scene:** {n} object{'s' if n != 1 else ''}{target}"]


def _pose_lines(snapshot: Snapshot, selected: str | None) -> list[str]:
    pose = snapshot.pose_of(selected)
    if pose is None:
        return ["**Pose:** no estimate yet"]
    ll = pose.log_likelihoods
    lines = [f"**Pose** of {pose.object_name}: {len(ll)} candidates"]
    finite = ll[np.isfinite(ll)]
    if len(finite):
        lines.append(f"log-likelihood {finite.min():.1f} to {finite.max():.1f}")
    elif len(ll):
        lines.append("no log-likelihoods computed")
    error = snapshot.panel.pose_errors.get(pose.object_name)
    if error is not None:
        lines.append(f"Pose error: {error.rotation_deg:.1f} deg, {error.translation_cm:.2f} cm")
    lines.append("Estimated size: " + " x ".join(f"{100 * s:.1f}" for s in pose.size) + " cm")
    return lines


def _grasp_lines(snapshot: Snapshot) -> list[str]:
    grasps = snapshot.grasps
    if grasps is None:
        return ["**Grasps:** not planned yet"]
    lines = [f"**Grasps:** {len(grasps.scores)} candidates"]
    if len(grasps.scores):
        lines.append(f"best robustness {np.max(grasps.scores):.2f}")
    if grasps.chosen is not None:
        c = grasps.chosen
        lines.append(
            f"chosen #{c}: robustness {grasps.scores[c]:.2f}, width {100 * grasps.widths[c]:.1f} cm"
        )
    return lines
