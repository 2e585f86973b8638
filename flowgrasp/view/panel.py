"""The text panel beside the scene: instances, pose errors, scores, timings and the outcome,
as markdown; and the label text of an instance."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from flowgrasp.view.snapshot import UNKNOWN_CATEGORY, InstanceView, Panel, Snapshot

LEGEND = (
    "Colours: candidates and grasps by log-likelihood / robustness, dark purple (low) to "
    "yellow (high); fused pose red, ground truth black, chosen grasp magenta; instances in "
    "their mask colours, a dark red ball over a category the truth contradicts; in a "
    "tracked sequence, each track's boxes in its own colour."
)
RIGHT_MARK = "\u2713"
WRONG_MARK = "\u2717"


def instance_label(instance: InstanceView) -> str:
    """Category and confidence, and where the truth is known, whether it is right:
    'mug 0.97 \u2713', 'box 0.62 \u2717 (truly can)', 'unknown (best 0.41, truly bowl)'."""
    truth = instance.true_category
    if not instance.known:
        best = f"best {instance.confidence:.2f}" + (f", truly {truth}" if truth else "")
        return f"{UNKNOWN_CATEGORY} ({best})"
    text = f"{instance.category} {instance.confidence:.2f}"
    if truth is None:
        return text
    return f"{text} {WRONG_MARK} (truly {truth})" if instance.wrong else f"{text} {RIGHT_MARK}"


def outcome_text(panel: Panel) -> str | None:
    """The outcome marked as a success or a failure (where the pipeline says which)."""
    if panel.outcome is None:
        return None
    return {True: "\u2714 ", False: "\u2718 ", None: ""}[panel.success] + panel.outcome


def render_panel(
    snapshot: Snapshot,
    *,
    selected: str | None,
    url: str,
    port: int,
    status: str,
    num_clients: int,
    sequence_lines: Sequence[str] = (),
) -> str:
    """Markdown for the panel: where the page is served, then one block per pipeline stage;
    for a tracked frame, ``sequence_lines`` (the frame and its tracks) in place of the
    instances, pose and grasps."""
    panel = snapshot.panel
    plural = "s" if num_clients != 1 else ""
    blocks = [
        [f"Serving on **{url}** (port {port}) to {num_clients} browser{plural}."],
        [f"**Status:** {status}" + (f" · stage: {panel.stage}" if panel.stage else "")],
        _scene_lines(snapshot),
    ]
    if sequence_lines:
        blocks.append(list(sequence_lines))
    else:
        blocks += [
            _instance_lines(snapshot),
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
    return "\n\n".join("  \n".join(lines) for lines in blocks if lines)


def _scene_lines(snapshot: Snapshot) -> list[str]:
    n = len(snapshot.objects)
    target = f", target {snapshot.target}" if snapshot.target else ""
    return [f"**Scene:** {n} object{'s' if n != 1 else ''}{target}"]


def _instance_lines(snapshot: Snapshot) -> list[str]:
    instances = snapshot.instances
    source = snapshot.panel.perception
    if source is None and not instances:
        return []
    by = f" ({source} perception)" if source else ""
    if not instances:
        return [f"**Instances**{by}: none found"]
    counts = [f"{len(instances)} found"]
    wrong = sum(i.wrong for i in instances)
    unknown = sum(not i.known for i in instances)
    if wrong:
        counts.append(f"{wrong} {WRONG_MARK} wrong category")
    if unknown:
        counts.append(f"{unknown} unknown")
    lines = [f"**Instances**{by}: " + ", ".join(counts)]
    for inst in instances:
        # With the objects known, an instance that matches none is a false find.
        matched = inst.object_name or ("matches no object" if snapshot.objects else None)
        lines.append(f"#{inst.id} {instance_label(inst)}" + (f" · {matched}" if matched else ""))
    return lines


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
